"""Throughput of the simulation stack, at several numbers of envs, each size in a fresh process.

    python sts_gym/scripts/benchmark.py                       # CUDA: 1024 4096 8192 16384; CPU: 4 16
    python sts_gym/scripts/benchmark.py --num-envs 4096 8192 --out bench.json
    python sts_gym/scripts/benchmark.py --num-envs 4096 --check-capture   # + captured vs eager trajectories

Prints a table and writes JSON. Columns (control steps per second = env-steps/s, 50 Hz, 10 substeps):
  (a) bare        mujoco_warp stepping of our scene from seated starts, the 10 substeps in one CUDA graph (a held
                  pose; under (b)'s random actions the same physics costs more, so (b) is also set against the
                  sim.step time it measured itself)
  (b) vecenv      our VecEnv.step: PD targets, assist, observations, rewards, COP, curriculum, resets; on CUDA the
                  device part captured whole (cfg.sim.capture_env_step), with the eager path beside it
  (a)+ppo         bare stepping + trivial obs/reward + rsl-rl PPO (collection + update): the upper bound for (c)
  (c) train       a full rsl-rl PPO iteration on our env (collection + update), captured and eager
--check-capture steps a captured and an eager env side by side from the same seed with the same actions and
reports the largest difference of observations and rewards over the envs neither reset (resets draw random poses).
Warm-up excluded, synchronised timing, medians of repeats; the card's name and GPU memory are recorded, and
the milliseconds per step of each stage of VecEnv.step (synchronised around each stage) and its torch operators per
step (non-view aten ops: on CUDA about one kernel launch each, the measure of a launch-bound step on any device) are
printed after the table.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import torch
from torch.utils._python_dispatch import TorchDispatchMode

from sts_gym.envs.base.step_graph import eager_step
from sts_gym.utils.progress import progress_bar


def _sync(device: str) -> None:
    if device.startswith("cuda"):
        torch.cuda.synchronize()


def _median_rate(fn, steps: int, repeats: int, num_envs: int, device: str) -> float:
    rates = []
    for _ in range(repeats):
        _sync(device)
        t = time.perf_counter()
        for _ in range(steps):
            fn()
        _sync(device)
        rates.append(steps * num_envs / (time.perf_counter() - t))
    return statistics.median(rates)


STAGES = (
    "pre_physics_step",
    "sim.step",
    "compute_derived",
    "check_termination",
    "compute_reward",
    "update_curriculum",
    "reset_idx",
    "compute_observations",
)


@contextmanager
def _stages_wrapped(env, around: Callable[..., Any]) -> Iterator[None]:
    """Within the block, each stage of STAGES runs as ``around(name, stage_fn, *args, **kwargs)``."""
    originals = []
    for name in STAGES:
        owner, attr = (env.sim, "step") if name == "sim.step" else (env, name)
        fn = getattr(owner, attr)
        setattr(owner, attr, lambda *a, _fn=fn, _name=name, **kw: around(_name, _fn, *a, **kw))
        originals.append((owner, attr))
    try:
        yield
    finally:
        for owner, attr in originals:
            delattr(owner, attr)  # back to the class's method


def stage_profile(env, actions: torch.Tensor, steps: int) -> dict[str, float]:
    """Median milliseconds per control step of each stage of `env.step`, synchronised around every stage."""
    device = str(env.device)
    times: dict[str, list[float]] = {k: [] for k in STAGES}

    def timed(name, fn, *a, **kw):
        _sync(device)
        t = time.perf_counter()
        out = fn(*a, **kw)
        _sync(device)
        times[name].append((time.perf_counter() - t) * 1e3)
        return out

    with _stages_wrapped(env, timed):
        for _ in range(steps):
            env.step(actions)
    # reset_idx runs compute_derived again inside it: report it on its own line, not twice in the total.
    return {k: statistics.median(v) if v else 0.0 for k, v in times.items()}


class _TorchOpCounter(TorchDispatchMode):
    """Counts the aten operators that run, leaving out views (no kernel): on CUDA, about one launch each."""

    def __init__(self) -> None:
        super().__init__()
        self.count = 0

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        if not func.is_view:
            self.count += 1
        return func(*args, **(kwargs or {}))


def stage_op_counts(env, actions: torch.Tensor, steps: int) -> dict[str, float]:
    """Median torch operators per control step: of the whole `env.step` ("total") and of each stage (reset_idx
    includes the compute_derived it runs). Warp's launches are not torch operators: the physics substeps are one
    CUDA graph, the fused support hull one kernel."""
    counts: dict[str, list[int]] = {k: [] for k in ("total", *STAGES)}
    counter = _TorchOpCounter()

    def counted(name, fn, *a, **kw):
        before = counter.count
        out = fn(*a, **kw)
        counts[name].append(counter.count - before)
        return out

    with _stages_wrapped(env, counted), counter:
        for _ in range(steps):
            before = counter.count
            env.step(actions)
            counts["total"].append(counter.count - before)
    return {k: statistics.median(v) if v else 0.0 for k, v in counts.items()}


def _make_env(num_envs: int, device: str, capture: bool, seed: int | None = None):
    import sts_gym.tasks  # noqa: F401
    from sts_gym.utils.cli import get_args
    from sts_gym.utils.task_registry import task_registry

    argv = ["--num_envs", str(num_envs), "--device", device, "--headless", "--set", f"sim.capture_env_step={capture}"]
    args = get_args(argv + ([] if seed is None else ["--seed", str(seed)]))
    env, _ = task_registry.make_env(args.task, args=args)  # the default task (cli.DEFAULT_TASK)
    return env, args


def reset_alike(envs, seed: int) -> None:
    """Reset each env from the same global RNG state: a reset draws its lanes, poses and episode offsets from the
    global torch RNG, so envs reset one after another would otherwise start from different states."""
    from sts_gym.utils.seeding import set_seed

    for env in envs:
        set_seed(seed)
        env.reset()


def capture_agreement(num_envs: int, device: str, steps: int = 60, seed: int = 7) -> dict:
    """A captured env and two eager ones from the same seed, stepped with the same random actions.

    Per pair (captured vs eager, and eager vs eager: the floor, since MuJoCo Warp's contact order on a GPU need not
    repeat between runs and a diverging trajectory amplifies it): the largest absolute difference of policy and
    critic observations and rewards over the envs no env of the pair has reset yet, after the first step and over
    all steps, and the number of steps whose dones differ in any env."""
    captured, _ = _make_env(num_envs, device, True, seed)
    eager, _ = _make_env(num_envs, device, False, seed)
    eager2, _ = _make_env(num_envs, device, False, seed)
    if captured.step_graph is None:
        raise SystemExit(f"--check-capture: the env step is not captured on {device} (MuJoCo Warp on CUDA only)")
    reset_alike((captured, eager, eager2), seed)
    g = torch.Generator(device=captured.device).manual_seed(seed)
    keys = ("policy_obs", "critic_obs", "reward")
    pairs = {"captured_vs_eager": (captured, eager), "eager_vs_eager": (eager2, eager)}
    out = {"steps": steps}
    for name in pairs:
        out[name] = {**{k: 0.0 for k in keys}, **{f"{k}_first_step": 0.0 for k in keys}, "done_mismatch_steps": 0}
    ever_reset = {name: torch.zeros(num_envs, dtype=torch.bool, device=captured.device) for name in pairs}
    for i in range(steps):
        a = torch.rand(num_envs, captured.num_actions, device=captured.device, generator=g) * 2 - 1
        res = {id(env): env.step(a) for env in (captured, eager, eager2)}
        for name, (x_env, y_env) in pairs.items():
            (ox, rx, dx, _), (oy, ry, dy, _) = res[id(x_env)], res[id(y_env)]
            ever_reset[name] |= dx | dy
            keep, o = ~ever_reset[name], out[name]
            for key, x, y in (
                ("policy_obs", ox["policy"], oy["policy"]),
                ("critic_obs", ox["critic"], oy["critic"]),
                ("reward", rx.unsqueeze(1), ry.unsqueeze(1)),
            ):
                diff = (x - y).abs()[keep]
                worst = float(diff.max()) if diff.numel() else 0.0
                o[key] = max(o[key], worst)
                if i == 0:
                    o[f"{key}_first_step"] = worst
            o["done_mismatch_steps"] += int(bool((dx != dy).any()))
    for name in pairs:
        out[name]["envs_compared"] = int((~ever_reset[name]).sum())
    out["captures"], out["replays"] = captured.step_graph.captures, captured.step_graph.replays
    out["capture_failure"] = captured.step_graph.failure
    out["rebound_state_tensors"] = len(captured.step_graph.rebound)
    return out


def _gpu_used_mib(device: str) -> float | None:
    if not device.startswith("cuda"):
        return None
    free, total = torch.cuda.mem_get_info()
    return (total - free) / 2**20


class _BareEnv:
    """The reference's 'bare sim + trivial obs/reward' VecEnv: hold-pose targets, obs = (q, qdot), reward 0."""

    def __init__(self, env):
        from tensordict import TensorDict

        self._td = TensorDict
        self.sim, self.num_envs, self.num_actions = env.sim, env.num_envs, env.num_actions
        self.device, self.cfg, self.max_episode_length = env.device, {}, env.max_episode_length
        self.episode_length_buf = torch.zeros(self.num_envs, dtype=torch.long, device=env.device)
        self._zeros = torch.zeros(self.num_envs, device=env.device)
        self._dones = torch.zeros(self.num_envs, dtype=torch.bool, device=env.device)
        self._hold = env.sim.qpos[:, 7:].clone()

    def get_observations(self):
        o = torch.cat((self.sim.qpos, self.sim.qvel), dim=1)
        return self._td({"policy": o, "critic": o}, batch_size=[self.num_envs], device=self.device)

    def step(self, actions):
        self.sim.ctrl.copy_(self._hold + 0.01 * actions)
        self.sim.step()
        return self.get_observations(), self._zeros, self._dones, {"time_outs": self._dones}


def _ppo_rate(runner, iterations: int, num_envs: int, steps_per_env: int, device: str) -> float:
    runner.learn(1)  # warm-up: compiles, allocates, captures
    times = []
    for _ in range(iterations):
        _sync(device)
        t = time.perf_counter()
        runner.learn(1)
        _sync(device)
        times.append(time.perf_counter() - t)
    return num_envs * steps_per_env / statistics.median(times)


def measure(num_envs: int, device: str, steps: int, repeats: int, ppo_iterations: int, capture: bool = True) -> dict:
    from sts_gym.utils.task_registry import task_registry

    env, args = _make_env(num_envs, device, capture=capture)
    _, train_cfg = task_registry.get_cfgs(args.task)
    spe = train_cfg.runner.num_steps_per_env
    mem0 = _gpu_used_mib(device)
    out: dict = {"num_envs": num_envs, "device": device}
    if device.startswith("cuda"):
        out["card"] = torch.cuda.get_device_name(torch.device(device))

    # (a) bare stepping, from the env's seated starts
    hold = env.sim.qpos[:, env.qpos_idx].clone()
    env.sim.ctrl.copy_(hold)
    for _ in range(3):
        env.sim.step()
    out["bare_steps_per_s"] = _median_rate(env.sim.step, steps, repeats, num_envs, device)

    # (b) VecEnv.step with random actions in [-1, 1]
    env.reset()
    actions = torch.rand(num_envs, env.num_actions, device=env.device) * 2 - 1
    for _ in range(3):
        env.step(actions)
    out["vecenv_steps_per_s"] = _median_rate(lambda: env.step(actions), steps, repeats, num_envs, device)
    graph = env.step_graph
    # What the timed steps were: a capture can fail on the card (then the step is eager, with a warning).
    out["captured"] = graph is not None and graph.captures > 0 and not graph.failure
    out["capture_failure"] = graph.failure if graph is not None else ""
    out["gpu_mem_env_mib"] = None if mem0 is None else _gpu_used_mib(device) - mem0
    with eager_step(env):
        out["vecenv_eager_steps_per_s"] = _median_rate(lambda: env.step(actions), steps, repeats, num_envs, device)
        out["stage_ms"] = stage_profile(env, actions, max(3, steps // 4))
        out["torch_ops_per_step"] = stage_op_counts(env, actions, 3)
    # (a) steps a held seated pose; inside (b) the same physics steps robots driven by random actions (more
    # contacts and solver iterations), so (b) is also set against the physics it itself ran.
    out["vecenv_over_own_physics"] = out["vecenv_steps_per_s"] * out["stage_ms"]["sim.step"] / 1000 / num_envs

    # (a)+PPO and (c) with rsl-rl's runner, no logging
    bare = _BareEnv(env)
    runner, _ = task_registry.make_alg_runner(bare, args=args, train_cfg=train_cfg, log_root=None)
    out["bare_ppo_steps_per_s"] = _ppo_rate(runner, ppo_iterations, num_envs, spe, device)
    env.reset()
    _, train_cfg = task_registry.get_cfgs(args.task)
    runner, _ = task_registry.make_alg_runner(env, args=args, train_cfg=train_cfg, log_root=None)
    out["train_steps_per_s"] = _ppo_rate(runner, ppo_iterations, num_envs, spe, device)
    with eager_step(env):
        out["train_eager_steps_per_s"] = _ppo_rate(runner, ppo_iterations, num_envs, spe, device)
    out["gpu_mem_total_mib"] = None if mem0 is None else _gpu_used_mib(device) - mem0
    # A capture that fails only during training leaves (b) captured and (c) (partly) eager.
    out["train_captured"] = out["captured"] and not (env.step_graph is not None and env.step_graph.failure)
    if not out["train_captured"] and env.step_graph is not None:
        out["capture_failure"] = env.step_graph.failure
    out["vecenv_over_bare"] = out["vecenv_steps_per_s"] / out["bare_steps_per_s"]
    out["train_over_bare_ppo"] = out["train_steps_per_s"] / out["bare_ppo_steps_per_s"]
    out["buffers"] = env.sim.buffer_usage()
    return out


def _table(rows: list[dict]) -> str:
    head = (
        "| num_envs | (a) bare | (b) VecEnv | (b) eager | (b)/(a) | (a)+PPO | (c) train | (c) eager | "
        "(c)/((a)+PPO) | GPU MiB |"
    )
    lines = [head, "|" + "---|" * 10]
    for r in rows:
        mem = r.get("gpu_mem_total_mib")
        mark = "" if r.get("captured") else " (eager)"
        train_mark = "" if r.get("train_captured", r.get("captured")) else " (eager)"
        lines.append(
            f"| {r['num_envs']} | {r['bare_steps_per_s']:,.0f} | {r['vecenv_steps_per_s']:,.0f}{mark} | "
            f"{r['vecenv_eager_steps_per_s']:,.0f} | {r['vecenv_over_bare']:.2f} | {r['bare_ppo_steps_per_s']:,.0f} | "
            f"{r['train_steps_per_s']:,.0f}{train_mark} | {r['train_eager_steps_per_s']:,.0f} | "
            f"{r['train_over_bare_ppo']:.2f} | {'-' if mem is None else f'{mem:,.0f}'} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--num-envs", type=int, nargs="+", default=None)
    p.add_argument("--device", default=None, help="default: cuda:0 if available, else cpu")
    p.add_argument("--steps", type=int, default=None, help="timed control steps per repeat")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--ppo-iterations", type=int, default=3)
    p.add_argument("--eager", action="store_true", help="do not capture the env step (both lines then time it eager)")
    p.add_argument(
        "--check-capture",
        action="store_true",
        help="also step a captured and an eager env side by side and report their largest difference",
    )
    p.add_argument("--out", type=Path, default=Path("benchmark.json"))
    p.add_argument(
        "--no-progress",
        action="store_true",
        help="no progress bar over the sizes (there is none unless stdout is a terminal)",
    )
    p.add_argument("--single", action="store_true", help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    device = a.device or ("cuda:0" if torch.cuda.is_available() else "cpu")
    cuda = device.startswith("cuda")
    sizes = a.num_envs or ([1024, 4096, 8192, 16384] if cuda else [4, 16])
    if any(n < 1 for n in sizes):
        p.error("--num-envs must be positive")
    steps = a.steps or (100 if cuda else 5)
    if a.single:
        row = measure(sizes[0], device, steps, a.repeats, a.ppo_iterations, capture=not a.eager)
        if a.check_capture:
            row["capture_check"] = capture_agreement(sizes[0], device)
        print(json.dumps(row))
        return
    if a.check_capture and not cuda:
        p.error("--check-capture needs a CUDA device: on the CPU the env step is never captured")
    if a.check_capture and a.eager:
        p.error("--check-capture compares the captured step with the eager one: leave out --eager")
    rows = []
    with progress_bar(total=len(sizes), desc="benchmark", unit="size", show=False if a.no_progress else None) as bar:
        for n in sizes:  # a fresh process per size: clean GPU memory numbers, no graph or cache interplay
            bar.set_postfix(num_envs=n)
            cmd = [
                sys.executable,
                __file__,
                "--single",
                "--num-envs",
                str(n),
                "--device",
                device,
                "--steps",
                str(steps),
                "--repeats",
                str(a.repeats),
                "--ppo-iterations",
                str(a.ppo_iterations),
            ]
            cmd += (["--check-capture"] if a.check_capture else []) + (["--eager"] if a.eager else [])
            res = subprocess.run(cmd, capture_output=True, text=True)
            if res.returncode != 0:
                print(res.stdout[-2000:], res.stderr[-4000:], file=sys.stderr)
                raise SystemExit(f"benchmark at num_envs={n} failed (exit {res.returncode})")
            rows.append(json.loads(res.stdout.strip().splitlines()[-1]))
            bar.write(f"num_envs={n}: {rows[-1]['train_steps_per_s']:,.0f} env-steps/s training")  # not across the bar
            sys.stdout.flush()
            bar.update()
    for r in rows:
        stages = ", ".join(f"{k} {v:.2f}" for k, v in r["stage_ms"].items())
        print(f"num_envs={r['num_envs']} ms per step by stage (synchronised): {stages}")
        print(
            f"num_envs={r['num_envs']} (b) against its own physics (sim.step {r['stage_ms']['sim.step']:.2f} ms "
            f"under random actions, against (a)'s {1000 * r['num_envs'] / r['bare_steps_per_s']:.2f} ms held): "
            f"{r['vecenv_over_own_physics']:.2f}"
        )
        ops = r["torch_ops_per_step"]
        print(
            f"num_envs={r['num_envs']} torch ops per step: {ops['total']:.0f} in all; "
            + ", ".join(f"{k} {ops[k]:.0f}" for k in STAGES)
        )
        if r.get("capture_failure"):
            which = "every line is eager" if not r.get("captured") else "(b) was captured, (c) ran eager"
            print(f"num_envs={r['num_envs']} capturing the env step FAILED, {which}: {r['capture_failure']}")
        if "capture_check" in r:
            c = r["capture_check"]
            print(
                f"num_envs={r['num_envs']} capture check over {c['steps']} steps: {c['captures']} capture(s), "
                f"{c['replays']} replays, {c['rebound_state_tensors']} state tensors kept in place"
                + (f"; CAPTURE FAILED: {c['capture_failure']}" if c["capture_failure"] else "")
            )
            for name in ("captured_vs_eager", "eager_vs_eager"):
                d = c[name]
                print(
                    f"  {name.replace('_', ' ')} ({d['envs_compared']} envs never reset): max |diff| first step / "
                    f"all steps: policy obs {d['policy_obs_first_step']:.3g} / {d['policy_obs']:.3g}, critic obs "
                    f"{d['critic_obs_first_step']:.3g} / {d['critic_obs']:.3g}, reward "
                    f"{d['reward_first_step']:.3g} / {d['reward']:.3g}; steps with differing dones "
                    f"{d['done_mismatch_steps']}"
                )
    best = max(rows, key=lambda r: r["train_steps_per_s"])
    report = {"device": device, "card": rows[0].get("card", "cpu"), "rows": rows, "best_num_envs": best["num_envs"]}
    a.out.write_text(json.dumps(report, indent=2))
    print(f"\ncard: {report['card']}\n{_table(rows)}\nfastest training at num_envs={best['num_envs']}; wrote {a.out}")


if __name__ == "__main__":
    main()
