"""Reward terms as one spec each (weight, stage, parameters), bound to the env's `_reward_<name>` methods, and the
running return scaler.

A task config lists its terms in `rewards.terms`::

    class terms(HumanoidCfg.rewards.terms):
        upright = RewardTerm(2.0, stage="standing", params={"k": 10.0})

and the env defines `def _reward_upright(self, k)`. Each step the env adds `weight * gate * _reward_<name>(**params)`
to the reward, where `gate` is the per-env 0/1 gate of the term's stage (one of the env's `reward_stages`). The
terms are checked and their parameters bound when the env is built; changing the config afterwards changes nothing.
"""

from __future__ import annotations

import functools
import inspect
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import torch

from sts_gym.utils.errors import UserError

LEGACY_REWARD_SECTIONS = ("scales", "stages", "coefficients")
_NAMED = (inspect.Parameter.POSITIONAL_OR_KEYWORD, inspect.Parameter.KEYWORD_ONLY)


class RewardTermError(UserError, ValueError):
    """A reward term the env cannot use: no function, an unknown stage, unknown or missing parameters."""


@dataclass
class RewardTerm:
    """One reward term: its weight, the stage that gates it and the keyword arguments of its `_reward_<name>`.

    A zero weight leaves the term out (not computed, not logged), but it is checked like the others, so a typo
    in a switched-off term is an error too. `--set rewards.terms.<name>.weight=0` (or `.stage=...`,
    `.params.<key>=...`) changes one from the command line.
    """

    weight: float
    stage: str = "common"
    params: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class BoundTerm:
    """A checked term: its spec and its function with the parameters bound (called with no arguments)."""

    spec: RewardTerm
    function: Callable[[], torch.Tensor]


def reward_terms_of(terms_cfg: Any) -> dict[str, Any]:
    """The public entries of a `rewards.terms` config section, by name in sorted order (as `class_to_dict`)."""
    return {k: getattr(terms_cfg, k) for k in dir(terms_cfg) if not k.startswith("_")}


def bind_reward_terms(env: Any, rewards_cfg: Any, stages: Sequence[str]) -> dict[str, BoundTerm]:
    """Check every entry of `rewards_cfg.terms` against `env` and bind it to `env._reward_<name>`.

    Raises RewardTermError, naming the entry and what would be valid, for an entry that is not a RewardTerm, a
    term with no `_reward_<name>` method, a stage not in `stages`, a weight that is not a finite number, and
    parameters the method does not take or does not get; also for the old `rewards.scales` / `stages` /
    `coefficients` sections, whose entries would otherwise be ignored.
    """
    legacy = [s for s in LEGACY_REWARD_SECTIONS if hasattr(rewards_cfg, s)]
    if legacy:
        raise RewardTermError(
            f"cfg.rewards.{legacy[0]}: reward terms are now one RewardTerm(weight, stage=..., params={{...}}) each in "
            "cfg.rewards.terms (sts_gym.envs.base.rewards); move the weights, stages and coefficients there"
        )
    owner = type(env).__name__
    bound = {}
    for name, spec in reward_terms_of(rewards_cfg.terms).items():
        where = f"cfg.rewards.terms.{name}"
        if not isinstance(spec, RewardTerm):
            raise RewardTermError(f"{where} must be a RewardTerm(weight, stage=..., params={{...}}), got {spec!r}")
        function = term_method(env, "_reward_", name, where, "reward terms", RewardTermError)
        if spec.stage not in stages:
            raise RewardTermError(
                f"{where}.stage {spec.stage!r} is not a stage of {owner}; its stages: {', '.join(stages)}"
            )
        weight = spec.weight
        if isinstance(weight, bool) or not isinstance(weight, (int, float)) or not math.isfinite(weight):
            raise RewardTermError(f"{where}.weight must be a finite number, got {weight!r}")
        if not isinstance(spec.params, Mapping):
            raise RewardTermError(f"{where}.params must be a dict of keyword arguments, got {spec.params!r}")
        check_params(where, f"{owner}._reward_{name}", function, spec.params)
        bound[name] = BoundTerm(spec, functools.partial(function, **spec.params) if spec.params else function)
    return bound


def term_method(env: Any, prefix: str, name: str, where: str, what: str, error: type[Exception]) -> Callable:
    """`env.<prefix><name>`; `error` naming `where` and the env's known `what` (its `<prefix>*` methods) if none."""
    function = getattr(env, f"{prefix}{name}", None)
    if not callable(function):
        known = sorted(k.removeprefix(prefix) for k in dir(type(env)) if k.startswith(prefix))
        raise error(f"{where}: {type(env).__name__} has no method {prefix}{name}; its {what}: {', '.join(known)}")
    return function


def check_params(
    where: str, method: str, function: Callable, params: Mapping[str, Any], error: type[Exception] = RewardTermError
) -> None:
    """Raise `error` unless `function(**params)` names every parameter it gets and gets every one it needs."""
    signature = inspect.signature(function)
    named = [p for p in signature.parameters.values() if p.kind in _NAMED]
    takes_any = any(p.kind is inspect.Parameter.VAR_KEYWORD for p in signature.parameters.values())
    unknown = [] if takes_any else [k for k in params if k not in {p.name for p in named}]
    missing = [p.name for p in named if p.default is inspect.Parameter.empty and p.name not in params]
    if unknown or missing:
        problems = [
            f"unknown {', '.join(map(repr, unknown))}" if unknown else "",
            f"missing {', '.join(map(repr, missing))}" if missing else "",
        ]
        takes = ", ".join(p.name for p in named) + (", **kwargs" if takes_any else "")
        raise error(f"{where}.params: {' and '.join(p for p in problems if p)} for {method}({takes})")


class RunningReturnScaler:
    """Divides rewards by the running std of the discounted return (as in VecNormalize), on the device.

    A non-finite return is left out of the statistics and restarted at 0, so one diverged env does not turn the
    scale, and with it every env's reward, into NaN.
    """

    def __init__(self, num_envs: int, device: str, gamma: float, clip: float):
        self.gamma, self.clip = gamma, clip
        self.ret = torch.zeros(num_envs, device=device)
        self.mean = torch.zeros((), dtype=torch.float64, device=device)
        self.var = torch.ones((), dtype=torch.float64, device=device)
        self.count = torch.full((), 1e-4, dtype=torch.float64, device=device)

    def __call__(self, rew: torch.Tensor, done: torch.Tensor) -> torch.Tensor:
        self.ret = self.ret * self.gamma + rew
        finite = torch.isfinite(self.ret)
        b_n = finite.sum().double()
        x = torch.where(finite, self.ret, 0.0).double()
        b_mean = x.sum() / b_n.clamp(min=1)
        b_var = torch.where(finite, (x - b_mean) ** 2, 0.0).sum() / b_n.clamp(min=1)
        delta, tot = b_mean - self.mean, self.count + b_n
        m2 = self.var * self.count + b_var * b_n + delta**2 * self.count * b_n / tot
        self.mean, self.var, self.count = self.mean + delta * b_n / tot, m2 / tot, tot
        self.ret = self.ret.masked_fill(done | ~finite, 0.0)
        return (rew / torch.sqrt(self.var.float() + 1e-8)).clamp(-self.clip, self.clip)

    def state_dict(self) -> dict:
        return {"mean": float(self.mean), "var": float(self.var), "count": float(self.count)}

    def load_state_dict(self, d: dict) -> None:
        self.mean.fill_(d["mean"])
        self.var.fill_(d["var"])
        self.count.fill_(d["count"])
