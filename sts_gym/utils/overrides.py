"""Config overrides: ``--set KEY=VALUE`` and the flags that override config fields (``--seed``, ``--num_envs``,
``--max_iterations``, ...)."""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
from typing import Any

from sts_gym.utils.configs import is_config_node
from sts_gym.utils.errors import UserError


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


def _fields(node: Any) -> list[str]:
    if isinstance(node, dict):
        return sorted(map(str, node))
    return sorted(k for k in dir(node) if not k.startswith("_") and not inspect.isroutine(getattr(node, k)))


def _has(node: Any, name: str) -> bool:
    if isinstance(node, dict):
        return name in node
    return hasattr(node, name) and not name.startswith("_")


def _get(node: Any, name: str) -> Any:
    return node[name] if isinstance(node, dict) else getattr(node, name)


def apply_override(cfg: Any, path: list[str], value: Any, text: str) -> None:
    """Set ``cfg.<path> = value``; the attribute (or, in a dict such as a reward term's ``params``, the key) must
    exist: a typo is an error that lists the known names."""
    node = cfg
    for i, name in enumerate(path):
        if not _has(node, name):
            where = ".".join(path[:i]) or "the config"
            raise ConfigOverrideError(
                f"--set {text!r}: {where} has no field {name!r}; known fields: {', '.join(_fields(node))}"
            )
        if i < len(path) - 1:
            node = _get(node, name)
    current = _get(node, path[-1])
    # A term spec (a dataclass such as TerminationTerm) may be set to None: a termination term so set is off.
    if is_config_node(current) and not (value is None and dataclasses.is_dataclass(current)):
        raise ConfigOverrideError(f"--set {text!r}: {'.'.join(path)} is a config section; set one of its fields")
    if isinstance(node, dict):
        node[path[-1]] = value
    else:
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
