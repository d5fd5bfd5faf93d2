"""Config, seeding, checkpoint, device and command-line helpers (legged_gym layout)."""

from __future__ import annotations

import argparse
import ast
import inspect
import os
import random
import re
import sys
import types
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import torch

from sts_gym.utils.checkpoints import CheckpointNotFoundError, checkpoint_problem, load_checkpoint_file
from sts_gym.utils.errors import UserError

STS_GYM_ROOT_DIR: str = str(Path(__file__).resolve().parents[2])
"""Repository root (the folder holding ``sts_gym/``, ``logs/``, ``resources/``)."""

DEFAULT_LOG_ROOT: str = os.path.join(STS_GYM_ROOT_DIR, "logs")
"""Default root of ``<log_root>/<experiment_name>/<timestamp>_<run_name>`` run folders."""

CPU_DEFAULT_NUM_ENVS: int = 16
"""On CPU, ``env.num_envs`` is capped to ``env.num_envs_cpu`` (this when unset) unless ``--num_envs`` is given."""

RUN_TIMESTAMP_FORMAT: str = "%Y-%m-%d_%H-%M-%S"

_MAX_SEED = 2**32 - 1  # numpy's limit
_CHECKPOINT_RE = re.compile(r"^model_(\d+)\.pt$")
_DEVICE_RE = re.compile(r"^(cpu|cuda(?::(\d+))?)$")


# --------------------------------------------------------------------------------------
# Config <-> dict
# --------------------------------------------------------------------------------------


def _is_config_node(value: Any) -> bool:
    """Whether ``value`` is a (nested) config class/instance to recurse into."""
    if inspect.isclass(value):
        return True
    if isinstance(value, (torch.Tensor, np.ndarray, np.generic, types.ModuleType, property)):
        return False
    if inspect.isroutine(value):
        return False
    return hasattr(value, "__dict__")


def _to_plain(value: Any) -> Any:
    if _is_config_node(value):
        return class_to_dict(value)
    if isinstance(value, (list, tuple)):
        return [_to_plain(v) for v in value]
    if isinstance(value, dict):
        return {k: _to_plain(v) for k, v in value.items()}
    return value


def class_to_dict(obj: Any) -> Any:
    """Recursively convert a config class or instance into nested plain dicts.

    Public (non ``_``) data attributes are kept; methods and properties are skipped.
    Lists/tuples become lists and their items are converted too. Non-config values
    (numbers, strings, tensors, ...) are returned unchanged.
    """
    if not _is_config_node(obj):
        return obj
    result: dict[str, Any] = {}
    for key in dir(obj):
        if key.startswith("_"):
            continue
        value = getattr(obj, key)
        if inspect.isroutine(value) or isinstance(value, property):
            continue
        result[key] = _to_plain(value)
    return result


def update_class_from_dict(obj: Any, values: dict[str, Any], strict: bool = False) -> Any:
    """Recursively set attributes of config ``obj`` from a (nested) dict; returns ``obj``.

    A dict value whose attribute is a nested config recurses into it; anything else
    (including a dict for a plain-dict attribute) replaces the attribute.
    With ``strict=True`` an unknown key raises ``AttributeError`` (catches typos).
    """
    for key, value in values.items():
        if not hasattr(obj, key):
            if strict:
                known = sorted(k for k in dir(obj) if not k.startswith("_"))
                raise AttributeError(
                    f"Config {type(obj).__name__!s} has no attribute {key!r}; known attributes: {known}"
                )
            setattr(obj, key, value)
            continue
        attr = getattr(obj, key)
        if isinstance(value, dict) and _is_config_node(attr):
            update_class_from_dict(attr, value, strict=strict)
        else:
            setattr(obj, key, value)
    return obj


# --------------------------------------------------------------------------------------
# Seeding
# --------------------------------------------------------------------------------------


def random_seed() -> int:
    """A fresh seed from OS entropy (independent of the seeded RNGs)."""
    return random.SystemRandom().randint(0, 2**31 - 1)


def set_seed(seed: int) -> int:
    """Seed python, numpy and torch (CPU and CUDA); ``-1`` draws a random seed. Returns the seed."""
    if seed == -1:
        seed = random_seed()
    if not isinstance(seed, (int, np.integer)) or isinstance(seed, bool) or not 0 <= seed <= _MAX_SEED:
        raise ValueError(f"Seed must be -1 (random) or an integer in [0, {_MAX_SEED}], got {seed!r}.")
    seed = int(seed)
    random.seed(seed)
    np.random.seed(seed)
    os.environ["PYTHONHASHSEED"] = str(seed)
    torch.manual_seed(seed)
    if torch.cuda.is_available():
        torch.cuda.manual_seed_all(seed)
    return seed


# --------------------------------------------------------------------------------------
# Checkpoints and run folders
# --------------------------------------------------------------------------------------


def list_runs(root: str) -> list[str]:
    """Run folder names under an experiment folder, sorted by name (oldest first)."""
    return sorted(e.name for e in os.scandir(root) if e.is_dir() and e.name != "exported")


def list_checkpoints(run_dir: str) -> list[int]:
    """Iterations of the ``model_<it>.pt`` files in ``run_dir``, ascending (numeric)."""
    its = []
    for name in os.listdir(run_dir):
        m = _CHECKPOINT_RE.match(name)
        if m and os.path.isfile(os.path.join(run_dir, name)):
            its.append(int(m.group(1)))
    return sorted(its)


def _as_run_index(load_run: str | int) -> int | None:
    if isinstance(load_run, bool):
        return None
    if isinstance(load_run, int):
        return load_run
    if isinstance(load_run, str) and re.fullmatch(r"-?\d+", load_run.strip()):
        return int(load_run)
    return None


def get_load_path(root: str, load_run: str | int | None = -1, checkpoint: int | None = -1) -> str:
    """Path of the checkpoint to load from the experiment folder ``root``.

    Args:
        root: Experiment folder whose subfolders are runs (``<timestamp>_<run_name>``).
        load_run: ``-1`` (or ``None`` / ``""``) = latest run that has a checkpoint; another int = index into the
            runs sorted by name (``-2`` = the one before the latest); a string = a run
            folder name inside ``root`` or an absolute path to a run folder.
        checkpoint: ``-1`` (or ``None``) = the highest ``model_<it>.pt`` that can be read: an empty or torn one
            is skipped with a warning (with ``load_run`` -1, into earlier runs too); otherwise
            ``model_<checkpoint>.pt``, which must be readable.

    Raises:
        CheckpointNotFoundError (a FileNotFoundError): ``root`` missing or without runs, run missing, or
            checkpoint missing.
        CheckpointError: the checkpoint asked for by number cannot be read.
    """
    root = os.path.abspath(os.path.expanduser(str(root)))
    if load_run is None or load_run == "":
        load_run = -1
    run_dirs = _runs_to_search(root, load_run)
    if checkpoint is None or checkpoint == -1:
        for run_dir in run_dirs:
            for it in reversed(list_checkpoints(run_dir)):
                path = os.path.join(run_dir, f"model_{it}.pt")
                problem = checkpoint_problem(path)
                if problem is None:
                    return path
                warnings.warn(f"skipping {problem}; trying the previous checkpoint", stacklevel=2)
        if len(run_dirs) == 1 and not list_checkpoints(run_dirs[0]):
            raise CheckpointNotFoundError(
                f"Run folder {run_dirs[0]!r} has no model_<it>.pt checkpoint "
                f"(contents: {sorted(os.listdir(run_dirs[0]))}). Pick another run with --load_run."
            )
        raise CheckpointNotFoundError(f"No readable model_<it>.pt checkpoint in {', '.join(map(repr, run_dirs))}.")
    run_dir = run_dirs[0]
    its = list_checkpoints(run_dir)
    if checkpoint not in its:
        raise CheckpointNotFoundError(
            f"Checkpoint model_{checkpoint}.pt not found in {run_dir!r}. Available iterations: {its or 'none'}; "
            "use --checkpoint -1 for the latest."
        )
    path = os.path.join(run_dir, f"model_{checkpoint}.pt")
    load_checkpoint_file(path, map_location="cpu")  # raises, naming the file, if it cannot be read
    return path


def _runs_to_search(root: str, load_run: str | int) -> list[str]:
    """Run folders that ``load_run`` selects, newest first: one, or for ``-1`` every run that has a checkpoint."""
    if isinstance(load_run, (str, os.PathLike)) and os.path.isdir(os.path.join(root, os.fspath(load_run))):
        return [os.path.join(root, os.fspath(load_run))]  # also covers absolute paths
    if not os.path.isdir(root):
        raise CheckpointNotFoundError(
            f"Experiment folder {root!r} does not exist. Check --experiment_name / --logdir, "
            "or train first (runs are saved under <logdir>/<experiment_name>/)."
        )
    runs = list_runs(root)
    index = _as_run_index(load_run)
    if index is None:
        raise CheckpointNotFoundError(
            f"Run {load_run!r} not found in {root!r}. Available runs: {runs or 'none'}. "
            "Pass --load_run <run folder name>, an absolute run path, or -1 for the latest."
        )
    if not runs:
        raise CheckpointNotFoundError(f"No runs in experiment folder {root!r}; train first or fix --experiment_name.")
    if index == -1:
        with_ckpt = [r for r in runs if list_checkpoints(os.path.join(root, r))]
        if not with_ckpt:
            raise CheckpointNotFoundError(
                f"No run in {root!r} has a model_<it>.pt checkpoint (runs found: {runs})."
            )
        if with_ckpt[-1] != runs[-1]:
            print(f"[get_load_path] Latest run {runs[-1]!r} has no checkpoint; using {with_ckpt[-1]!r}.")
        return [os.path.join(root, r) for r in reversed(with_ckpt)]
    if not -len(runs) <= index < len(runs):
        raise CheckpointNotFoundError(f"Run index {index} out of range: {root!r} has {len(runs)} runs: {runs}.")
    return [os.path.join(root, runs[index])]


# --------------------------------------------------------------------------------------
# Devices
# --------------------------------------------------------------------------------------


def _cuda_device_count() -> int:
    return torch.cuda.device_count() if torch.cuda.is_available() else 0


def resolve_device(requested: str | None, device_count: int | None = None) -> str:
    """Turn ``None`` / ``"cpu"`` / ``"cuda"`` / ``"cuda:N"`` into a concrete device string.

    ``None`` picks ``"cuda:0"`` when a GPU is visible, else ``"cpu"`` (with a warning).
    ``device_count`` overrides ``torch.cuda.device_count()`` (for tests).

    Raises:
        ValueError: unknown device string, or a CUDA device that does not exist.
    """
    count = _cuda_device_count() if device_count is None else device_count
    if requested is None:
        if count > 0:
            return "cuda:0"
        warnings.warn(
            "No CUDA device found: running on CPU, which is slow; a small env.num_envs "
            "(env.num_envs_cpu) is used unless --num_envs is given.",
            stacklevel=2,
        )
        return "cpu"
    m = _DEVICE_RE.match(requested.strip().lower())
    if m is None:
        raise ValueError(f"Unknown device {requested!r}; use 'cpu', 'cuda' or 'cuda:N'.")
    if m.group(1) == "cpu":
        return "cpu"
    index = int(m.group(2)) if m.group(2) is not None else 0
    if count == 0:
        raise ValueError(f"Device {requested!r} requested but CUDA is not available here; use --device cpu.")
    if index >= count:
        raise ValueError(
            f"Device {requested!r} does not exist: {count} CUDA device(s) visible "
            f"({', '.join(f'cuda:{i}' for i in range(count))})."
        )
    return f"cuda:{index}"


# --------------------------------------------------------------------------------------
# Command line
# --------------------------------------------------------------------------------------


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text!r}") from None
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {value}")
    return value


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text!r}") from None
    if not 0 < value < float("inf"):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {value}")
    return value


def _seed_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer (-1 = random), got {text!r}") from None
    if not -1 <= value <= _MAX_SEED:
        raise argparse.ArgumentTypeError(f"must be -1 (random) or in [0, {_MAX_SEED}], got {value}")
    return value


def _checkpoint_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an iteration number (-1 = latest), got {text!r}") from None
    if value < -1:
        raise argparse.ArgumentTypeError(f"must be >= 0, or -1 for the latest, got {value}")
    return value


def _device_str(text: str) -> str:
    if _DEVICE_RE.match(text.strip().lower()) is None:
        raise argparse.ArgumentTypeError(f"must be 'cpu', 'cuda' or 'cuda:N', got {text!r}")
    return text.strip().lower()


def add_common_args(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the shared train/play/evaluate flags to ``parser``; returns it."""
    g = parser.add_argument_group("sts_gym")
    g.add_argument("--task", type=str, default="g1_sts", help="Registered task name.")
    g.add_argument("--resume", action="store_true", default=False, help="Resume training from a checkpoint.")
    g.add_argument("--experiment_name", type=str, default=None, help="Experiment folder name (overrides config).")
    g.add_argument("--run_name", type=str, default=None, help="Suffix of the run folder name (overrides config).")
    g.add_argument(
        "--load_run", type=str, default=None,
        help="Run to load on resume/play: folder name, absolute path, or -1 = latest (overrides config).",
    )
    g.add_argument(
        "--checkpoint", type=_checkpoint_int, default=None,
        help="Checkpoint iteration to load, -1 = latest (overrides config).",
    )
    g.add_argument("--headless", action="store_true", default=False, help="Run without a viewer.")
    g.add_argument("--num_envs", type=_positive_int, default=None, help="Number of parallel envs (overrides config).")
    g.add_argument("--seed", type=_seed_int, default=None, help="Random seed, -1 = random (overrides config).")
    g.add_argument(
        "--max_iterations", type=_positive_int, default=None, help="Training iterations (overrides config)."
    )
    g.add_argument(
        "--device", type=_device_str, default=None,
        help="'cpu', 'cuda' or 'cuda:N'; default: cuda:0 if available, else cpu.",
    )
    g.add_argument(
        "--distributed", action="store_true", default=False,
        help="Multi-GPU training; launch with torchrun --nproc_per_node=N.",
    )
    g.add_argument("--ablation", type=str, default=None, help="Name of an ablation variant to apply.")
    g.add_argument(
        "--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
        help="Override one config value, e.g. --set control.joint_frictionloss=0 --set curriculum.mode='global' "
             "(env config) or --set train.algorithm.entropy_coef=0.01 (train config); repeatable. Values are Python "
             "literals (numbers, None, True, lists, quoted strings); anything else is taken as a string.",
    )
    g.add_argument("--logdir", type=str, default=DEFAULT_LOG_ROOT, help="Root folder for experiment logs.")
    return parser


def add_training_args(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add train.py's own flags (``--max_minutes``, ``--save_interval``) to ``parser``; returns it."""
    g = parser.add_argument_group("training")
    g.add_argument(
        "--max_minutes", type=_positive_float, default=None,
        help="Wall-clock limit of the training loop: after an iteration, stop (saving a checkpoint) if the next "
             "one would end past it. Counted from the first iteration.",
    )
    g.add_argument(
        "--save_interval", type=_positive_int, default=None,
        help="Save a checkpoint every N iterations (overrides config).",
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


# --------------------------------------------------------------------------------------
# Config overrides and rsl-rl conversion
# --------------------------------------------------------------------------------------

_RUNNER_ARG_FIELDS = (
    "max_iterations", "experiment_name", "run_name", "load_run", "checkpoint", "save_interval", "max_minutes",
)
TRAIN_OVERRIDE_SECTION = "train"  # --set train.<path>=... addresses the train config


class ConfigOverrideError(UserError, ValueError):
    """A ``--set KEY=VALUE`` that names no config field or is malformed."""


def parse_override(text: str) -> tuple[list[str], Any]:
    """``"a.b.c=value"`` -> (["a", "b", "c"], value), the value read as a Python literal when it is one."""
    key, sep, raw = text.partition("=")
    path = key.strip().split(".")
    if not sep or not all(path):
        raise ConfigOverrideError(
            f"--set {text!r}: expected KEY=VALUE with a dotted config path, e.g. control.joint_armature=0.01"
        )
    try:
        value = ast.literal_eval(raw.strip())
    except (ValueError, SyntaxError):
        value = raw.strip()
    return path, value


def apply_override(cfg: Any, path: list[str], value: Any, text: str) -> None:
    """Set ``cfg.<path> = value``; the attribute must exist (a typo is an error that lists the known names)."""
    node = cfg
    for i, name in enumerate(path):
        if not hasattr(node, name) or name.startswith("_"):
            where = ".".join(path[:i]) or "the config"
            known = sorted(k for k in dir(node) if not k.startswith("_") and not inspect.isroutine(getattr(node, k)))
            raise ConfigOverrideError(
                f"--set {text!r}: {where} has no field {name!r}; known fields: {', '.join(known)}"
            )
        if i < len(path) - 1:
            node = getattr(node, name)
    if _is_config_node(getattr(node, path[-1])):
        raise ConfigOverrideError(f"--set {text!r}: {'.'.join(path)} is a config section; set one of its fields")
    setattr(node, path[-1], value)


def apply_overrides(env_cfg: Any | None, train_cfg: Any | None, overrides: list[str]) -> None:
    """Apply ``--set`` overrides: ``train.``-prefixed keys go to the train config, the others to the env config."""
    for text in overrides:
        path, value = parse_override(text)
        if path[0] == TRAIN_OVERRIDE_SECTION:
            if train_cfg is not None:
                apply_override(train_cfg, path[1:], value, text)
        elif env_cfg is not None:
            apply_override(env_cfg, path, value, text)


def update_cfg_from_args(env_cfg: Any | None, train_cfg: Any | None, args: argparse.Namespace | None) -> tuple:
    """Apply command-line overrides that were given (not ``None``) to the configs, in place.

    ``env_cfg.env.num_envs``, ``env_cfg.seed``, ``train_cfg.seed`` and
    ``train_cfg.runner.{max_iterations, resume, experiment_name, run_name, load_run, checkpoint, save_interval,
    max_minutes}``.
    Either config may be ``None``. Returns ``(env_cfg, train_cfg)``.
    """
    if args is None:
        return env_cfg, train_cfg
    apply_overrides(env_cfg, train_cfg, getattr(args, "overrides", None) or [])
    seed = getattr(args, "seed", None)
    if env_cfg is not None:
        num_envs = getattr(args, "num_envs", None)
        if num_envs is not None:
            env_cfg.env.num_envs = num_envs
        if seed is not None:
            env_cfg.seed = seed
    if train_cfg is not None:
        if seed is not None:
            train_cfg.seed = seed
        if getattr(args, "resume", False):
            train_cfg.runner.resume = True
        for field in _RUNNER_ARG_FIELDS:
            value = getattr(args, field, None)
            if value is not None:
                setattr(train_cfg.runner, field, value)
    return env_cfg, train_cfg


_RSL_RL_SECTIONS = ("algorithm", "actor", "critic")
# Top-level train-config attributes that are sts_gym-only and not passed to rsl-rl.
_NOT_FOR_RSL_RL = ("runner", "runner_class_name")


def train_cfg_to_rsl_rl(train_cfg: Any) -> dict[str, Any]:
    """Flatten a train config into rsl-rl 5.5.1's runner dict.

    ``train_cfg.runner.*`` become top-level keys; ``algorithm`` / ``actor`` / ``critic``
    become dicts (each needs ``class_name``); ``obs_groups`` (default ``{}``, i.e.
    rsl-rl's fallback) and any other public top-level attribute (e.g. ``seed``) are copied.
    """
    for section in ("runner", *_RSL_RL_SECTIONS):
        if not hasattr(train_cfg, section):
            raise ValueError(f"Train config {type(train_cfg).__name__} has no '{section}' section.")
    flat: dict[str, Any] = class_to_dict(train_cfg.runner)
    for key in ("num_steps_per_env", "save_interval"):
        if key not in flat:
            raise ValueError(f"train_cfg.runner.{key} is required by rsl-rl's OnPolicyRunner but is missing.")

    top = class_to_dict(train_cfg)
    for key, value in top.items():
        if key in _NOT_FOR_RSL_RL:
            continue
        if key in flat:
            raise ValueError(
                f"train_cfg.{key} and train_cfg.runner.{key} would both become the top-level rsl-rl key {key!r}; "
                "keep only one."
            )
        if key in _RSL_RL_SECTIONS and not (isinstance(value, dict) and "class_name" in value):
            raise ValueError(
                f"train_cfg.{key} must be a config section with a 'class_name' "
                f"(e.g. 'PPO' / 'MLPModel'); got {value!r}."
            )
        flat[key] = value
    flat.setdefault("obs_groups", {})
    return flat
