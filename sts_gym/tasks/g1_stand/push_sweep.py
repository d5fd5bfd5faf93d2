"""The push sweep of a standing task (g1_stand): which push force a checkpoint survives, and how often.

`push_sweep` is one batched rollout: every force of `forces` x `resets` trials, one env per trial with its own
fixed push magnitude (the task's `set_evaluation_mode(push_force=<one force per env>)`: the push curriculum frozen,
cfg.push's intervals, duration and random directions), the policy's mean action, no observation noise, for
`seconds` (default: the task's episode length). A trial survives when it does not fall (terminate) in that time.
Per trial (`PushTrials`): its force, survived, the time of its fall, the pushes that acted on it and its largest
torso tilt; per force (`summarise`): trials, survival %, mean time to fall; overall (`max_force_survived`): the
largest force at which at least 90% (50%) of the trials survived, and at every smaller force of the sweep.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from sts_gym.eval.rollout import (
    RolloutRequest,
    build_rollout_env,
    load_checkpoint,
    on_cuda,
    roll_out,
    rollout_cfgs,
    run_meta,
)
from sts_gym.utils.errors import UserError
from sts_gym.utils.task_registry import task_registry

SCHEMA = "sts_gym.push_sweep/1"
PUSH_OPTION = "push_force"  # the `set_evaluation_mode` option a task takes to be swept
DEFAULT_FORCES = tuple(float(f) for f in range(0, 301, 25))  # N: 0, 25, ..., 300 (g1_stand's curriculum range)
DEFAULT_CPU_RESETS = 4  # trials per force on CPU (50 on CUDA)
SURVIVAL_THRESHOLDS_PCT = (90, 50)  # the summary's max_force_survived_<q>

NOTES = (
    "A trial is one env's first episode, from a random standing reference of the pose library (the task's joint "
    "noise); its pushes come at the task's random intervals (the first one interval after the start), each in a "
    "random horizontal direction with the trial's force.",
    "survived: no termination (fall) within the rollout; fall_time_s: the end of the trial's last control step; "
    "mean_fall_time_s: the mean over the trials of that force that fell (null if none did).",
    "pushes: the pushes that acted on the trial, counted at their first step (one cut short by a fall counts).",
    "max_force_survived_<q>: the largest force of the sweep at which at least q% of the trials survived, and at "
    "every smaller force of the sweep; null if the smallest force already falls short.",
)


class PushSweepError(UserError, ValueError):
    """A push sweep that cannot run as asked: a task without pushes, bad forces or a bad duration."""


def check_push_task(task: str) -> None:
    """A task whose env takes no `push_force` evaluation option is one clear error, before anything is built."""
    task_class = task_registry.get_task_class(task)
    if PUSH_OPTION not in getattr(task_class, "evaluation_options", ()):
        raise PushSweepError(
            f"the push sweep needs a task with fixed-force pushes (the {PUSH_OPTION!r} evaluation "
            f"option) and task {task!r} ({task_class.__name__}) has none"
        )


def check_forces(forces: Sequence[float]) -> list[float]:
    """The sweep's forces (N) as floats: at least one, each finite and >= 0, strictly increasing."""
    values = [float(f) for f in forces]
    if not values:
        raise PushSweepError("the push sweep needs at least one force (--forces F [F ...], in N)")
    bad = [f for f in values if not (math.isfinite(f) and f >= 0)]
    if bad:
        raise PushSweepError(f"push forces (--forces) must be finite and >= 0 N, got {bad}")
    if any(b <= a for a, b in zip(values, values[1:])):
        raise PushSweepError(f"push forces (--forces) must be strictly increasing (each once), got {values}")
    return values


def check_seconds(seconds: float | None) -> None:
    """The rollout's length: None (the task's episode length) or a finite duration > 0 (s)."""
    if seconds is not None and not (math.isfinite(seconds) and seconds > 0):
        raise PushSweepError(f"seconds (--seconds) must be a finite duration > 0, got {seconds}")


@dataclass
class PushSweepRequest(RolloutRequest):
    """`push_sweep`'s arguments, checked on construction (`resets` trials per force)."""

    task: str = "g1_stand"
    forces: Sequence[float] = DEFAULT_FORCES
    seconds: float | None = None  # None: the task's episode length
    early_exit: bool = True

    def __post_init__(self) -> None:
        self.forces = check_forces(self.forces)
        check_seconds(self.seconds)
        super().__post_init__()


# ==============================================================================================================
# The trials: per-env bookkeeping on the device, then per-force figures
# ==============================================================================================================


class PushTrials:
    """Per-trial figures of a push sweep on the device, one control step at a time (`roll_out`'s recorder).

    A trial is env k's first episode: its steps after its first termination or time-out (the env resets it) are
    ignored. `record` sees each step's post-physics, pre-reset state.
    """

    def __init__(self, env: Any):
        n, dev = env.num_envs, env.device
        self.dt = float(env.dt)
        self.step_index = torch.zeros((), dtype=torch.long, device=dev)  # control steps recorded (on the device)
        self.active = torch.ones(n, dtype=torch.bool, device=dev)  # not ended before the current step
        self.fell = torch.zeros(n, dtype=torch.bool, device=dev)
        self.steps = torch.zeros(n, dtype=torch.long, device=dev)  # the trial's steps, its last one included
        self.pushes = torch.zeros(n, dtype=torch.long, device=dev)
        self.max_tilt = torch.zeros(n, device=dev)  # rad
        self._was_acting = torch.zeros(n, dtype=torch.bool, device=dev)

    def record(self, env: Any) -> None:
        act, acting = self.active, env.push_acting
        # Pushes are separated by more than their duration (G1Stand checks), so each one starts one acting run.
        self.pushes += (act & acting & ~self._was_acting).long()
        self._was_acting = acting
        self.max_tilt = torch.where(act, torch.maximum(self.max_tilt, env.trunk_tilt), self.max_tilt)
        self.steps += act.long()
        self.fell |= act & env.terminated_buf
        self.active = act & ~env.reset_buf
        self.step_index += 1

    @property
    def t(self) -> int:
        """Control steps recorded so far (one host sync)."""
        return int(self.step_index)

    @property
    def all_finished(self) -> Tensor:
        return ~self.active.any()

    def fall_time_s(self) -> Tensor:
        """(N,) the end of the trial's last step (s) for a trial that fell, NaN for one that survived."""
        t = self.steps.float() * self.dt
        return torch.where(self.fell, t, torch.full_like(t, math.nan))


def max_force_survived(forces: Sequence[float], survival_pct: Sequence[float], threshold_pct: float) -> float | None:
    """The largest of `forces` (increasing) at which, and at every smaller one, at least `threshold_pct` % of the
    trials survived; None if the smallest falls short (a NaN rate, a force without trials, falls short too)."""
    forces = check_forces(forces)
    if len(survival_pct) != len(forces):
        raise ValueError(f"{len(forces)} forces and {len(survival_pct)} survival rates")
    best = None
    for force, rate in zip(forces, survival_pct):
        if not rate >= threshold_pct:
            break
        best = force
    return best


def summarise(
    forces: Sequence[float], force_index: Tensor, survived: Tensor, fall_time_s: Tensor, pushes: Tensor
) -> dict:
    """Per force (`forces[force_index[k]]` is trial k's): trials, survived, survival_pct, mean_fall_time_s (over the
    trials that fell; NaN if none did), mean_pushes; overall: trials, survival_pct, max_force_survived_<q>."""
    idx, ok = force_index.long().cpu(), survived.bool().cpu()
    fall, pushes = fall_time_s.double().cpu(), pushes.double().cpu()
    rows = []
    for i, force in enumerate(forces):
        sel = idx == i
        n, fell = int(sel.sum()), sel & ~ok
        rows.append(
            {
                "force_N": float(force),
                "trials": n,
                "survived": int((sel & ok).sum()),
                "survival_pct": 100.0 * float((sel & ok).sum()) / n if n else math.nan,
                "mean_fall_time_s": float(fall[fell].mean()) if bool(fell.any()) else math.nan,
                "mean_pushes": float(pushes[sel].mean()) if n else math.nan,
            }
        )
    rates = [r["survival_pct"] for r in rows]
    overall: dict[str, Any] = {"trials": int(idx.numel()), "survival_pct": 100.0 * float(ok.double().mean())}
    for q in SURVIVAL_THRESHOLDS_PCT:
        overall[f"max_force_survived_{q}"] = max_force_survived(forces, rates, q)
    return {"forces": rows, "overall": overall}


@dataclass
class PushSweepResult:
    """What one push sweep produced; `to_json()` is evaluation_push.json, `markdown()` its table."""

    summary: dict
    trials: dict[str, list]
    meta: dict = field(default_factory=dict)

    @property
    def overall(self) -> dict:
        return self.summary["overall"]

    def markdown(self) -> str:
        lines = ["| Force (N) | Trials | Survived (%) | Mean fall time (s) |", "|---:|---:|---:|---:|"]
        for r in self.summary["forces"]:
            rate, fall = r["survival_pct"], r["mean_fall_time_s"]
            lines.append(
                f"| {r['force_N']:g} | {r['trials']} | {'N/A' if math.isnan(rate) else f'{rate:.1f}'} | "
                f"{'no falls' if math.isnan(fall) else f'{fall:.2f}'} |"
            )
        lines.append("")
        for q in SURVIVAL_THRESHOLDS_PCT:
            force = self.overall[f"max_force_survived_{q}"]
            said = "none (the smallest force falls short)" if force is None else f"{force:g} N"
            lines.append(f"Largest force survived by >= {q}% of the trials (and every smaller force): {said}.")
        return "\n".join(lines)

    def to_json(self) -> dict:
        return {
            "schema": SCHEMA,
            **self.meta,
            "summary": self.summary,
            "table_markdown": self.markdown(),
            "trials": self.trials,
        }


# ==============================================================================================================
# The sweep: check the request, build the env, load the policy, give every env its force, roll out, report
# ==============================================================================================================


def sweep_steps(request: PushSweepRequest, env_cfg: Any) -> int:
    """Control steps of the rollout: `seconds`, or the task's episode length."""
    dt = env_cfg.sim.dt * env_cfg.sim.substeps
    seconds = env_cfg.env.episode_length_s if request.seconds is None else request.seconds
    steps = int(round(seconds / dt))
    if steps < 1:
        raise PushSweepError(f"seconds (--seconds) {seconds:g} is shorter than one control step ({dt:g} s)")
    return steps


def push_sweep(
    checkpoint: str | Path,
    *,
    task: str = "g1_stand",
    forces: Sequence[float] = DEFAULT_FORCES,
    resets: int = 50,
    seconds: float | None = None,
    backend: str = "warp",
    device: str | None = None,
    seed: int = 1,
    overrides: list[str] | None = None,
    early_exit: bool = True,
    progress: bool | None = None,
) -> PushSweepResult:
    """Sweep one checkpoint over `forces` (N, increasing) x `resets` trials in a freshly built env (one per trial).

    Args:
        checkpoint: a `model_<it>.pt` of the task.
        seconds: the rollout's (and every episode's) length; None: the task's `env.episode_length_s`.
        backend: "warp" (MuJoCo Warp) or "mujoco" (MuJoCo's C simulator), as `sts_gym.sim.BACKENDS`.
        overrides: `--set KEY=VALUE` config overrides (e.g. `push.interval_s=(1.0, 2.0)`).
        early_exit: stop stepping once every trial has fallen (checked every 50 steps).
        progress: a bar of the rollout's steps (None: only when stdout is a terminal).
    """
    import sts_gym.tasks  # noqa: F401  (registers the tasks)

    started = time.perf_counter()
    check_push_task(task)
    request = PushSweepRequest(
        checkpoint=Path(checkpoint),
        task=task,
        forces=forces,
        resets=resets,
        seconds=seconds,
        backend=backend,
        device=device,
        seed=seed,
        overrides=overrides or [],
        early_exit=early_exit,
        progress=progress,
    )
    env_cfg, train_cfg = rollout_cfgs(request)
    steps = sweep_steps(request, env_cfg)
    env_cfg.env.episode_length_s = steps * env_cfg.sim.dt * env_cfg.sim.substeps
    env = build_rollout_env(request, env_cfg, len(request.forces) * request.resets)
    try:
        act, iteration, infos = load_checkpoint(env, train_cfg, request.checkpoint)
        force_index = torch.arange(len(request.forces), device=env.device).repeat_interleave(request.resets)
        env.set_evaluation_mode(**{PUSH_OPTION: torch.tensor(request.forces, device=env.device)[force_index]})
        t = time.perf_counter()
        trials = roll_out(
            env, act, steps, PushTrials, early_exit_interval=50 if request.early_exit else 0, progress=request.progress
        )
        if on_cuda(env):
            torch.cuda.synchronize()
        rollout_s = time.perf_counter() - t
        return _report(request, env, trials, force_index, steps, iteration, infos, started, rollout_s)
    finally:
        env.sim.close()


def _report(
    request: PushSweepRequest,
    env: Any,
    trials: PushTrials,
    force_index: Tensor,
    steps: int,
    iteration: int,
    infos: dict,
    started: float,
    rollout_s: float,
) -> PushSweepResult:
    from sts_gym.utils.runner import ENV_STATE_KEY  # imports rsl-rl

    survived, fall = ~trials.fell.cpu(), trials.fall_time_s().cpu()
    idx = force_index.cpu()
    summary = summarise(request.forces, idx, survived, fall, trials.pushes)
    per_trial = {
        "force_N": [request.forces[i] for i in idx.tolist()],
        "survived": survived.tolist(),
        "fall_time_s": fall.tolist(),
        "pushes": trials.pushes.cpu().tolist(),
        "max_tilt_rad": trials.max_tilt.cpu().tolist(),
        "steps": trials.steps.cpu().tolist(),
    }
    dt, push = float(env.dt), env.cfg.push
    notes = list(NOTES)
    if steps < int(round(push.interval_s[0] / dt)):
        notes.append(
            f"No push comes within the rollout: it is shorter than the first push's earliest time "
            f"({push.interval_s[0]:g} s)."
        )
    meta = {
        **run_meta(request, env, iteration),
        "protocol": {
            "forces_N": list(request.forces),
            "resets_per_force": request.resets,
            "num_trials": env.num_envs,
            "seconds": steps * dt,
            "steps": steps,
            "control_dt_s": dt,
            "push_duration_s": float(push.duration_s),
            "push_interval_s": [float(t) for t in push.interval_s],
            "deterministic_policy": True,
            "observation_noise": bool(env.cfg.noise.add_noise),
            "beta_max": float(env.beta_max.mean()),
            "env_state_in_checkpoint": ENV_STATE_KEY in infos,
            "config_overrides": list(request.overrides),
        },
        "steps_run": trials.t,
        "wall_time_s": {"total": round(time.perf_counter() - started, 3), "rollout": round(rollout_s, 3)},
        "buffer_usage": env.sim.buffer_usage(),
        "notes": notes,
    }
    return PushSweepResult(summary=summary, trials=per_trial, meta=meta)
