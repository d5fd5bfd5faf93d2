"""What a rollout of a built env checks, apart from the env: the worlds that went non-finite (`NonFiniteWatch`,
raising `NonFiniteStateError`) and the evaluation options a task does not take (`UnsupportedEvaluationOption`)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch

from sts_gym.utils.errors import UserError

if TYPE_CHECKING:
    from sts_gym.envs.base.humanoid import Humanoid


class NonFiniteStateError(UserError, RuntimeError):
    """A world went NaN/inf during an evaluation or a rollout; the message names the world and the step."""


class NonFiniteWatch:
    """The first control step at which each world went non-finite, kept on the device; `check` raises naming it.

    Call `record(env)` after every `env.step` and `check()` wherever the caller syncs with the host anyway.
    """

    def __init__(self, env: Humanoid):
        self.first_step = torch.full((env.num_envs,), -1, dtype=torch.long, device=env.device)
        self.steps = 0

    def record(self, env: Humanoid) -> None:
        self.first_step.masked_fill_(env.nonfinite_buf & (self.first_step < 0), self.steps)
        self.steps += 1

    def check(self) -> None:
        """Raise NonFiniteStateError for the world that went non-finite first (one host sync)."""
        seen = self.first_step >= 0
        if not bool(seen.any()):
            return
        step = torch.where(seen, self.first_step, self.steps).min()
        world = int(torch.nonzero(seen & (self.first_step == step))[0])
        others = int(seen.sum()) - 1
        also = f"; {others} other worlds did too" if others else ""
        raise NonFiniteStateError(
            f"world {world} (env index) went non-finite (a NaN/inf action or joint state) at control step "
            f"{int(step)} of the rollout (counting from 0){also}: the policy or the simulation diverged"
        )


class UnsupportedEvaluationOption(UserError, ValueError):
    """An evaluation option (a play.py flag) the task does not take."""
