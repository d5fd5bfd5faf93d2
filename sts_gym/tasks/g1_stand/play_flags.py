"""g1_stand's play.py flag (registered by `sts_gym.tasks.g1_stand`): --push_force, every push's force."""

from __future__ import annotations

import math
from typing import Any

from sts_gym.utils.play_flags import PlayFlag


def check_push_force(force: float) -> str | None:
    if not (math.isfinite(force) and force >= 0):
        return f"--push_force must be a force >= 0 (N), got {force}"
    return None


def push_force_option(force: float, env: Any) -> float:
    return force


PUSH_FORCE = PlayFlag(
    dest="push_force",
    option="push_force",
    type=float,
    help="g1_stand: every push's force (N) at the task's intervals (default: 0, no pushes)",
    video_suffix="_push{:g}",
    to_option=push_force_option,
    check_value=check_push_force,
)
