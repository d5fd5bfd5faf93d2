"""The paper's deterministic, force-free evaluator (Sec. 3, Table 3), as steps that `evaluate` composes:

1. `EvalRequest`: the arguments, checked; the device and the seed resolved.
2. `evaluation_cfgs`, `seated_starts`, `build_eval_env`: the task's configs set for the protocol, the lanes the
   trials start in (the task's pose library, or the IK generator for `seat_heights`), one env per trial.
3. `load_policy`: the checkpoint's deterministic policy and curriculum state.
4. `place_trials`, `run_timed_trials`: a fixed seated pose per trial, then the batched rollout of
   `sts_gym.tasks.g1_sts.eval.trials` (which defines the per-trial figures).
5. `make_report`: the `EvalResult` (`sts_gym.tasks.g1_sts.eval.result`), which `write_result` writes as
   evaluation.json/.md.

`RolloutRequest`, `rollout_cfgs`, `build_rollout_env` and `load_checkpoint` are the protocol-free part of steps
1-3, which the push sweep (`sts_gym.tasks.g1_stand.push_sweep`) shares.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from sts_gym import STS_GYM_ROOT
from sts_gym.envs.mdp import metrics
from sts_gym.eval.rollout import (
    EvaluationRequestError,
    RolloutRequest,
    build_rollout_env,
    load_checkpoint,
    on_cuda,
    rollout_cfgs,
    run_meta,
)
from sts_gym.tasks.g1_sts.eval.result import EvalResult
from sts_gym.tasks.g1_sts.eval.trials import Protocol, TrialAccumulator, released_test_failures, run_trials
from sts_gym.tasks.g1_sts.poses.generator import generate
from sts_gym.tasks.g1_sts.poses.library import PoseLibrary, library_lanes
from sts_gym.utils.errors import UserError
from sts_gym.utils.overrides import apply_overrides
from sts_gym.utils.task_registry import task_registry

NOTES = (
    "Energy integrates |tau . qdot| once per control step (applied actuator force from the forward pass at the start "
    "of the step's last physics substep, joint velocity at the end of the step) times the control dt (0.02 s), "
    "not over the 10 physics substeps.",
    "DoF jitter uses the seated start as q_{-1}; action jitter uses a_{-1} = 0.",
    "Means other than success/fall exclude early-terminated trials; 'overall' is the mean of the per-lane figures.",
    "The curriculum is frozen during evaluation: the assist force is 0 and beta_max is the final curriculum level's "
    "(a global-gate or earlier checkpoint, or one trained with other levels than the config's: the beta_max it was "
    "trained at).",
)


# ==============================================================================================================
# Evaluation-order poses: every trial of a lane gets its own pose
# ==============================================================================================================


class EnumeratedPoses(PoseLibrary):
    """A PoseLibrary whose `sample` returns a fixed pose per env (`fixed_index`, (N,)) instead of a random one."""

    fixed_index: Tensor

    @classmethod
    def wrap(cls, lib: PoseLibrary, fixed_index: Tensor) -> EnumeratedPoses:
        out = cls(
            lib.seated_qpos,
            lib.standing_qpos,
            lib.lane,
            lib.seat_height,
            lib.head_height_seated,
            lib.head_height_standing,
            lib.lane_heights,
            lib.meta,
        )
        out.fixed_index = fixed_index.to(lib.device)
        return out

    def sample(self, lanes: Tensor, generator: torch.Generator | None = None) -> Tensor:
        if lanes.shape != self.fixed_index.shape:
            raise ValueError(f"EnumeratedPoses holds {self.fixed_index.numel()} envs, got lanes {tuple(lanes.shape)}")
        return self.fixed_index

    def to(self, device: str | torch.device) -> EnumeratedPoses:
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
    seat_heights: list[float],
    poses_per_lane: int,
    seed: int,
    device: str,
    workers: int = 2,
    progress: bool | None = False,
) -> PoseLibrary:
    """A pose library with one lane per given seat height, drawn by the IK generator (no seat jitter)."""
    arrays = generate(
        [float(h) for h in seat_heights],
        poses_per_lane=poses_per_lane,
        seed=seed,
        workers=workers,
        progress=progress,
        seat_jitter=0.0,
    )
    return PoseLibrary.from_arrays(arrays, device=device)


# ==============================================================================================================
# The evaluation, step by step: check the request, build the env, load the policy, run the trials, report
# ==============================================================================================================

TRACE_MODES = ("none", "lanes", "all")


@dataclass
class EvalRequest(RolloutRequest):
    """`evaluate`'s arguments, checked on construction (one seed for the env, the pose draw and the generator)."""

    task: str = "g1_sts"
    lanes: int | None = None
    seat_heights: list[float] | None = None
    protocol: Protocol = field(default_factory=Protocol)
    trace: str = "none"
    generator_workers: int = 2
    early_exit: bool = True
    # Off the protocol: run at this action bound instead of the checkpoint's (None), to see how much the bound limits
    # a policy (e.g. its rise time). The policy observes beta_max, so it sees the bound it runs at.
    beta_max: float | None = None

    def __post_init__(self) -> None:
        if self.trace not in TRACE_MODES:
            raise EvaluationRequestError(f"trace must be 'none', 'lanes' or 'all', got {self.trace!r}")
        if self.beta_max is not None and not (math.isfinite(self.beta_max) and self.beta_max > 0):
            raise EvaluationRequestError(
                f"beta_max must be a positive number (the delta law's action bound), got {self.beta_max}"
            )
        if self.seat_heights is not None:
            if self.lanes is not None and self.lanes != len(self.seat_heights):
                raise EvaluationRequestError(
                    f"--lanes {self.lanes} conflicts with {len(self.seat_heights)} --seat-heights (one lane each)"
                )
            if not self.seat_heights:
                raise EvaluationRequestError("seat_heights is empty")
        super().__post_init__()


class NotSitToStandError(UserError, ValueError):
    """evaluate() was given a task without chair lanes (g1_stand)."""


def check_sit_to_stand_task(task: str) -> None:
    """The protocol places trials on chair lanes (`set_evaluation_mode(lanes=..., poses=...)`, G1Sts's): a task
    whose env takes neither option (g1_stand) is one clear error, before anything is loaded or built."""
    task_class = task_registry.get_task_class(task)
    if not {"lanes", "poses"} <= set(getattr(task_class, "evaluation_options", ())):
        raise NotSitToStandError(
            f"evaluate.py runs the sit-to-stand protocol (chair lanes, seated starts) and task {task!r} "
            f"({task_class.__name__}) has no chairs; roll it out with play.py --task={task} instead"
        )


def evaluation_cfgs(request: EvalRequest) -> tuple[Any, Any]:
    """`rollout_cfgs` with episodes of `protocol.steps` control steps."""
    env_cfg, train_cfg = rollout_cfgs(request)
    env_cfg.env.episode_length_s = request.protocol.steps * env_cfg.sim.dt * env_cfg.sim.substeps
    return env_cfg, train_cfg


@dataclass
class SeatedStarts:
    """The lanes the trials start in: lanes 0..num_lanes-1 of `library`, or of the env's own pose library (None)."""

    num_lanes: int
    library: PoseLibrary | None
    generation_s: float  # time the IK generator took (0 for the env's library)


def seated_starts(request: EvalRequest, env_cfg: Any) -> SeatedStarts:
    """With `seat_heights`, a library of one lane per seat drawn by the IK generator; else the requested lanes of
    the task's pose library, which must have them."""
    if request.seat_heights is not None:
        t = time.perf_counter()
        library = library_for_seat_heights(
            request.seat_heights,
            request.resets,
            request.seed,
            request.device,
            request.generator_workers,
            request.progress,
        )
        return SeatedStarts(len(request.seat_heights), library, time.perf_counter() - t)
    available = library_lanes(Path(env_cfg.asset.pose_library.format(STS_GYM_ROOT=STS_GYM_ROOT)))
    num_lanes = available if request.lanes is None else request.lanes
    if not 1 <= num_lanes <= available:
        raise EvaluationRequestError(f"--lanes must be in 1..{available} (the pose library's lanes), got {num_lanes}")
    return SeatedStarts(num_lanes, None, 0.0)


def check_lanes_exist(task: str, lanes: int | None, overrides: list[str]) -> None:
    """Before anything is loaded or trained: `lanes` (--lanes) must not exceed the lanes of the task's pose library
    (its config with `overrides`); EvaluationRequestError if it does."""
    if lanes is None:
        return
    env_cfg, _ = task_registry.get_cfgs(task)
    apply_overrides(env_cfg, None, overrides)
    available = library_lanes(Path(env_cfg.asset.pose_library.format(STS_GYM_ROOT=STS_GYM_ROOT)))
    if not 1 <= lanes <= available:
        raise EvaluationRequestError(f"--lanes must be in 1..{available} (the pose library's lanes), got {lanes}")


def build_eval_env(request: EvalRequest, env_cfg: Any, num_lanes: int) -> Any:
    """`build_rollout_env` with one world per trial: `num_lanes` x `resets`."""
    return build_rollout_env(request, env_cfg, num_lanes * request.resets)


@dataclass
class LoadedPolicy:
    """A checkpoint's deterministic policy, and what loading it restored."""

    act: Callable[[Any], Tensor]  # observations -> the policy's deterministic action (sts_gym.utils.distributions)
    iteration: int
    beta_max: float  # the action bound the evaluation runs at
    f_max_in_checkpoint: float
    curriculum_state_in_checkpoint: bool


def load_policy(env: Any, train_cfg: Any, checkpoint: Path, beta_max: float | None = None) -> LoadedPolicy:
    """`load_checkpoint`; its curriculum state (when saved) sets the env's beta_max, unless `beta_max` is given."""
    from sts_gym.utils.runner import ENV_STATE_KEY  # imports rsl-rl

    act, iteration, infos = load_checkpoint(env, train_cfg, checkpoint)
    if beta_max is not None:
        env.curriculum.eval_beta_override = float(beta_max)
    return LoadedPolicy(
        act=act,
        iteration=iteration,
        beta_max=env.curriculum.eval_beta_max(),
        f_max_in_checkpoint=float(env.curriculum.f_max.mean()),
        curriculum_state_in_checkpoint=ENV_STATE_KEY in infos,
    )


@dataclass
class TrialLayout:
    """Which lane and seated pose each env's trial has, and which envs keep a full time series."""

    num_lanes: int
    lane: Tensor  # (N,) env k runs lane k // resets
    poses: EnumeratedPoses
    trace_envs: Tensor | None


def place_trials(env: Any, request: EvalRequest, starts: SeatedStarts) -> TrialLayout:
    """Give every env its lane and its own seated pose, and put the env in evaluation mode."""
    lane = torch.arange(starts.num_lanes, device=env.device).repeat_interleave(request.resets)
    poses = assign_poses(env.poses if starts.library is None else starts.library, lane, request.seed)
    env.set_evaluation_mode(lanes=lane, poses=poses)
    trace_envs = None
    if request.trace == "lanes":
        trace_envs = torch.arange(starts.num_lanes, device=env.device) * request.resets
    elif request.trace == "all":
        trace_envs = torch.arange(env.num_envs, device=env.device)
    return TrialLayout(starts.num_lanes, lane, poses, trace_envs)


def run_timed_trials(
    env: Any, policy: LoadedPolicy, request: EvalRequest, layout: TrialLayout
) -> tuple[TrialAccumulator, float]:
    """`run_trials` with the request's options; returns the accumulator and the rollout's wall time (s)."""
    t = time.perf_counter()
    acc = run_trials(
        env,
        policy.act,
        request.protocol,
        layout.trace_envs,
        early_exit_interval=50 if request.early_exit else 0,
        progress=request.progress,
    )
    if on_cuda(env):
        torch.cuda.synchronize()
    return acc, time.perf_counter() - t


@dataclass
class WallTimes:
    """Where the evaluation's time went (evaluation.json's wall_time_s)."""

    started: float  # time.perf_counter() when the evaluation began
    rollout_s: float
    pose_generation_s: float


def make_report(
    request: EvalRequest, env: Any, policy: LoadedPolicy, layout: TrialLayout, acc: TrialAccumulator, times: WallTimes
) -> EvalResult:
    """The evaluation's `EvalResult`: Table 3's summary, every trial, the traces and the run's metadata."""
    per_trial = {k: v.cpu() for k, v in acc.per_trial().items()}
    terminated, success = acc.terminated.cpu(), acc.success().cpu()
    lane, poses, num_lanes = layout.lane.cpu(), layout.poses, layout.num_lanes
    released = acc.success_released_test().cpu()
    summary = metrics.summarise(
        per_trial, lane, terminated, success, num_lanes, percentages={"success_released_test_pct": released}
    )
    for k, row in summary["lanes"].items():
        row["seat_height_nominal"] = float(poses.lane_heights[int(k)])
    failure, unbalanced_parts, failures = acc.failure_causes()
    return EvalResult(
        summary=summary,
        per_trial=per_trial,
        lane=lane,
        pose_index=poses.fixed_index.cpu(),
        seat_height=poses.seat_height[poses.fixed_index].cpu(),
        terminated=terminated,
        success=success,
        steps=acc.alive_steps.long().cpu(),
        lane_heights=list(poses.lane_heights),
        trace={k: v.cpu() for k, v in acc.stacked_trace().items()},
        trace_envs=[] if layout.trace_envs is None else layout.trace_envs.cpu().tolist(),
        joints_past_range=_joints_past_range(acc, env.joint_names),
        joints_at_clip_rising=_joints_at_clip_rising(acc, env.joint_names),
        joints_at_edge_standing=_joints_at_edge_standing(acc, env.joint_names),
        edge_rad=acc.edge,
        released_test=released_test_failures(
            success,
            released,
            per_trial["released_tilt_final_max"],
            per_trial["capture_inside_final"],
            request.protocol.trunk_tilt_max,
        ),
        failure=failure,
        unbalanced_parts=unbalanced_parts,
        failures=failures,
        meta=_meta(request, env, policy, num_lanes, acc, times),
        env_info={
            "mj_model": env.mj_model,
            "seat_geom": env.seat_geom,
            "joint_names": list(env.joint_names),
            "dt": float(env.dt),
            "h_stand": float(env.cfg.rise.h_stand),
            "h0": poses.head_height_seated[poses.fixed_index].cpu(),
            "torque_limits": env.torque_limits.cpu(),
            "seated_qpos": poses.seated_qpos[poses.fixed_index].cpu(),
            "qpos_idx": env.qpos_idx.cpu(),
        },
    )


def _joints_past_range(acc: TrialAccumulator, joint_names: list[str]) -> dict[str, float]:
    shares = acc.joints_past_range().cpu().tolist()
    ranked = sorted(zip(joint_names, shares), key=lambda js: -js[1])
    return {j: v for j, v in ranked if v > 0.0}


def _joints_at_clip_rising(acc: TrialAccumulator, joint_names: list[str]) -> dict[str, float]:
    shares = acc.joints_at_clip_rising(acc.first_stand >= 0).cpu().tolist()
    if all(math.isnan(v) for v in shares):
        return {}
    return dict(sorted(zip(joint_names, shares), key=lambda js: -js[1]))


def _joints_at_edge_standing(acc: TrialAccumulator, joint_names: list[str]) -> dict[str, float]:
    shares = acc.joints_at_edge_standing().cpu().tolist()
    ranked = sorted(zip(joint_names, shares), key=lambda js: -js[1])
    return {j: v for j, v in ranked if v > 0.0}  # NaN (no trial stood) and 0 left out


def _meta(
    request: EvalRequest, env: Any, policy: LoadedPolicy, num_lanes: int, acc: TrialAccumulator, times: WallTimes
) -> dict:
    """evaluation.json's fields other than the figures: what was run, on what, with which protocol, how long."""
    from sts_gym.utils.distributions import deterministic_action_name  # imports rsl-rl

    env_state = policy.curriculum_state_in_checkpoint
    return {
        **run_meta(request, env, policy.iteration),
        "protocol": {
            **asdict(request.protocol),
            "lanes": num_lanes,
            "resets_per_lane": request.resets,
            "num_trials": env.num_envs,
            "control_dt_s": float(env.dt),
            "final_window_steps": acc.final_steps,
            "energy_window_steps": acc.energy_steps,
            "deterministic_policy": True,
            "deterministic_action": deterministic_action_name(policy.act),
            "assist_force_N": float(env.assist_force.abs().max()),
            "observation_noise": bool(env.cfg.noise.add_noise),
            "beta_max": policy.beta_max,
            "beta_max_from": "checkpoint" if request.beta_max is None else "request (off the protocol)",
            "f_max_in_checkpoint": policy.f_max_in_checkpoint,
            "curriculum_state_in_checkpoint": env_state,
            "seat_heights_generated": None
            if request.seat_heights is None
            else [float(h) for h in request.seat_heights],
            "config_overrides": list(request.overrides),
        },
        "steps_run": acc.t,
        "wall_time_s": {
            "total": round(time.perf_counter() - times.started, 3),
            "rollout": round(times.rollout_s, 3),
            "pose_generation": round(times.pose_generation_s, 3),
        },
        "buffer_usage": env.sim.buffer_usage(),
        "notes": list(NOTES)
        + (
            []
            if env_state
            else ["The checkpoint holds no curriculum state: beta_max is this config's final curriculum level's."]
        ),
    }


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
    beta_max: float | None = None,
) -> EvalResult:
    """Evaluate one checkpoint with the paper's protocol in a freshly built env (num_envs = lanes x resets).

    Args:
        checkpoint: a `model_<it>.pt` written by `StsRunner` (its curriculum state sets beta_max).
        lanes: evaluate lanes 0..lanes-1 of the task's pose library (default: all); not with `seat_heights`.
        resets: trials per lane.
        seat_heights: evaluate these seat tops instead (one lane each, seated starts from the IK generator).
        backend: "warp" (MuJoCo Warp) or "mujoco" (MuJoCo's C simulator), as `sts_gym.sim.BACKENDS`.
        trace: "none", "lanes" (full time series of the first trial of each lane, for figures) or "all".
        logdir: not used (an evaluation makes no run folder); kept for callers that pass it.
        early_exit: stop stepping once every trial has ended (False: always run `protocol.steps`, for timing).
        overrides: `--set KEY=VALUE` config overrides (e.g. the joint friction a checkpoint was trained with).
        progress: a bar of the rollout's steps (None: only when stdout is a terminal).
        beta_max: run at this action bound instead of the checkpoint's (off the protocol; recorded in the file).
    """
    import sts_gym.tasks  # noqa: F401  (registers the tasks)

    started = time.perf_counter()
    check_sit_to_stand_task(task)
    request = EvalRequest(
        checkpoint=Path(checkpoint),
        task=task,
        lanes=lanes,
        resets=resets,
        seat_heights=seat_heights,
        protocol=protocol or Protocol(),
        backend=backend,
        device=device,
        seed=seed,
        trace=trace,
        generator_workers=generator_workers,
        early_exit=early_exit,
        overrides=overrides or [],
        progress=progress,
        beta_max=beta_max,
    )
    env_cfg, train_cfg = evaluation_cfgs(request)
    starts = seated_starts(request, env_cfg)
    env = build_eval_env(request, env_cfg, starts.num_lanes)
    try:
        policy = load_policy(env, train_cfg, request.checkpoint, request.beta_max)
        layout = place_trials(env, request, starts)
        acc, rollout_s = run_timed_trials(env, policy, request, layout)
        return make_report(request, env, policy, layout, acc, WallTimes(started, rollout_s, starts.generation_s))
    finally:
        env.sim.close()
