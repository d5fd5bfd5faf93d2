"""The paper's deterministic, force-free evaluator (Sec. 3, Table 3), batched: every trial is one env of one batch.

A trial starts from a fresh seated pose of its chair lane and runs until its first termination or the time-out
(2000 steps); later steps of that env (the env auto-resets it) are ignored. Per-trial figures are accumulated on
the device as running sums, with the conventions of `sts_gym.eval.metrics` (which `summarise` and
`markdown_table` turn into Table 3):

* alive steps: every step up to and including the trial's last one (its termination or time-out step);
* action jitter mean_t ||a_t - a_{t-1}||_1 (a_{-1} = 0), DoF jitter mean_t ||q_t - q_{t-1}||_1 (q_{-1} = the
  seated start);
* S_tau: fraction of steps with every commanded PD torque within the actuator limits; S_q: every joint in range;
* energy: sum over the first 4 s of sum_j |tau_j qdot_j| dt with the applied (saturated) actuator force, sampled
  once per control step (dt = 0.02 s; see `NOTES`);
* t_stand: first time (s, step t at (t + 1) dt) the head reaches the gate; capture-point fraction: steps with
  com_xy + v_xy / sqrt(g / z_com) inside the foot support polygon;
* balanced success: not terminated and, at every step of the final 1 s, head > gate, ||v_com_xy|| < 0.15 m/s,
  trunk tilt < 0.4 rad.

The quantities of the step where a trial ends are read by a step observer (`env.step_observers`) that runs after
termination and rewards but before the env resets that trial, so they are the trial's own, not the next
episode's.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch
from torch import Tensor

from sts_gym import STS_GYM_ROOT
from sts_gym.envs.base.humanoid import NonFiniteWatch
from sts_gym.eval import metrics
from sts_gym.sts.cop import capture_point, point_in_support_polygon
from sts_gym.sts.pose_library import PoseLibrary, generate, read_library_file
from sts_gym.utils.progress import progress_bar

SCHEMA = "sts_gym.evaluation/1"
NOTES = (
    "Energy integrates |tau . qdot| once per control step (applied actuator force from the forward pass at the start "
    "of the step's last physics substep, joint velocity at the end of the step) times the control dt (0.02 s), "
    "not over the 10 physics substeps.",
    "DoF jitter uses the seated start as q_{-1}; action jitter uses a_{-1} = 0.",
    "Means other than success/fall exclude early-terminated trials; 'overall' is the mean of the per-lane figures.",
    "The curriculum is frozen during evaluation: the assist force is 0 and beta_max is the final curriculum level's "
    "(a global-gate or earlier checkpoint: the beta_max it was trained at).",
)


@dataclass
class Protocol:
    """Thresholds of the paper's evaluation (g1_29dof_figures.json, paper_protocol_figures)."""

    steps: int = 2000  # episode length in control steps (40 s at 50 Hz)
    head_gate: float = 1.2706  # m, 0.96 h_stand
    final_window_s: float = 1.0
    com_speed_max: float = 0.15  # m/s, horizontal COM speed
    trunk_tilt_max: float = 0.4  # rad
    energy_window_s: float = 4.0

    def __post_init__(self) -> None:
        if int(self.steps) < 1:
            raise ValueError(f"steps must be >= 1, got {self.steps}")


# ==============================================================================================================
# Streaming accumulation
# ==============================================================================================================

TRACE_KEYS = (
    "qpos", "dof_pos", "dof_vel", "actions", "torques_cmd", "applied_torques", "head_height", "com", "com_vel",
    "trunk_tilt", "touch_force", "touch_pos", "foot_corner_contact", "cop", "hull_centroid", "alive",
)


class TrialAccumulator:
    """Per-trial running sums on the device; optionally the full time series of a few envs (`trace_envs`)."""

    def __init__(self, env, protocol: Protocol, trace_envs: Tensor | None = None):
        n, dev = env.num_envs, env.device
        self.protocol = protocol
        self.dt = float(env.dt)
        self.num_envs = n
        self.final_steps = min(int(round(protocol.final_window_s / self.dt)), protocol.steps)
        self.energy_steps = int(round(protocol.energy_window_s / self.dt))
        self.t = 0  # control steps recorded so far (every trial starts at step 0 together)
        zeros = lambda dtype=torch.float32: torch.zeros(n, dtype=dtype, device=dev)  # noqa: E731
        self.active = torch.ones(n, dtype=torch.bool, device=dev)  # not finished before the current step
        self.terminated = zeros(torch.bool)
        self.timed_out = zeros(torch.bool)
        self.alive_steps = zeros()
        self.sums = {k: zeros() for k in ("action_jitter", "dof_jitter", "S_tau", "S_q", "energy_J", "capture_inside")}
        self.first_stand = torch.full((n,), -1, dtype=torch.long, device=dev)
        self.balanced_run = zeros(torch.long)  # consecutive balanced steps ending at the trial's current step
        self.q_prev = env.dof_pos.clone()  # the seated start: q_{-1} of the DoF jitter
        self.trace_envs = None if trace_envs is None else torch.as_tensor(trace_envs, device=dev).long()
        self.trace: dict[str, list[Tensor]] = {k: [] for k in TRACE_KEYS} if self.trace_envs is not None else {}

    def record(self, env) -> None:
        """One control step; called with the post-physics, pre-reset state of every env."""
        p, act = self.protocol, self.active
        m = act.float()
        q = env.dof_pos
        self.alive_steps += m
        s = self.sums
        s["action_jitter"] += m * (env.actions - env.last_actions).abs().sum(dim=1)
        s["dof_jitter"] += m * (q - self.q_prev).abs().sum(dim=1)
        s["S_tau"] += m * (env.torques_cmd.abs() <= env.torque_limits).all(dim=1).float()
        s["S_q"] += m * ((q >= env.q_low) & (q <= env.q_high)).all(dim=1).float()
        if self.t < self.energy_steps:
            s["energy_J"] += m * (env.applied_torques * env.dof_vel).abs().sum(dim=1) * self.dt
        cp = capture_point(env.com, env.com_vel)
        inside = point_in_support_polygon(cp, env.touch_pos[:, :8, :2], env.foot_corner_contact)
        s["capture_inside"] += m * inside.float()
        head = env.head_height
        reached = act & (head >= p.head_gate) & (self.first_stand < 0)
        self.first_stand.masked_fill_(reached, self.t)
        balanced = (
            (head > p.head_gate)
            & (torch.linalg.vector_norm(env.com_vel[:, :2], dim=1) < p.com_speed_max)
            & (env.trunk_tilt.abs() < p.trunk_tilt_max)
        )
        run = torch.where(balanced, self.balanced_run + 1, torch.zeros_like(self.balanced_run))
        self.balanced_run = torch.where(act, run, self.balanced_run)
        self.q_prev = q.clone()

        if self.trace_envs is not None:
            self._trace(env)
        self.terminated |= act & env.terminated_buf
        self.timed_out |= act & env.time_out_buf & ~env.terminated_buf
        self.active = act & ~env.reset_buf
        self.t += 1

    def _trace(self, env) -> None:
        i = self.trace_envs
        values = {
            "qpos": env.sim.qpos, "dof_pos": env.dof_pos, "dof_vel": env.dof_vel, "actions": env.actions,
            "torques_cmd": env.torques_cmd, "applied_torques": env.applied_torques, "head_height": env.head_height,
            "com": env.com, "com_vel": env.com_vel, "trunk_tilt": env.trunk_tilt, "touch_force": env.touch_force,
            "touch_pos": env.touch_pos, "foot_corner_contact": env.foot_corner_contact, "cop": env.cop,
            "hull_centroid": env.hull_centroid, "alive": self.active,  # alive: this step belongs to the trial
        }
        for k, v in values.items():
            self.trace[k].append(v[i].clone())

    @property
    def all_finished(self) -> Tensor:
        return ~self.active.any()

    def success(self) -> Tensor:
        """(N,) balanced success: not terminated, timed out, balanced over the whole final window."""
        return ~self.terminated & self.timed_out & (self.balanced_run >= self.final_steps)

    def per_trial(self) -> dict[str, Tensor]:
        """(N,) per-trial figures keyed like `metrics.METRIC_KEYS[2:]` (NaN where undefined)."""
        n = self.alive_steps
        out = {k: v / n for k, v in self.sums.items() if k != "energy_J"}
        out["energy_J"] = self.sums["energy_J"].clone()
        t = (self.first_stand + 1).float() * self.dt
        out["t_stand_s"] = torch.where(self.first_stand >= 0, t, torch.full_like(t, math.nan))
        return out

    def stacked_trace(self) -> dict[str, Tensor]:
        """(T, K, ...) time series of the traced envs (empty dict if none)."""
        return {k: torch.stack(v) for k, v in self.trace.items() if v}


# ==============================================================================================================
# Evaluation-order poses: every trial of a lane gets its own pose
# ==============================================================================================================


class EnumeratedPoses(PoseLibrary):
    """A PoseLibrary whose `sample` returns a fixed pose per env (`fixed_index`, (N,)) instead of a random one."""

    fixed_index: Tensor

    @classmethod
    def wrap(cls, lib: PoseLibrary, fixed_index: Tensor) -> "EnumeratedPoses":
        out = cls(
            lib.seated_qpos, lib.standing_qpos, lib.lane, lib.seat_height, lib.head_height_seated,
            lib.head_height_standing, lib.lane_heights, lib.meta,
        )
        out.fixed_index = fixed_index.to(lib.device)
        return out

    def sample(self, lanes: Tensor, generator: torch.Generator | None = None) -> Tensor:
        if lanes.shape != self.fixed_index.shape:
            raise ValueError(f"EnumeratedPoses holds {self.fixed_index.numel()} envs, got lanes {tuple(lanes.shape)}")
        return self.fixed_index

    def to(self, device: str | torch.device) -> "EnumeratedPoses":
        return EnumeratedPoses.wrap(PoseLibrary.to(self, device), self.fixed_index.to(device))


def assign_poses(library: PoseLibrary, lanes: Tensor, seed: int) -> EnumeratedPoses:
    """The library with a fixed pose per env: env k of lane l gets the k-th of a seeded permutation of l's poses
    (so trials of a lane start from distinct poses while the lane has enough of them)."""
    gen = torch.Generator().manual_seed(int(seed))
    lanes_cpu = lanes.cpu().long()
    counts, offsets = library.lane_counts.cpu(), library.lane_offsets.cpu()
    index = torch.empty_like(lanes_cpu)
    for lane in lanes_cpu.unique().tolist():
        envs = torch.nonzero(lanes_cpu == lane).flatten()
        c = int(counts[lane])
        perm = torch.randperm(c, generator=gen)
        index[envs] = offsets[lane] + perm[torch.arange(len(envs)) % c]
    return EnumeratedPoses.wrap(library, index)


def library_for_seat_heights(
    seat_heights: list[float], poses_per_lane: int, seed: int, device: str, workers: int = 2,
    progress: bool | None = False,
) -> PoseLibrary:
    """A pose library with one lane per given seat height, drawn by the IK generator (no seat jitter)."""
    arrays = generate(
        [float(h) for h in seat_heights], poses_per_lane=poses_per_lane, seed=seed, workers=workers,
        progress=progress, seat_jitter=0.0,
    )
    return PoseLibrary.from_arrays(arrays, device=device)


# ==============================================================================================================
# Building the env and the policy
# ==============================================================================================================


@dataclass
class EvalResult:
    """Everything one evaluation produced; `to_json()` is what the CLI writes."""

    summary: dict
    per_trial: dict[str, Tensor]
    lane: Tensor
    pose_index: Tensor
    seat_height: Tensor
    terminated: Tensor
    success: Tensor
    steps: Tensor
    lane_heights: list[float]
    trace: dict[str, Tensor] = field(default_factory=dict)
    trace_envs: list[int] = field(default_factory=list)
    meta: dict = field(default_factory=dict)
    env_info: dict = field(default_factory=dict, repr=False)  # what the figures need from the env (not saved)

    @property
    def overall(self) -> dict:
        return self.summary["overall"]

    def table_rows(self, name: str = "Full") -> dict[str, dict]:
        rows = {name: self.overall}
        for lane, row in self.summary["lanes"].items():
            rows[f"lane {lane} (seat {self.lane_heights[int(lane)]:.3f} m)"] = row
        return rows

    def markdown(self, name: str = "Full") -> str:
        return metrics.markdown_table(self.table_rows(name))

    def to_json(self, name: str = "Full") -> dict:
        trials = {
            "lane": self.lane.tolist(),
            "pose_index": self.pose_index.tolist(),
            "seat_height": self.seat_height.tolist(),
            "terminated": self.terminated.tolist(),
            "success": self.success.tolist(),
            "steps": self.steps.tolist(),
            **{k: v.tolist() for k, v in self.per_trial.items()},
        }
        out = {
            "schema": SCHEMA,
            **self.meta,
            "lane_heights": list(self.lane_heights),
            "summary": self.summary,
            "table_markdown": self.markdown(name),
            "trials": trials,
        }
        return _json_safe(out)


def _json_safe(x: Any) -> Any:
    """NaN/inf -> None (strict JSON), numpy/tensors -> Python."""
    if isinstance(x, dict):
        return {str(k): _json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_safe(v) for v in x]
    if isinstance(x, (torch.Tensor, np.ndarray)):
        return _json_safe(x.tolist())
    if isinstance(x, np.generic):
        return _json_safe(x.item())
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def write_result(
    result: EvalResult, out_dir: str | Path, name: str = "Full", stem: str = "evaluation"
) -> tuple[Path, Path]:
    """`<out>/<stem>.json` and `<out>/<stem>.md`."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    js, md = out / f"{stem}.json", out / f"{stem}.md"
    js.write_text(json.dumps(result.to_json(name), indent=2, allow_nan=False))
    md.write_text(result.markdown(name) + "\n")
    return js, md


def run_trials(env, policy: Callable, protocol: Protocol, trace_envs: Tensor | None = None,
               early_exit_interval: int = 50, progress: bool | None = None) -> TrialAccumulator:
    """Reset every env and roll `policy` for `protocol.steps` steps (earlier if every trial has fallen).

    Raises NonFiniteStateError, naming the world and the step, if any world went NaN/inf. `progress`: a bar of
    the steps done (None: only when stdout is a terminal).
    """
    with torch.no_grad():
        obs = env.reset()
        acc = TrialAccumulator(env, protocol, trace_envs)
        watch = NonFiniteWatch(env)
        env.step_observers.append(acc.record)
        bar = progress_bar(total=protocol.steps, desc="evaluation", unit="step", show=progress)
        try:
            for t in range(protocol.steps):
                obs, _, _, _ = env.step(policy(obs))
                watch.record(env)
                bar.update()
                if early_exit_interval and (t + 1) % early_exit_interval == 0:
                    watch.check()
                    if bool(acc.all_finished):
                        break
        finally:
            bar.close()
            env.step_observers.remove(acc.record)
        watch.check()
    return acc


def evaluate(
    checkpoint: str | Path,
    *,
    task: str = "g1_sts",
    lanes: int | None = None,
    resets: int = 50,
    seat_heights: list[float] | None = None,
    protocol: Protocol | None = None,
    backend: str = "warp",
    device: str | None = None,
    seed: int = 1,
    trace: str = "none",
    generator_workers: int = 2,
    logdir: str | None = None,
    early_exit: bool = True,
    overrides: list[str] | None = None,
    progress: bool | None = None,
) -> EvalResult:
    """Evaluate one checkpoint with the paper's protocol in a freshly built env (num_envs = lanes x resets).

    Args:
        checkpoint: a `model_<it>.pt` written by `StsRunner` (its curriculum state sets beta_max).
        lanes: evaluate lanes 0..lanes-1 of the task's pose library (default: all); not with `seat_heights`.
        resets: trials per lane.
        seat_heights: evaluate these seat tops instead (one lane each, seated starts from the IK generator).
        backend: "warp" (MuJoCo Warp) or "mujoco" (MuJoCo's C simulator, `MujocoCSim`).
        trace: "none", "lanes" (full time series of the first trial of each lane, for figures) or "all".
        early_exit: stop stepping once every trial has ended (False: always run `protocol.steps`, for timing).
        overrides: `--set KEY=VALUE` config overrides (e.g. the joint friction a checkpoint was trained with).
        progress: a bar of the rollout's steps (None: only when stdout is a terminal).
    """
    import sts_gym.envs  # noqa: F401  (registers the tasks)
    from sts_gym.utils.cli import get_args
    from sts_gym.utils.devices import resolve_device
    from sts_gym.utils.overrides import apply_overrides
    from sts_gym.utils.runner import ENV_STATE_KEY
    from sts_gym.utils.seeding import random_seed
    from sts_gym.utils.task_registry import task_registry

    protocol = protocol or Protocol()
    if resets < 1:
        raise ValueError(f"resets must be >= 1, got {resets}")
    if backend not in ("warp", "mujoco"):
        raise ValueError(f"backend must be 'warp' or 'mujoco', got {backend!r}")
    if trace not in ("none", "lanes", "all"):
        raise ValueError(f"trace must be 'none', 'lanes' or 'all', got {trace!r}")
    checkpoint = Path(checkpoint)
    if not checkpoint.is_file():
        raise FileNotFoundError(f"checkpoint not found: {checkpoint}")
    if seat_heights is not None and lanes is not None and lanes != len(seat_heights):
        raise ValueError(f"--lanes {lanes} conflicts with {len(seat_heights)} --seat-heights (one lane each)")
    t0 = time.perf_counter()
    seed = random_seed() if seed == -1 else int(seed)  # one seed for the env, the pose draw and the generator

    env_cfg, train_cfg = task_registry.get_cfgs(task)
    apply_overrides(env_cfg, train_cfg, overrides or [])
    env_cfg.sim.backend = backend
    env_cfg.noise.add_noise = False
    env_cfg.env.episode_length_s = protocol.steps * env_cfg.sim.dt * env_cfg.sim.substeps

    gen_s = 0.0
    library = None
    if seat_heights is not None:
        if not seat_heights:
            raise ValueError("seat_heights is empty")
        num_lanes = len(seat_heights)
        t_gen = time.perf_counter()
        library = library_for_seat_heights(seat_heights, resets, seed, resolve_device(device), generator_workers,
                                           progress)
        gen_s = time.perf_counter() - t_gen
    else:
        available = _library_lanes(Path(env_cfg.asset.pose_library.format(STS_GYM_ROOT=STS_GYM_ROOT)))
        num_lanes = available if lanes is None else lanes
        if not 1 <= num_lanes <= available:
            raise ValueError(f"lanes must be in 1..{available} (the pose library's lanes), got {num_lanes}")
    env_cfg.env.num_envs = num_lanes * resets
    argv = ["--task", task, "--seed", str(seed), "--headless", "--num_envs", str(env_cfg.env.num_envs)]
    argv += [] if device is None else ["--device", device]
    argv += [] if logdir is None else ["--logdir", str(logdir)]
    args = get_args(argv)

    env, env_cfg = task_registry.make_env(task, args=args, env_cfg=env_cfg)
    runner, _ = task_registry.make_alg_runner(env, args=args, train_cfg=train_cfg, log_root=None)
    infos = runner.load(str(checkpoint), map_location=env.device) or {}
    beta_max, f_max_saved = env.curriculum.eval_beta_max(), float(env.curriculum.f_max.mean())
    policy = runner.get_inference_policy(env.device)

    lane = torch.arange(num_lanes, device=env.device).repeat_interleave(resets)
    base_lib = library if library is not None else env.poses
    poses = assign_poses(base_lib, lane, seed)
    env.set_evaluation_mode(lanes=lane, poses=poses)
    trace_envs = None
    if trace == "lanes":
        trace_envs = torch.arange(num_lanes, device=env.device) * resets
    elif trace == "all":
        trace_envs = torch.arange(env.num_envs, device=env.device)

    t_roll = time.perf_counter()
    acc = run_trials(env, policy, protocol, trace_envs, early_exit_interval=50 if early_exit else 0,
                     progress=progress)
    if str(env.device).startswith("cuda"):
        torch.cuda.synchronize()
    roll_s = time.perf_counter() - t_roll

    per_trial = {k: v.cpu() for k, v in acc.per_trial().items()}
    terminated, success = acc.terminated.cpu(), acc.success().cpu()
    summary = metrics.summarise(per_trial, lane.cpu(), terminated, success, num_lanes)
    for k, row in summary["lanes"].items():
        row["seat_height_nominal"] = float(poses.lane_heights[int(k)])
    env_state = ENV_STATE_KEY in infos
    meta = {
        "task": task,
        "checkpoint": str(checkpoint),
        "checkpoint_iteration": int(getattr(runner, "current_learning_iteration", -1)),
        "device": str(env.device),
        "device_name": torch.cuda.get_device_name(env.device) if str(env.device).startswith("cuda") else "cpu",
        "backend": backend,
        "seed": int(env_cfg.seed),
        "protocol": {
            **asdict(protocol),
            "lanes": num_lanes,
            "resets_per_lane": resets,
            "num_trials": env.num_envs,
            "control_dt_s": float(env.dt),
            "final_window_steps": acc.final_steps,
            "energy_window_steps": acc.energy_steps,
            "deterministic_policy": True,
            "assist_force_N": float(env.assist_force.abs().max()),
            "observation_noise": bool(env.cfg.noise.add_noise),
            "beta_max": beta_max,
            "f_max_in_checkpoint": f_max_saved,
            "curriculum_state_in_checkpoint": env_state,
            "seat_heights_generated": None if seat_heights is None else [float(h) for h in seat_heights],
            "config_overrides": list(overrides or []),
        },
        "steps_run": acc.t,
        "wall_time_s": {
            "total": round(time.perf_counter() - t0, 3),
            "rollout": round(roll_s, 3),
            "pose_generation": round(gen_s, 3),
        },
        "buffer_usage": env.sim.buffer_usage(),
        "notes": list(NOTES) + ([] if env_state else [
            "The checkpoint holds no curriculum state: beta_max is this config's final curriculum level's."
        ]),
    }
    result = EvalResult(
        summary=summary,
        per_trial=per_trial,
        lane=lane.cpu(),
        pose_index=poses.fixed_index.cpu(),
        seat_height=poses.seat_height[poses.fixed_index].cpu(),
        terminated=terminated,
        success=success,
        steps=acc.alive_steps.long().cpu(),
        lane_heights=list(poses.lane_heights),
        trace={k: v.cpu() for k, v in acc.stacked_trace().items()},
        trace_envs=[] if trace_envs is None else trace_envs.cpu().tolist(),
        meta=meta,
        env_info={
            "mj_model": env.mj_model, "seat_geom": env.seat_geom, "joint_names": list(env.joint_names),
            "dt": float(env.dt), "h_stand": float(env.cfg.rise.h_stand),
            "h0": poses.head_height_seated[poses.fixed_index].cpu(), "torque_limits": env.torque_limits.cpu(),
            "seated_qpos": poses.seated_qpos[poses.fixed_index].cpu(), "qpos_idx": env.qpos_idx.cpu(),
        },
    )
    close = getattr(env.sim, "close", None)
    if close is not None:
        close()
    return result


def _library_lanes(path: Path) -> int:
    """Number of lanes of a pose-library file (PoseLibraryError if it cannot be read; the env validates the rest
    when it loads it)."""
    return len(read_library_file(path)[1]["lane_heights"])


# ==============================================================================================================
# CLI plumbing shared by evaluate.py and ablate.py
# ==============================================================================================================


def add_protocol_args(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The evaluation flags (on top of cli.add_common_args)."""
    g = parser.add_argument_group("evaluation protocol")
    g.add_argument("--lanes", type=int, default=None, help="evaluate lanes 0..N-1 of the pose library (default: all 8)")
    g.add_argument("--resets", type=int, default=None, help="trials per lane (default: 50 on CUDA, 2 on CPU)")
    g.add_argument("--steps", type=int, default=Protocol.steps, help="episode length in control steps (default 2000)")
    g.add_argument("--seat-heights", dest="seat_heights", type=float, nargs="+", default=None,
                   help="evaluate these seat tops (m), one lane each, seated starts drawn by the IK generator")
    g.add_argument("--backend", choices=("warp", "mujoco"), default="warp",
                   help="physics: MuJoCo Warp (default) or MuJoCo's C simulator on CPU threads")
    g.add_argument("--out", type=str, default=None, help="output folder (default: <run>/evaluation)")
    g.add_argument("--no-progress", dest="no_progress", action="store_true",
                   help="no progress bar of the rollout (there is none unless stdout is a terminal)")
    return parser


def check_protocol_args(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """parser.error for values the protocol cannot use."""
    if args.lanes is not None and args.lanes < 1:
        parser.error(f"--lanes must be >= 1, got {args.lanes}")
    if args.resets is not None and args.resets < 1:
        parser.error(f"--resets must be >= 1, got {args.resets}")
    if args.steps < 1:
        parser.error(f"--steps must be >= 1, got {args.steps}")
    if args.seat_heights is not None:
        if args.lanes is not None and args.lanes != len(args.seat_heights):
            parser.error(f"--lanes {args.lanes} conflicts with {len(args.seat_heights)} --seat-heights (one lane each)")
        bad = [h for h in args.seat_heights if not (math.isfinite(h) and h > 0)]
        if bad:
            parser.error(f"--seat-heights must be positive seat tops in metres, got {bad}")


def default_resets(device: str | None) -> int:
    """The paper's 50 trials per lane on CUDA, 2 on CPU (where a 2000-step rollout is slow)."""
    from sts_gym.utils.devices import resolve_device

    try:
        dev = resolve_device(device)
    except ValueError:
        dev = "cpu"
    return 50 if dev.startswith("cuda") else 2
