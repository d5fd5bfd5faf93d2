"""Config classes and plain dicts: converting one into the other, and into rsl-rl's runner dict.

Imports torch and numpy only (to tell tensors from config nodes).
"""

from __future__ import annotations

import inspect
import types
from pathlib import Path
from typing import Any

import numpy as np
import torch


def is_config_node(value: Any) -> bool:
    """Whether ``value`` is a (nested) config class/instance to recurse into."""
    if inspect.isclass(value):
        return True
    if isinstance(value, (torch.Tensor, np.ndarray, np.generic, types.ModuleType, property)):
        return False
    if inspect.isroutine(value):
        return False
    return hasattr(value, "__dict__")


def _to_plain(value: Any) -> Any:
    if is_config_node(value):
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
    if not is_config_node(obj):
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


def json_default(value: Any) -> Any:
    """`json.dump`'s `default` for what configs hold besides JSON types (as the run folder's *_cfg.json have it)."""
    if isinstance(value, (torch.Tensor, np.ndarray)):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, (Path, torch.device, torch.dtype)):
        return str(value)
    if isinstance(value, (set, frozenset)):
        return sorted(value, key=repr)
    return repr(value)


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
        if isinstance(value, dict) and is_config_node(attr):
            update_class_from_dict(attr, value, strict=strict)
        else:
            setattr(obj, key, value)
    return obj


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
