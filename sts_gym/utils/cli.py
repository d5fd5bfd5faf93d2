"""The scripts' shared command line: the common and training flags, parsing them, and exiting on a UserError."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import TypeVar

from sts_gym.utils.devices import DEVICE_RE
from sts_gym.utils.errors import UserError
from sts_gym.utils.run_folders import DEFAULT_LOG_ROOT
from sts_gym.utils.seeding import MAX_SEED

Number = TypeVar("Number", int, float)


def _number_type(
    parse: Callable[[str], Number], valid: Callable[[Number], bool], kind: str, bounds: str
) -> Callable[[str], Number]:
    """An argparse ``type``: ``parse(text)``, which must hold ``valid``; the errors say the flag ``must be <kind>``
    (not a number) or ``must be <bounds>`` (out of range)."""

    def convert(text: str) -> Number:
        try:
            value = parse(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be {kind}, got {text!r}") from None
        if not valid(value):
            raise argparse.ArgumentTypeError(f"must be {bounds}, got {value}")
        return value

    return convert


_positive_int = _number_type(int, lambda v: v > 0, "a positive integer", "a positive integer")
_positive_float = _number_type(float, lambda v: 0 < v < float("inf"), "a positive number", "a positive number")
_seed_int = _number_type(
    int, lambda v: -1 <= v <= MAX_SEED, "an integer (-1 = random)", f"-1 (random) or in [0, {MAX_SEED}]"
)
_checkpoint_int = _number_type(
    int, lambda v: v >= -1, "an iteration number (-1 = latest)", ">= 0, or -1 for the latest"
)


def _device_str(text: str) -> str:
    if DEVICE_RE.match(text.strip().lower()) is None:
        raise argparse.ArgumentTypeError(f"must be 'cpu', 'cuda' or 'cuda:N', got {text!r}")
    return text.strip().lower()


DEFAULT_TASK = "g1_sts"  # the --task of every script that is given none


def add_common_args(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the shared train/play/evaluate flags to ``parser``; returns it."""
    g = parser.add_argument_group("sts_gym")
    g.add_argument("--task", type=str, default=DEFAULT_TASK, help="Registered task name.")
    g.add_argument("--resume", action="store_true", default=False, help="Resume training from a checkpoint.")
    g.add_argument("--experiment_name", type=str, default=None, help="Experiment folder name (overrides config).")
    g.add_argument("--run_name", type=str, default=None, help="Suffix of the run folder name (overrides config).")
    g.add_argument(
        "--load_run",
        type=str,
        default=None,
        help="Run to load on resume/play: folder name, absolute path, or -1 = latest (overrides config).",
    )
    g.add_argument(
        "--checkpoint",
        type=_checkpoint_int,
        default=None,
        help="Checkpoint iteration to load, -1 = latest (overrides config).",
    )
    g.add_argument(
        "--headless",
        action="store_true",
        default=False,
        help="Run without a viewer (play.py writes the MP4 instead, as it does where there is no display).",
    )
    g.add_argument("--num_envs", type=_positive_int, default=None, help="Number of parallel envs (overrides config).")
    g.add_argument("--seed", type=_seed_int, default=None, help="Random seed, -1 = random (overrides config).")
    g.add_argument("--max_iterations", type=_positive_int, default=None, help="Training iterations (overrides config).")
    g.add_argument(
        "--device",
        type=_device_str,
        default=None,
        help="'cpu', 'cuda' or 'cuda:N'; default: cuda:0 if available, else cpu.",
    )
    g.add_argument(
        "--distributed",
        action="store_true",
        default=False,
        help="Multi-GPU training; launch with torchrun --nproc_per_node=N.",
    )
    g.add_argument("--ablation", type=str, default=None, help="Name of an ablation variant to apply.")
    g.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="Override one config value, e.g. --set control.joint_frictionloss=0 --set curriculum.mode='global' "
        "(env config) or --set train.algorithm.entropy_coef=0.01 (train config); repeatable. Values are Python "
        "literals (numbers, None, True, lists, quoted strings); anything else is taken as a string.",
    )
    g.add_argument("--logdir", type=str, default=DEFAULT_LOG_ROOT, help="Root folder for experiment logs.")
    return parser


def add_training_args(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add train.py's own flags (``--max_minutes``, ``--save_interval``, ``--action_std_max``) to ``parser``; returns
    it."""
    g = parser.add_argument_group("training")
    g.add_argument(
        "--max_minutes",
        type=_positive_float,
        default=None,
        help="Wall-clock limit of the training loop: after an iteration, stop (saving a checkpoint) if the next "
        "one would end past it. Counted from the first iteration.",
    )
    g.add_argument(
        "--save_interval",
        type=_positive_int,
        default=None,
        help="Save a checkpoint every N iterations (overrides config).",
    )
    g.add_argument(
        "--action_std_max",
        type=_positive_float,
        default=None,
        metavar="STD",
        help="With --resume: lower the loaded policy's action std to at most STD per joint before training on "
        "(a checkpoint whose std grew under an entropy bonus; with no bonus PPO brings it down slowly).",
    )
    return parser


USER_ERROR_EXIT_CODE = 2
"""Exit code of a script for a mistake in what it was asked (argparse's too)."""


@contextmanager
def exit_on_user_error() -> Iterator[None]:
    """In a script's entry point: a ``UserError`` (a checkpoint, pose library or ``--set`` it cannot use, no GL to
    render with, ...) becomes ``error: <one line>`` on stderr and exit code 2."""
    try:
        yield
    except UserError as e:
        print(f"error: {e}", file=sys.stderr)
        raise SystemExit(USER_ERROR_EXIT_CODE) from None


def get_args(argv: list[str] | None = None, description: str = "sts_gym") -> argparse.Namespace:
    """Parse the common flags from ``argv`` (default: ``sys.argv[1:]``)."""
    parser = argparse.ArgumentParser(description=description)
    add_common_args(parser)
    return parser.parse_args(argv)
