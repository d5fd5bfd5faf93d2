"""The policy's action distribution: a Gaussian whose deterministic action is the mean of the action the env applies.

The env clips every action to +-`control.clip_actions` (`Humanoid.pre_physics_step`). Training samples
a ~ N(mu, sigma^2) and the env applies clip(a), so what PPO scores is the clipped sample, whose mean is
E[clip(a)], not clip(mu). The two part wherever mu comes within a couple of sigma of the clip: with sigma 0.5 a mean
at the clip applies 1.0 deterministically where the average trained action was 0.80. A policy that holds its
standing posture with such actions then holds another posture, or none, when it plays clip(mu).

`ClippedGaussianDistribution` is rsl-rl's `GaussianDistribution` (same sampling, log-probabilities, KL, learned
std) whose deterministic output, the one the evaluator, play.py and the exported policy use, is E[clip(a)] in closed
form at the current std. `_new_runner` (sts_gym.utils.task_registry) sets its `clip` to the env's
`control.clip_actions`, so the two cannot disagree.
"""

from __future__ import annotations

import torch
import torch.nn as nn
from rsl_rl.modules.distribution import GaussianDistribution


def expected_clipped_gaussian(mean: torch.Tensor, std: torch.Tensor, clip: float) -> torch.Tensor:
    """E[clip(X, -clip, clip)] for X ~ N(mean, std^2), elementwise (std broadcast over mean).

    With a = (-clip - mean) / std and b = (clip - mean) / std:
    -clip * Phi(a) + clip * (1 - Phi(b)) + mean * (Phi(b) - Phi(a)) + std * (phi(a) - phi(b)).
    Written with erf and exp only, and literal constants (sqrt(2), 1 / sqrt(2 pi)), so that it exports to
    TorchScript and ONNX.
    """
    std = std.clamp_min(1e-6)
    a = (-clip - mean) / std
    b = (clip - mean) / std
    cdf_a = 0.5 * (1.0 + torch.erf(a / 1.4142135623730951))
    cdf_b = 0.5 * (1.0 + torch.erf(b / 1.4142135623730951))
    pdf_a = torch.exp(-0.5 * a * a) * 0.3989422804014327
    pdf_b = torch.exp(-0.5 * b * b) * 0.3989422804014327
    return clip * (1.0 - cdf_b - cdf_a) + mean * (cdf_b - cdf_a) + std * (pdf_a - pdf_b)


class _ExpectedClippedOutput(nn.Module):
    """Export module: E[clip(a)] at the std the policy had when it was exported."""

    def __init__(self, std: torch.Tensor, clip: float) -> None:
        super().__init__()
        self.register_buffer("std", std.detach().clone())
        self.clip = float(clip)

    def forward(self, mlp_output: torch.Tensor) -> torch.Tensor:
        return expected_clipped_gaussian(mlp_output, self.std, self.clip)


class ClippedGaussianDistribution(GaussianDistribution):
    """`GaussianDistribution` for an env that clips actions to +-`clip`: the deterministic output is E[clip(a)]."""

    def __init__(self, output_dim: int, clip: float = 1.0, **gaussian_kwargs) -> None:
        super().__init__(output_dim, **gaussian_kwargs)
        if not clip > 0.0:
            raise ValueError(f"clip must be > 0 (the env's control.clip_actions), got {clip!r}")
        self.clip = float(clip)

    def current_std(self) -> torch.Tensor:
        """The std the distribution samples with: the learned parameter, clamped to `std_range`."""
        if self.std_type == "scalar":
            return self.std_param.clamp(self.std_range[0], self.std_range[1])
        return torch.exp(self.log_std_param.clamp(self.log_std_range[0], self.log_std_range[1]))

    def deterministic_output(self, mlp_output: torch.Tensor) -> torch.Tensor:
        return expected_clipped_gaussian(mlp_output, self.current_std(), self.clip)

    def as_deterministic_output_module(self) -> nn.Module:
        return _ExpectedClippedOutput(self.current_std(), self.clip)


def bind_action_clip(rsl_rl_cfg: dict, clip: float) -> None:
    """Give a `ClippedGaussianDistribution` in `rsl_rl_cfg`'s actor the env's action clip (in place); any other
    distribution is left as it is. A `clip` already in the config that disagrees with the env's is an error."""
    dist = (rsl_rl_cfg.get("actor") or {}).get("distribution_cfg")
    if not isinstance(dist, dict):
        return
    from rsl_rl.utils import resolve_callable

    cls = resolve_callable(dist.get("class_name", ""))
    if not (isinstance(cls, type) and issubclass(cls, ClippedGaussianDistribution)):
        return
    given = dist.get("clip")
    if given is not None and float(given) != float(clip):
        raise ValueError(
            f"actor.distribution_cfg.clip is {given} but the env clips actions at control.clip_actions = {clip}: "
            "leave the distribution's clip unset (it takes the env's)"
        )
    dist["clip"] = float(clip)


def deterministic_action_name(policy) -> str:
    """What `policy` (an rsl-rl model, or any callable) plays as its deterministic action, for evaluation files."""
    if isinstance(getattr(policy, "distribution", None), ClippedGaussianDistribution):
        return "expected clipped action E[clip(a)]"
    return "mean action"
