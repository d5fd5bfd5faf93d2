"""What every evaluation protocol of a checkpoint shares, whatever the task: the request's common arguments
(`RolloutRequest`), the task's configs for a rollout (`rollout_cfgs`), the env (`build_rollout_env`), the
checkpoint's deterministic policy (`load_checkpoint`), the batched rollout loop over a step recorder (`roll_out`)
and the fields every evaluation file opens with (`run_meta`).

A task's protocol (g1_sts's in `sts_gym/tasks/g1_sts/eval/`, g1_stand's push sweep) builds on these and adds
the protocol-specific rest.
"""

from __future__ import annotations

import argparse
import typing
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from sts_gym import STS_GYM_ROOT
from sts_gym.envs.base.rollout_checks import NonFiniteWatch
from sts_gym.sim import BACKENDS as SIM_BACKENDS
from sts_gym.utils.checkpoints import file_sha256
from sts_gym.utils.devices import resolve_device
from sts_gym.utils.errors import UserError
from sts_gym.utils.overrides import apply_overrides
from sts_gym.utils.progress import progress_bar
from sts_gym.utils.seeding import MAX_SEED, random_seed
from sts_gym.utils.task_registry import task_registry
from sts_gym.utils.trained_config import warn_if_trained_differently

BACKENDS = tuple(SIM_BACKENDS)  # the simulators `sts_gym.sim.make_sim` builds (the env calls it)


class EvaluationRequestError(UserError, ValueError):
    """An evaluation asked for with arguments it cannot run with (too many lanes, no resets, an unknown backend)."""


@dataclass
class RolloutRequest:
    """What every evaluation rollout of a checkpoint takes (the sit-to-stand protocol's, the push sweep's), checked
    on construction; `device` becomes a concrete device and a `seed` of -1 a drawn one."""

    checkpoint: Path
    task: str = ""
    resets: int = 50
    backend: str = "warp"
    device: str | None = None
    seed: int = 1
    overrides: list[str] = field(default_factory=list)
    progress: bool | None = None
    # Robot fields the checkpoint's saved env config has otherwise than the rollout's (`rollout_cfgs` fills it in;
    # utils/trained_config.py); [] when they match.
    trained_config_differences: list[dict] = field(default_factory=list, init=False)

    def __post_init__(self) -> None:
        if self.resets < 1:
            raise EvaluationRequestError(f"resets must be >= 1, got {self.resets}")
        if self.backend not in BACKENDS:
            raise EvaluationRequestError(f"backend must be {' or '.join(map(repr, BACKENDS))}, got {self.backend!r}")
        self.checkpoint = Path(self.checkpoint)
        if not self.checkpoint.is_file():
            raise FileNotFoundError(f"checkpoint not found: {self.checkpoint}")
        self.seed = random_seed() if self.seed == -1 else int(self.seed)
        if not 0 <= self.seed <= MAX_SEED:
            raise EvaluationRequestError(f"seed must be -1 (random) or in [0, {MAX_SEED}], got {self.seed}")
        self.device = resolve_device(self.device)
        self.overrides = list(self.overrides)


def rollout_cfgs(request: RolloutRequest) -> tuple[Any, Any]:
    """The task's `(env_cfg, train_cfg)` for an evaluation rollout: the `--set` overrides, the backend, no
    observation noise (the caller sets the episode length, `build_rollout_env` the batch size)."""
    env_cfg, train_cfg = task_registry.get_cfgs(request.task)
    apply_overrides(env_cfg, train_cfg, request.overrides)
    env_cfg.sim.backend = request.backend
    env_cfg.noise.add_noise = False
    request.trained_config_differences = warn_if_trained_differently(request.checkpoint, env_cfg, "evaluate")
    return env_cfg, train_cfg


def build_rollout_env(request: RolloutRequest, env_cfg: Any, num_envs: int) -> Any:
    """The task's env with `num_envs` worlds (one per trial), headless, seeded with the request's seed."""
    env_cfg.env.num_envs = num_envs
    env_cfg.seed = request.seed
    return task_registry.build_env(request.task, env_cfg, request.device, headless=True)


def load_checkpoint(env: Any, train_cfg: Any, checkpoint: Path) -> tuple[Callable[[Any], Tensor], int, dict]:
    """Load `checkpoint` into a runner over `env` (the env's saved state too, when the checkpoint holds it):
    the policy's deterministic action (observations -> actions; its mean, or E[clip(a)] for a
    `ClippedGaussianDistribution`), the checkpoint's iteration and the saved infos."""
    runner = task_registry.build_runner(env, train_cfg)
    infos = runner.load(str(checkpoint), map_location=env.device) or {}
    iteration = int(getattr(runner, "current_learning_iteration", -1))
    return runner.get_inference_policy(env.device), iteration, infos


def on_cuda(env: Any) -> bool:
    return str(env.device).startswith("cuda")


def device_name(env: Any) -> str:
    """The env's GPU model, or "cpu"."""
    return torch.cuda.get_device_name(env.device) if on_cuda(env) else "cpu"


def env_step_mode(env: Any) -> str:
    """How the rollout stepped: "captured" (the env step replayed as one CUDA graph), "eager", or "eager (capture
    failed: ...)"."""
    graph = getattr(env, "step_graph", None)
    if graph is None:
        return "eager"
    if graph.failure:
        return f"eager (capture failed: {graph.failure})"
    return "captured" if graph.captures else "eager"


def recorded_path(path: str | Path) -> str:
    """A checkpoint as an evaluation file records it: relative to the repository root when inside it (a shipped
    file then names no one's home folder), else absolute."""
    resolved = Path(path).resolve()
    try:
        return resolved.relative_to(STS_GYM_ROOT).as_posix()
    except ValueError:
        return str(resolved)


def run_meta(request: RolloutRequest, env: Any, iteration: int) -> dict:
    """The fields an evaluation file of any protocol opens with: the checkpoint, the machine, how the env stepped."""
    return {
        "task": request.task,
        "checkpoint": recorded_path(request.checkpoint),
        "checkpoint_sha256": file_sha256(request.checkpoint),  # the path goes stale when a release is archived
        "checkpoint_iteration": iteration,
        "device": str(env.device),
        "device_name": device_name(env),
        "backend": request.backend,
        "env_step": env_step_mode(env),
        "seed": int(env.cfg.seed),
        "trained_config_differences": request.trained_config_differences,
    }


class StepRecorder(typing.Protocol):
    """What `roll_out` feeds every control step: `record(env)` (post-physics, pre-reset) and whether every
    trial has ended."""

    def record(self, env: Any) -> None: ...

    @property
    def all_finished(self) -> Tensor: ...


def roll_out(
    env: Any,
    policy: Callable,
    steps: int,
    make_recorder: Callable[[Any], StepRecorder],
    early_exit_interval: int = 50,
    progress: bool | None = None,
) -> StepRecorder:
    """Reset every env, build `make_recorder(env)` on the reset state and roll `policy` for `steps` steps with it
    observing each one (earlier, checked every `early_exit_interval` steps, once every trial has ended).

    Raises NonFiniteStateError, naming the world and the step, if any world went NaN/inf. `progress`: a bar of
    the steps done (None: only when stdout is a terminal).
    """
    with torch.no_grad():
        obs = env.reset()
        recorder = make_recorder(env)
        watch = NonFiniteWatch(env)
        env.step_observers.append(recorder.record)
        bar = progress_bar(total=steps, desc="evaluation", unit="step", show=progress)
        try:
            for t in range(steps):
                obs, _, _, _ = env.step(policy(obs))
                watch.record(env)
                bar.update()
                if early_exit_interval and (t + 1) % early_exit_interval == 0:
                    watch.check()
                    if bool(recorder.all_finished):
                        break
        finally:
            bar.close()
            env.step_observers.remove(recorder.record)
        watch.check()
    return recorder


def add_rollout_args(parser: argparse.ArgumentParser) -> argparse._ArgumentGroup:
    """The evaluation flags every protocol takes (on top of cli.add_common_args); returns their group, which a
    protocol's own flags may join."""
    g = parser.add_argument_group("evaluation protocol")
    g.add_argument(
        "--resets",
        type=int,
        default=None,
        help="trials per lane (default: 50 on CUDA, 2 on CPU); of a push sweep, per force (50; 4 on CPU)",
    )
    g.add_argument(
        "--backend",
        choices=BACKENDS,
        default="warp",
        help="physics: MuJoCo Warp (default) or MuJoCo's C simulator on CPU threads",
    )
    g.add_argument("--out", type=str, default=None, help="output folder (default: <run>/evaluation)")
    g.add_argument(
        "--no-progress",
        dest="no_progress",
        action="store_true",
        help="no progress bar of the rollout (there is none unless stdout is a terminal)",
    )
    return g


def check_rollout_args(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """parser.error for values no protocol can use."""
    if args.resets is not None and args.resets < 1:
        parser.error(f"--resets must be >= 1, got {args.resets}")


def default_resets(device: str | None, cpu: int = 2) -> int:
    """The paper's 50 trials per lane (per force) on CUDA, `cpu` (2) on CPU (where a 2000-step rollout is slow)."""
    try:
        dev = resolve_device(device)
    except ValueError:
        dev = "cpu"
    return 50 if dev.startswith("cuda") else cpu
