"""Config overrides: ``--set KEY=VALUE`` and the flags that override config fields (``--seed``, ``--num_envs``,
``--max_iterations``, ...).

A ``--set`` value must fit its field: the type of the field's annotation, else of its current value (an integer
for ``env.num_envs``, a number for ``sim.dt``, a string for ``curriculum.mode``; an integer where a number is taken
becomes a float), and for the fields in ``FIELD_RULES`` their range or choices (``sim.dt`` > 0, ``sim.backend`` a
known backend, ...). Entries of a plain dict (a reward term's ``params``) are the term's to check.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import math
import types
import typing
from collections.abc import Callable
from typing import Any

from sts_gym.utils.configs import is_config_node
from sts_gym.utils.errors import UserError
from sts_gym.utils.seeding import MAX_SEED

_RUNNER_ARG_FIELDS = (
    "max_iterations",
    "experiment_name",
    "run_name",
    "load_run",
    "checkpoint",
    "save_interval",
    "max_minutes",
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


# ---------------------------------------------------------------------------------------------- value checks
_NONE = type(None)
_TYPE_NAMES = {
    "int": int,
    "float": float,
    "str": str,
    "bool": bool,
    "list": list,
    "tuple": tuple,
    "dict": dict,
    "None": _NONE,
    "NoneType": _NONE,
}
_TAKES = {
    bool: "True or False",
    int: "an integer",
    float: "a number",
    str: "a quoted string",
    list: "a list",
    tuple: "a tuple",
    dict: "a dict",
    _NONE: "None",
}


def _kinds_of_annotation(annotation: Any) -> tuple[type, ...] | None:
    """The plain types an annotation names (``float | None`` -> (float, NoneType)); None if it names others."""
    if isinstance(annotation, str):
        parts = [p.strip().split("[", 1)[0].strip() for p in _top_level_union(annotation)]
        kinds = tuple(_TYPE_NAMES.get(p) for p in parts)
        return None if None in kinds else kinds
    if annotation is None:
        return (_NONE,)
    if typing.get_origin(annotation) in (typing.Union, types.UnionType):
        kinds = [_kinds_of_annotation(a) for a in typing.get_args(annotation)]
        return None if None in kinds else tuple(k for ks in kinds for k in ks)
    base = typing.get_origin(annotation) or annotation
    return (base,) if base in _TAKES else None


def _top_level_union(text: str) -> list[str]:
    """``"list[int | str] | None"`` -> ["list[int | str]", "None"]."""
    parts, depth, start = [], 0, 0
    for i, c in enumerate(text):
        depth += c == "["
        depth -= c == "]"
        if c == "|" and depth == 0:
            parts.append(text[start:i])
            start = i + 1
    return [*parts, text[start:]]


def _annotation(node: Any, name: str) -> Any:
    for cls in type(node).__mro__:
        annotations = inspect.get_annotations(cls)
        if name in annotations:
            return annotations[name]
    return inspect.Parameter.empty


@dataclasses.dataclass(frozen=True)
class FieldRule:
    """What one field takes beyond its type: `valid(value)` must hold (None passes where `kinds` allows it), and
    `kinds`, if given, replaces the type read off the field."""

    valid: Callable[[Any], bool]
    says: str
    kinds: tuple[type, ...] | None = None


def _backends() -> tuple[str, ...]:
    from sts_gym.sim.factory import BACKENDS  # imports MuJoCo: only when a backend is set

    return tuple(BACKENDS)


def _positive(v: Any) -> bool:
    return v > 0


def _choices(names: Callable[[], tuple[str, ...]]) -> Callable[[Any], bool]:
    return lambda v: v in names()


_SEED = FieldRule(lambda v: -1 <= v <= MAX_SEED, f"-1 (random) or a seed in [0, {MAX_SEED}]")
# The fields whose range or choices are plain, by their dotted path in the env config (a "train." prefix: in the
# train config). A path a task's config does not have is not checked. A task adds the rules of its own fields
# (`add_field_rules`) when its folder registers it.
FIELD_RULES: dict[str, FieldRule] = {
    "seed": _SEED,
    "env.num_envs": FieldRule(_positive, "a positive number of envs"),
    "env.episode_length_s": FieldRule(_positive, "a duration > 0 (s)"),
    "env.log_interval": FieldRule(_positive, "a positive number of steps"),
    "sim.dt": FieldRule(_positive, "a time step > 0 (s)"),
    "sim.substeps": FieldRule(_positive, "an integer >= 1"),
    "sim.nconmax": FieldRule(_positive, "an integer >= 1"),
    "sim.njmax": FieldRule(_positive, "an integer >= 1"),
    "sim.backend": FieldRule(_choices(_backends), "one of the simulator backends (warp, mujoco)"),
    "sim.train_backend_cpu": FieldRule(
        _choices(_backends), "None or one of the simulator backends (warp, mujoco)", kinds=(str, _NONE)
    ),
    "control.clip_actions": FieldRule(_positive, "a bound > 0"),
    "train.seed": _SEED,
    "train.runner.max_iterations": FieldRule(_positive, "an integer >= 1"),
    "train.runner.save_interval": FieldRule(_positive, "an integer >= 1 (iterations between checkpoints)"),
    "train.runner.num_steps_per_env": FieldRule(_positive, "an integer >= 1"),
    "train.runner.load_run": FieldRule(
        lambda v: True, "a run folder name or an index (-1: the latest)", kinds=(int, str)
    ),
    "train.algorithm.learning_rate": FieldRule(_positive, "a positive number"),
    "train.algorithm.num_learning_epochs": FieldRule(_positive, "an integer >= 1"),
    "train.algorithm.num_mini_batches": FieldRule(_positive, "an integer >= 1"),
    "train.algorithm.clip_param": FieldRule(_positive, "a positive number"),
    "train.algorithm.gamma": FieldRule(lambda v: 0 < v <= 1, "a discount in (0, 1]"),
    "train.algorithm.lam": FieldRule(lambda v: 0 <= v <= 1, "a number in [0, 1]"),
    "train.algorithm.entropy_coef": FieldRule(lambda v: v >= 0, "a number >= 0"),
    "train.algorithm.desired_kl": FieldRule(_positive, "a positive number, or None", kinds=(float, _NONE)),
}


def add_field_rules(rules: dict[str, FieldRule]) -> None:
    """Check these fields too (a task's own, by their dotted path); a path that has a rule saying something else
    is an error (the same rule again, as from a module imported twice, is not)."""
    clash = [f for f, rule in rules.items() if f in FIELD_RULES and FIELD_RULES[f].says != rule.says]
    if clash:
        raise ValueError(f"field rules for {', '.join(clash)} are already set")
    FIELD_RULES.update(rules)


def _fits(value: Any, kinds: tuple[type, ...]) -> tuple[bool, Any]:
    """Whether `value` is of one of `kinds`, and the value to set (an int where a float is taken -> float, a list
    where a tuple is taken -> tuple and back)."""
    if isinstance(value, bool):
        return bool in kinds, value
    if isinstance(value, int):
        if int in kinds:
            return True, value
        return float in kinds, float(value)
    for kind in (float, str, dict, _NONE):
        if isinstance(value, kind):
            return kind in kinds, value
    if isinstance(value, (list, tuple)):
        if type(value) in kinds:
            return True, value
        other = tuple if isinstance(value, list) else list
        return other in kinds, other(value)
    return type(value) in kinds, value


def checked_value(node: Any, name: str, current: Any, value: Any, field: str, text: str) -> Any:
    """`value` as `field` (the dotted path) takes it, else ConfigOverrideError naming the field, what it takes and
    what was given. The type comes from the field's annotation, else its current value (None: any), unless
    FIELD_RULES says otherwise; entries of plain dicts are not checked."""
    if isinstance(node, dict):
        return value
    given = value
    rule = FIELD_RULES.get(field)
    kinds = rule.kinds if rule is not None and rule.kinds else None
    if kinds is None:
        annotation = _annotation(node, name)
        if annotation is not inspect.Parameter.empty:
            kinds = _kinds_of_annotation(annotation)
        elif current is not None and type(current) in _TAKES:
            kinds = (type(current),)
    if kinds is not None:
        ok, fitted = _fits(value, kinds)
        if ok:
            value = fitted
        else:
            takes = " or ".join(dict.fromkeys(_TAKES[k] for k in kinds))
            raise ConfigOverrideError(f"--set {text!r}: {field} takes {takes} (now {current!r}), got {given!r}")
    if isinstance(value, float) and not math.isfinite(value):
        raise ConfigOverrideError(f"--set {text!r}: {field} takes a finite number, got {given!r}")
    if rule is not None and value is not None and not _rule_holds(rule, value):
        raise ConfigOverrideError(f"--set {text!r}: {field} must be {rule.says}, got {given!r}")
    return value


def _rule_holds(rule: FieldRule, value: Any) -> bool:
    try:
        return bool(rule.valid(value))
    except TypeError:  # a value of a type the field's own check let through (a field typed by nothing)
        return False


def apply_override(cfg: Any, path: list[str], value: Any, text: str, prefix: str = "") -> None:
    """Set ``cfg.<path> = value``; the attribute (or, in a dict such as a reward term's ``params``, the key) must
    exist: a typo is an error that lists the known names. The value must fit the field (`checked_value`);
    ``prefix`` is the dotted path of ``cfg`` itself (``"train."`` for the train config)."""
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
    if not is_config_node(current):
        value = checked_value(node, path[-1], current, value, prefix + ".".join(path), text)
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
                apply_override(train_cfg, path[1:], value, text, prefix=f"{TRAIN_OVERRIDE_SECTION}.")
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
