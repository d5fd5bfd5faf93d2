"""Left-right mirror images of a humanoid's observations and actions, for rsl-rl's symmetry extension.

rsl-rl 5.5.1 (``rsl_rl.extensions.symmetry``) calls ``f(env, obs, actions)`` and expects the originals followed by
their mirror images along the batch. This module builds, once per env, an index/sign table per observation group:
entry ``j`` of the mirror image is ``sign[j] * x[index[j]]``. The tables come from names, not from hand-written
numbers: each observation term of ``cfg.observations`` (policy, then critic_extra) needs a mirror rule by its name
(a term without one is a ``MirrorRuleError``, so that a new term cannot be augmented wrongly), and the joint table
comes from ``cfg.asset.mirror_pairs``, checked against the model's joint axes.

The mirror is the reflection M = diag(1, -1, 1) across the robot's sagittal plane (y -> -y):

- polar vectors (gravity, accelerations, velocities, offsets in the horizontal plane) flip their y entry;
- axial vectors (angular velocity) map to det(M) M w: x and z flip, y keeps;
- joints swap left and right by the mirror pairs with their signs; an unpaired joint on the sagittal plane keeps
  its angle when its axis lies along y (pitch) and negates it when its axis lies in the x-z plane (roll, yaw);
- scalars keep.
"""

from __future__ import annotations

import weakref
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import mujoco
import numpy as np
import torch
from tensordict import TensorDict

from sts_gym.utils.errors import UserError

# Tolerances of the model checks (root-body frame at qpos0). 1 mm: the G1's left and right joint anchors agree to
# 0.01 mm; 0.01: the axes of its pairs agree to 1e-4. 2 mm for sites: its sole touch zones are split 0.5 mm off the
# foot's centre line (g1_29dof.xml), so a corner's mirror site lies 0.5 mm from the mirrored point.
ANCHOR_TOL = 1e-3
AXIS_TOL = 1e-2
SITE_TOL = 2e-3

# A table: (index, sign), entry j of the mirror image is sign[j] * x[index[j]], indices local to a term.
MirrorTable = tuple[list[int], list[float]]
# A rule: the table of one observation term, given the env (whose joints, sites and sensors it may read).
MirrorRule = Callable[[Any], MirrorTable]


class MirrorRuleError(UserError, ValueError):
    """An observation term without a mirror rule, or a robot description that does not mirror onto itself."""


# ---------------------------------------------------------------------------------------------- rules
def keep(width: int = 1) -> MirrorRule:
    """Scalars (or any entries that do not change under the mirror)."""
    return lambda env: (list(range(width)), [1.0] * width)


def polar(width: int = 3) -> MirrorRule:
    """A polar vector, (x, y) or (x, y, z): y flips."""
    if width not in (2, 3):
        raise ValueError(f"a polar vector has 2 or 3 entries, not {width}")
    return lambda env: (list(range(width)), [1.0, -1.0, 1.0][:width])


def axial() -> MirrorRule:
    """An axial vector (x, y, z), e.g. an angular velocity: x and z flip, y keeps."""
    return lambda env: ([0, 1, 2], [-1.0, 1.0, -1.0])


def joints(env: Any) -> MirrorTable:
    """One entry per actuated joint (positions, velocities, actions): the env's joint table."""
    return joint_mirror(env)


# Humanoid's own observation terms (sts_gym/envs/base/humanoid.py).
HUMANOID_MIRROR_RULES: dict[str, MirrorRule] = {
    "gravity": polar(3),  # projected gravity in the trunk frame
    "gyro": axial(),  # trunk angular velocity
    "acc": polar(3),  # trunk accelerometer
    "dof_pos": joints,
    "dof_vel": joints,
    "actions": joints,
    "beta_max": keep(1),
    "head_height": keep(1),
    "com_height": keep(1),
    "com_vel": polar(3),
}


# ---------------------------------------------------------------------------------------------- model geometry
_M = np.diag([1.0, -1.0, 1.0])


def _root_frame_kinematics(mjm: mujoco.MjModel, root_body: int) -> tuple[mujoco.MjData, np.ndarray, np.ndarray]:
    """MjData after kinematics at qpos0, and the root body's position and rotation (the frame mirrored in)."""
    d = mujoco.MjData(mjm)
    mujoco.mj_kinematics(mjm, d)
    return d, d.xpos[root_body].copy(), d.xmat[root_body].reshape(3, 3).copy()


def _pair_fields(pair: Any) -> tuple[str, str, float]:
    """(left, right, sign) of a MirrorPair or of its dict form (a config read back from JSON)."""
    if isinstance(pair, Mapping):
        return str(pair["left"]), str(pair["right"]), float(pair["sign"])
    return str(pair.left), str(pair.right), float(pair.sign)


def joint_mirror(env: Any) -> MirrorTable:
    """(index, sign) over `env.joint_names`: each joint of `cfg.asset.mirror_pairs` takes its twin's value times the
    pair's sign; each unpaired joint keeps its own, times +1 for an axis along y and -1 for an axis in the x-z plane.

    Checked against the model at qpos0, in the root body's frame: a pair's anchors must be mirror images and its
    axes must map onto each other with the pair's sign; an unpaired joint must lie on the sagittal plane with its
    axis along y or in the x-z plane; only hinge joints.
    """
    names = list(env.joint_names)
    mjm = env.mj_model
    n = len(names)
    index: list[int | None] = [None] * n
    sign: list[float | None] = [None] * n
    groups = getattr(env.cfg.asset, "mirror_pairs", None) or {}
    for group, pairs in groups.items():
        for pair in pairs:
            left, right, s = _pair_fields(pair)
            where = f"cfg.asset.mirror_pairs[{group!r}] pair ({left}, {right})"
            missing = [j for j in (left, right) if j not in names]
            if missing:
                raise MirrorRuleError(f"{where}: {missing} not among the actuated joints")
            i, k = names.index(left), names.index(right)
            if i == k or index[i] is not None or index[k] is not None:
                raise MirrorRuleError(f"{where}: a joint is paired twice (or with itself)")
            if s not in (1.0, -1.0):
                raise MirrorRuleError(f"{where}: sign must be +1 or -1, got {s}")
            index[i], index[k], sign[i], sign[k] = k, i, s, s

    d, root_pos, root_rot = _root_frame_kinematics(mjm, env.root_body)
    anchors, axes = [], []
    for name in names:
        jid = mjm.joint(name).id
        if mjm.jnt_type[jid] != mujoco.mjtJoint.mjJNT_HINGE:
            raise MirrorRuleError(f"joint {name!r}: only hinge joints have a mirror rule")
        anchors.append(root_rot.T @ (d.xanchor[jid] - root_pos))
        axes.append(root_rot.T @ d.xaxis[jid])
    for i, name in enumerate(names):
        mirrored_axis = -_M @ axes[i]  # a rotation axis is an axial vector
        if index[i] is None:  # unpaired: on the sagittal plane, maps onto itself
            if abs(anchors[i][1]) > ANCHOR_TOL:
                raise MirrorRuleError(
                    f"joint {name!r} is in no cfg.asset.mirror_pairs pair but lies "
                    f"{anchors[i][1] * 1e3:.1f} mm off the sagittal plane"
                )
            s = float(mirrored_axis @ axes[i])
            if abs(abs(s) - 1.0) > AXIS_TOL:
                raise MirrorRuleError(
                    f"joint {name!r} is in no cfg.asset.mirror_pairs pair and its axis "
                    f"{np.round(axes[i], 3).tolist()} is neither along y nor in the x-z plane"
                )
            index[i], sign[i] = i, float(np.sign(s))
            continue
        k = int(index[i])
        gap = np.linalg.norm(_M @ anchors[i] - anchors[k])
        if gap > ANCHOR_TOL:
            raise MirrorRuleError(
                f"joints {name!r} and {names[k]!r} are paired, but their anchors are "
                f"{gap * 1e3:.1f} mm from mirror images of each other at qpos0"
            )
        dot = float(mirrored_axis @ axes[k])
        if abs(dot - float(sign[i])) > AXIS_TOL:
            raise MirrorRuleError(
                f"joints {name!r} and {names[k]!r} are paired with sign {sign[i]:+g}, but the "
                f"model's mirrored axis gives {dot:+.3f}: fix the pair's sign"
            )
    return [int(i) for i in index], [float(s) for s in sign]


def site_mirror(env: Any, sites: Sequence[int], tol: float = SITE_TOL) -> list[int]:
    """The permutation of `sites` (model site ids) that maps each onto its mirror image: position j of the result is
    the position in `sites` of the site nearest to the mirror image of `sites[j]`, in the root body's frame at qpos0.
    A site whose mirror image is more than `tol` from every site of the list, or two sites with one mirror, is an
    error."""
    mjm = env.mj_model
    d, root_pos, root_rot = _root_frame_kinematics(mjm, env.root_body)
    pos = np.stack([root_rot.T @ (d.site_xpos[s] - root_pos) for s in sites])
    perm = []
    for j, s in enumerate(sites):
        dist = np.linalg.norm(pos - _M @ pos[j], axis=1)
        k = int(dist.argmin())
        if dist[k] > tol:
            raise MirrorRuleError(
                f"site {mjm.site(s).name!r}: no site of the list lies within {tol * 1e3:.1f} mm of "
                f"its mirror image (nearest: {mjm.site(sites[k]).name!r}, {dist[k] * 1e3:.1f} mm)"
            )
        perm.append(k)
    if sorted(perm) != list(range(len(sites))):
        raise MirrorRuleError(f"sites {[mjm.site(s).name for s in sites]} do not mirror one to one: {perm}")
    return perm


# ---------------------------------------------------------------------------------------------- tables
class ObservationMirror:
    """The index/sign tables of one env: per observation group ("policy": cfg.observations.policy; "critic": the
    policy terms, then cfg.observations.critic_extra), and for the actions."""

    def __init__(self, env: Any, rules: Mapping[str, MirrorRule]):
        groups = {"policy": list(env.policy_terms), "critic": [*env.policy_terms, *env.critic_extra_terms]}
        self.term_slices: dict[str, dict[str, slice]] = {}
        self.tables: dict[str, tuple[torch.Tensor, torch.Tensor]] = {}
        for group, terms in groups.items():
            index, sign, slices, offset = [], [], {}, 0
            for name, term in terms:
                rule = rules.get(name)
                if rule is None:
                    raise MirrorRuleError(
                        f"observation term {name!r} ({group}) has no mirror rule: add one to the task's rules "
                        f"(sts_gym/envs/base/symmetry.py: keep, polar, axial, joints) before training with symmetry"
                    )
                width = int(term().shape[1])
                i, s = rule(env)
                if len(i) != width or len(s) != width or sorted(i) != list(range(width)):
                    raise MirrorRuleError(
                        f"observation term {name!r}: its mirror rule gives {len(i)} entries {i}, the term has {width}"
                    )
                index += [offset + k for k in i]
                sign += list(s)
                slices[name] = slice(offset, offset + width)
                offset += width
            self.term_slices[group] = slices
            self.tables[group] = (
                torch.tensor(index, dtype=torch.long, device=env.device),
                torch.tensor(sign, dtype=torch.float32, device=env.device),
            )
        i, s = joint_mirror(env)
        self.tables["actions"] = (
            torch.tensor(i, dtype=torch.long, device=env.device),
            torch.tensor(s, dtype=torch.float32, device=env.device),
        )

    def _apply(self, key: str, x: torch.Tensor) -> torch.Tensor:
        index, sign = self.tables[key]
        if x.shape[-1] != index.numel():
            raise MirrorRuleError(f"{key}: {x.shape[-1]} entries, the mirror table has {index.numel()}")
        return x[..., index.to(x.device)] * sign.to(device=x.device, dtype=x.dtype)

    def observations(self, obs: TensorDict) -> TensorDict:
        """The mirror image of each group of `obs` (a TensorDict of "policy" and/or "critic")."""
        unknown = [k for k in obs.keys() if k not in self.tables or k == "actions"]
        if unknown:
            raise MirrorRuleError(f"observation groups {unknown} have no mirror table (known: policy, critic)")
        return TensorDict({k: self._apply(k, v) for k, v in obs.items()}, batch_size=obs.batch_size, device=obs.device)

    def actions(self, actions: torch.Tensor) -> torch.Tensor:
        """The mirror image of (..., num_actions) actions."""
        return self._apply("actions", actions)


_MIRRORS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def observation_mirror(env: Any, rules: Mapping[str, MirrorRule]) -> ObservationMirror:
    """The env's ObservationMirror for `rules`, built on first use and kept for the env's life."""
    per_env = _MIRRORS.setdefault(env, {})
    mirror = per_env.get(id(rules))
    if mirror is None:
        mirror = per_env[id(rules)] = ObservationMirror(env, rules)
    return mirror


def augment_with_mirror(
    env: Any, obs: TensorDict | None, actions: torch.Tensor | None, rules: Mapping[str, MirrorRule]
) -> tuple[TensorDict | None, torch.Tensor | None]:
    """rsl-rl's data augmentation contract: (obs followed by its mirror image, actions followed by theirs) along
    the batch, None where given None."""
    mirror = observation_mirror(env, rules)
    obs_aug = None if obs is None else torch.cat([obs, mirror.observations(obs)], dim=0)
    actions_aug = None if actions is None else torch.cat([actions, mirror.actions(actions)], dim=0)
    return obs_aug, actions_aug
