"""rsl-rl's PPO, reporting how far each update moved the policy: its KL divergence and PPO's clip fraction."""

from __future__ import annotations

import torch
from rsl_rl.algorithms import PPO


class DiagnosedPPO(PPO):
    """rsl-rl's PPO. Its update's losses (TensorBoard's ``Loss/*``) also hold, over the whole rollout:

    - ``kl``: the mean KL divergence from the policy that collected the rollout to the updated one, the figure the
      adaptive learning-rate schedule steers to ``desired_kl`` (rsl-rl reads it per mini-batch, during the update);
    - ``clip_fraction``: the share of the rollout's samples whose probability ratio under the updated policy lies
      outside ``1 +- clip_param``, where PPO's clipped objective stopped pulling.
    """

    def update(self) -> dict[str, float]:
        losses = super().update()  # the storage's clear() only rewinds its step counter: the rollout is still there
        losses.update(self.policy_change())
        return losses

    @torch.no_grad()
    def policy_change(self) -> dict[str, float]:
        """``kl`` and ``clip_fraction`` of the updated policy against the rollout in the storage ({} for a recurrent
        policy, whose rollout would have to be replayed with its hidden states)."""
        st = self.storage
        if self.actor.is_recurrent or st.distribution_params is None:
            return {}
        obs = st.observations.flatten(0, 1)
        self.actor(obs, stochastic_output=True)  # sets the distribution for these observations
        new_params = self.actor.output_distribution_params
        old_params = tuple(p.flatten(0, 1) for p in st.distribution_params)
        kl = self.actor.get_kl_divergence(old_params, new_params).mean()
        log_prob = self.actor.get_output_log_prob(st.actions.flatten(0, 1)).view(-1)
        ratio = torch.exp(log_prob - st.actions_log_prob.flatten(0, 1).view(-1))
        clipped = ((ratio - 1.0).abs() > self.clip_param).float().mean()
        return {"kl": float(kl), "clip_fraction": float(clipped)}
