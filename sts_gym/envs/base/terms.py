"""Termination and observation terms declared in a task's config, and the robot fields every humanoid task sets.

Terminations, in `termination.terms`, one `TerminationTerm(params={...})` each, bound to the env's
`_terminate_<name>(**params)`, which returns (N,) bool: the envs that failed this step (ended without
bootstrapping). An entry set to None is off, so a task drops an inherited one::

    class termination(HumanoidCfg.termination):
        class terms(HumanoidCfg.termination.terms):
            abs_pitch_above = None                                  # a task that starts lying down
            com_height_below = TerminationTerm(params={"z": 0.2})

Observations, in `observations.policy`: the names of the env's `_obs_<name>()` methods, each (N, k), concatenated
in that order; `noise.scales.<name>` (if set) is the uniform noise on that term's entries.
"""

from __future__ import annotations

import functools
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from sts_gym.envs.base.rewards import check_params, reward_terms_of, term_method
from sts_gym.utils.errors import UserError

LEGACY_TERMINATION_FIELDS = ("com_z_below", "abs_roll_above", "abs_pitch_above")

# The robot fields a humanoid task must set (HumanoidCfg leaves them empty): "section.field" -> what it is.
REQUIRED_ROBOT_FIELDS = {
    "env.num_actions": "the number of actuated joints",
    "asset.scene_xml": "the MJCF scene file",
    "asset.joint_names": "the actuated joints in policy order",
    "asset.root_body": "the floating base body",
    "asset.torso_body": "the body whose orientation is the trunk's",
    "asset.head_site": "the site whose height is the head's",
    "asset.gyro_sensor": "the trunk IMU's gyro sensor",
    "asset.acc_sensor": "the trunk IMU's accelerometer sensor",
    "asset.foot_bodies": "the foot bodies",
    "control.action_scale": "rad per unit action, per joint",
    "control.kp": "PD stiffness per joint",
    "control.kd": "PD damping per joint",
}


class TaskConfigError(UserError, ValueError):
    """A task config the env cannot be built from: a robot field not set, a term with no function, bad params."""


@dataclass
class TerminationTerm:
    """One termination check: the keyword arguments of the env's `_terminate_<name>`."""

    params: dict[str, Any] = field(default_factory=dict)


def check_robot_fields(cfg: Any) -> None:
    """Raise TaskConfigError naming the first robot field the task config left unset (None or empty)."""
    for path, what in REQUIRED_ROBOT_FIELDS.items():
        section, name = path.split(".")
        value = getattr(getattr(cfg, section, None), name, None)
        if value is None or (not isinstance(value, (int, float)) and len(value) == 0):
            mixin = "" if section == "env" else f"`class {section}(G1.{section}_cfg(), HumanoidCfg.{section})` or "
            raise TaskConfigError(
                f"cfg.{section}.{name} is not set ({what}): HumanoidCfg names no robot; set it in the task config's "
                f"`class {section}` from a robot description in sts_gym/robots/, e.g. with G1 from "
                f"sts_gym/robots/g1.py: {mixin}`{name} = G1.{name}`"
            )


def bind_termination_terms(env: Any, termination_cfg: Any) -> dict[str, Callable]:
    """Check `termination_cfg.terms` against `env` and bind each entry that is not None to `env._terminate_<name>`."""
    legacy = [k for k in LEGACY_TERMINATION_FIELDS if hasattr(termination_cfg, k)]
    if legacy:
        raise TaskConfigError(
            f"cfg.termination.{legacy[0]}: terminations are now one TerminationTerm(params={{...}}) each in "
            "cfg.termination.terms (com_height_below z, abs_roll_above angle, abs_pitch_above angle; "
            "sts_gym.envs.base.terms)"
        )
    terms = getattr(termination_cfg, "terms", None)
    if terms is None:
        raise TaskConfigError(
            "cfg.termination.terms is not set: declare the task's terminations there (an empty class for none)"
        )
    owner = type(env).__name__
    bound = {}
    for name, spec in reward_terms_of(terms).items():
        where = f"cfg.termination.terms.{name}"
        if spec is None:
            continue
        if not isinstance(spec, TerminationTerm):
            raise TaskConfigError(f"{where} must be a TerminationTerm(params={{...}}) or None, got {spec!r}")
        function = term_method(env, "_terminate_", name, where, "terminations", TaskConfigError)
        if not isinstance(spec.params, Mapping):
            raise TaskConfigError(f"{where}.params must be a dict of keyword arguments, got {spec.params!r}")
        check_params(where, f"{owner}._terminate_{name}", function, spec.params, error=TaskConfigError)
        bound[name] = functools.partial(function, **spec.params) if spec.params else function
    return bound


def bind_observation_terms(env: Any, names: Any, where: str, allow_empty: bool = False) -> list[tuple[str, Callable]]:
    """`env._obs_<name>` for each name in `names`, in order; TaskConfigError for an unknown or repeated name (and
    for an empty list unless `allow_empty`)."""
    if callable(getattr(env, "proprioception", None)):  # the old fixed vector: an override would go unread
        raise TaskConfigError(
            f"{type(env).__name__}.proprioception(): the policy observation is now {where}, the "
            "names of _obs_<name> methods (sts_gym.envs.base.terms)"
        )
    if isinstance(names, str) or names is None or (not names and not allow_empty):
        kind = "a list" if allow_empty else "a non-empty list"
        raise TaskConfigError(f"{where} must be {kind} of the names of {type(env).__name__}'s _obs_<name> methods")
    bound = []
    for name in names:
        if name in (b[0] for b in bound):
            raise TaskConfigError(f"{where}: {name!r} is listed twice")
        bound.append((name, term_method(env, "_obs_", name, where, "observation terms", TaskConfigError)))
    return bound


def check_noise_scales(env: Any, scales_cfg: Any) -> None:
    """Every `noise.scales` entry must name an observation term of the env (a typo would add no noise)."""
    known = {k.removeprefix("_obs_") for k in dir(type(env)) if k.startswith("_obs_")}
    unknown = [k for k in reward_terms_of(scales_cfg) if k not in known]
    if unknown:
        raise TaskConfigError(
            f"cfg.noise.scales.{unknown[0]}: {type(env).__name__} has no observation term "
            f"{unknown[0]!r}; its terms: {', '.join(sorted(known))}"
        )


def match_joints(patterns: str | Sequence[str], names: Sequence[str], where: str) -> list[bool]:
    """Per joint of `names`, whether it matches one of `patterns` (regular expressions, in full); a UserError naming
    `where` for a pattern that is not a regular expression or matches no joint (a typo would count nothing)."""
    key = [patterns] if isinstance(patterns, str) else list(patterns)
    try:
        regexes = [re.compile(p) for p in key]
    except (re.error, TypeError) as e:
        raise UserError(f"{where}: {key!r} must be regular expressions over joint names ({e})") from None
    unmatched = [p for p, r in zip(key, regexes) if not any(r.fullmatch(n) for n in names)]
    if not key or unmatched:
        raise UserError(f"{where}: {unmatched or key!r} match none of the actuated joints: {', '.join(names)}")
    return [any(r.fullmatch(n) for r in regexes) for n in names]
