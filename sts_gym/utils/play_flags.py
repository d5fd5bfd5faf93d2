"""What play.py asks of a task: the flags it brings, each setting one `set_evaluation_mode` option of its env
(g1_sts's `--lane`, g1_stand's `--push_force`). The task's folder registers them (`task_registry.register_play_flag`),
so that play.py names no task; a flag given for a task whose env does not take its option is one clear error.

Kept light: no MuJoCo, Warp or torch here (the task's callbacks import what they need).
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class PlayFlag:
    """One play.py flag `--<dest>` of a task: its argparse type and help, the option it sets and how."""

    dest: str  # "lane": the flag is --lane, its value args.lane
    option: str  # the `set_evaluation_mode` option it sets ("lanes")
    type: type
    help: str
    video_suffix: str  # the video's name part, formatted with the value: "_lane{}" -> rollout_lane7.mp4
    # The option's value for the built env (may raise UnsupportedEvaluationOption for a value the env has not).
    to_option: Callable[[Any, Any], Any]  # (value, env) -> option value
    # parser.error message for a value no env could take (None: fine), checked when the arguments are parsed.
    check_value: Callable[[Any], str | None] | None = None
    # Raises UnsupportedEvaluationOption before anything is built (value, the task's env config, --set overrides).
    check_config: Callable[[Any, Any, list[str]], None] | None = None

    def add_to(self, group: argparse._ArgumentGroup) -> None:
        group.add_argument(f"--{self.dest}", type=self.type, default=None, help=self.help)
