"""g1_sts's mirror rules and rsl-rl's data augmentation function for it (off unless the train config asks):

    --set "train.algorithm.symmetry_cfg={'use_data_augmentation': True, 'use_mirror_loss': False,
           'mirror_loss_coeff': 0.0, 'data_augmentation_func': 'sts_gym.tasks.g1_sts.symmetry:mirror_g1_sts'}"

The policy's 97-D vector mirrors by Humanoid's rules (sts_gym/envs/base/symmetry.py); the critic's extras by the
rules below.
"""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDict

from sts_gym.envs.base.symmetry import (
    HUMANOID_MIRROR_RULES,
    MirrorRule,
    MirrorTable,
    augment_with_mirror,
    keep,
    polar,
    site_mirror,
)


def touch_force(env: Any) -> MirrorTable:
    """G1Sts._obs_touch_force: the foot-corner touch sensors (cfg.asset.foot_touch_sensors), each taking the reading
    of the sensor at its mirror corner (found from the sensors' site positions), then the seat's load, which keeps."""
    corners = site_mirror(env, env.foot_touch_sites.tolist())
    n = len(corners)
    return [*corners, n], [1.0] * (n + 1)


G1_STS_MIRROR_RULES: dict[str, MirrorRule] = {
    **HUMANOID_MIRROR_RULES,
    "rise_fraction": keep(1),
    "cop_offset": polar(2),  # COP from the feet's midpoint, (x, y)
    "hull_offset": polar(2),  # support-hull centroid from the feet's midpoint, (x, y)
    "touch_force": touch_force,
    "seat_height": keep(1),
    "assist_force": keep(1),  # vertical
}


def mirror_g1_sts(
    env: Any, obs: TensorDict | None = None, actions: torch.Tensor | None = None
) -> tuple[TensorDict | None, torch.Tensor | None]:
    """rsl-rl's `data_augmentation_func` for g1_sts: obs and actions, each followed by its left-right mirror image
    along the batch (None where given None)."""
    return augment_with_mirror(env, obs, actions, G1_STS_MIRROR_RULES)
