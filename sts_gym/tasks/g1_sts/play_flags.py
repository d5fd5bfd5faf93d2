"""g1_sts's play.py flag (registered by `sts_gym.tasks.g1_sts`): --lane, the chair lane of env 0."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

from sts_gym import STS_GYM_ROOT
from sts_gym.envs.base.rollout_checks import UnsupportedEvaluationOption
from sts_gym.tasks.g1_sts.poses.library import library_lanes
from sts_gym.utils.overrides import apply_overrides
from sts_gym.utils.play_flags import PlayFlag


def check_lane(lane: int, env_cfg: Any, overrides: list[str]) -> None:
    """Before anything is built: --lane must be a lane of the task's pose library (its config with --set)."""
    env_cfg = copy.deepcopy(env_cfg)
    apply_overrides(env_cfg, None, overrides)
    lanes = library_lanes(Path(env_cfg.asset.pose_library.format(STS_GYM_ROOT=STS_GYM_ROOT)))
    if not 0 <= lane < lanes:
        raise UnsupportedEvaluationOption(
            f"--lane must be a chair lane of the pose library, 0..{lanes - 1}, got {lane}"
        )


def lanes_option(lane: int, env: Any) -> Any:
    """Every env on chair lane `lane` (play.py follows env 0)."""
    import torch

    if not 0 <= lane < env.num_lanes:
        raise UnsupportedEvaluationOption(f"--lane must be in 0..{env.num_lanes - 1}, got {lane}")
    return torch.full((env.num_envs,), lane)


LANE = PlayFlag(
    dest="lane",
    option="lanes",
    type=int,
    help="g1_sts: chair lane of env 0 (default: random)",
    video_suffix="_lane{}",
    to_option=lanes_option,
    check_config=check_lane,
)
