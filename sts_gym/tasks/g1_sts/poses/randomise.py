"""Where the robot sits: lane 0 fitted to our model, and the paper's randomised DOFs of each candidate pose.

Paper Sec. 2.2 ("Randomisation"): the seat height (a small jitter inside each lane), the pelvis position along
the seat plane (x, small y), the pelvis pitch and the torso pitch, the planar position (and a small toe-out yaw)
of each foot, flat on the floor; the arms in joint space.
"""

from __future__ import annotations

import math
from typing import Any

import mujoco
import numpy as np

from sts_gym.tasks.g1_sts.poses.library import load_model

__all__ = [
    "FOOT_DX",
    "SPHERE_X_DEEP",
    "SPHERE_X_FRONT",
    "SPHERE_X_MIN_WIDTH",
    "fit_lane0_seat_height",
    "sample_arms",
    "sample_params",
]


# ==============================================================================================================
# Lane 0 (the seat fit)
# ==============================================================================================================


def fit_lane0_seat_height(mjm: mujoco.MjModel | None = None) -> float:
    """Lowest (default) chair fitted to our model: the deep-seat seat top.

    Pose: pelvis upright with its collision sphere resting on the seat, hip pitch such that the hip-knee line is
    horizontal (thighs horizontal, over the seat), knees bent so the shins are vertical, ankles so the feet are
    flat. The seat top is the height at which those soles touch the floor: the highest chair on which the robot
    still sits deep with horizontal thighs (higher chairs force the thighs down), which also gives the paper's
    ~0.34 m head rise.
    """
    mjm = load_model(None) if mjm is None else mjm
    d = mujoco.MjData(mjm)
    d.qpos[:] = mjm.qpos0
    d.qpos[2] = 1.0
    jid = {mjm.joint(i).name: i for i in range(mjm.njnt)}

    def qadr(n: str) -> int:
        return int(mjm.jnt_qposadr[jid[n]])

    for side in ("left", "right"):
        hip = mjm.body(f"{side}_hip_pitch_link").id
        knee = mjm.body(f"{side}_knee_link").id
        ankle = mjm.body(f"{side}_ankle_roll_link").id
        # hip pitch: rotate the hip-knee vector to horizontal; knee: shin (knee->ankle) vertical.
        for _ in range(20):
            mujoco.mj_kinematics(mjm, d)
            v = d.xpos[knee] - d.xpos[hip]
            d.qpos[qadr(f"{side}_hip_pitch_joint")] += math.atan2(v[2], math.hypot(v[0], v[1])) * 1.0
            mujoco.mj_kinematics(mjm, d)
            w = d.xpos[ankle] - d.xpos[knee]
            d.qpos[qadr(f"{side}_knee_joint")] += math.atan2(w[0], -w[2])
            mujoco.mj_kinematics(mjm, d)
            zax = d.xmat[ankle].reshape(3, 3)[:, 2]
            d.qpos[qadr(f"{side}_ankle_pitch_joint")] += math.atan2(zax[0], zax[2])
    mujoco.mj_kinematics(mjm, d)
    pelvis_g = mjm.geom("pelvis_collision").id
    seat_top = d.geom_xpos[pelvis_g][2] - mjm.geom_size[pelvis_g][0]
    sole = min(
        d.geom_xpos[g][2] - mjm.geom_size[g][0]
        for g in range(mjm.ngeom)
        if mjm.geom_bodyid[g] > 0 and "foot" in (mjm.geom(g).name or "")
    )
    return float(seat_top - sole)


# ==============================================================================================================
# Randomisation (the paper's DOFs)
# ==============================================================================================================

# Pelvis-sphere centre x on the seat (seat spans x in [-0.42, -0.10]): deep on low chairs, towards the front edge
# on high chairs (there the thighs slope down and the hip capsules must clear the seat's front edge).
SPHERE_X_DEEP = (-0.27, -0.17)
SPHERE_X_FRONT = -0.107  # most forward sphere centre (7 mm behind the edge, so it rests on the top face)
SPHERE_X_MIN_WIDTH = 0.02  # narrowest sphere-x band (high chairs)
_SPHERE_Y = 0.02
_PELVIS_PITCH = (-0.12, 0.05)  # rad, + = forward (anterior) tilt
_TORSO_PITCH = (-0.06, 0.09)  # rad, torso_link world pitch, + = leaning forward
FOOT_DX = (0.29, 0.42)  # foot site x minus pelvis origin x
_FOOT_Y = (0.10, 0.16)  # |foot y - pelvis y|
_FOOT_YAW = (-0.05, 0.20)  # toe-out (mirrored for the right foot)
_STAND_DROP = (0.008, 0.025)  # pelvis below its straight-leg height when standing
_STAND_PITCH = (-0.02, 0.05)
# Arm joints (left side; the right arm is drawn independently, roll/yaw ranges mirrored). Zero elbow = forearm
# forward, horizontal.
_ARM_RANGES = (
    (-0.50, 0.40),  # shoulder pitch
    (0.05, 0.40),  # shoulder roll (out)
    (-0.30, 0.30),  # shoulder yaw
    (-0.20, 0.90),  # elbow (+ = straighter / lower forearm)
    (-0.50, 0.50),  # wrist roll
    (-0.50, 0.50),  # wrist pitch
    (-0.50, 0.50),  # wrist yaw
)
_ARM_MIRROR = np.array([1.0, -1.0, -1.0, 1.0, -1.0, 1.0, -1.0])


def sample_params(
    rng: np.random.Generator, seat_nominal: float, jitter: float, sphere_x: tuple[float, float]
) -> dict[str, Any]:
    """The paper's randomised DOFs for one candidate (sphere_x: the height's calibrated pelvis-sphere band)."""
    seat = seat_nominal + rng.uniform(-jitter, jitter) if jitter > 0 else seat_nominal
    sx = sphere_x
    p = dict(
        seat=float(seat),
        sphere_x=float(rng.uniform(*sx)),
        sphere_y=float(rng.uniform(-_SPHERE_Y, _SPHERE_Y)),
        pelvis_pitch=float(rng.uniform(*_PELVIS_PITCH)),
        torso_pitch=float(rng.uniform(*_TORSO_PITCH)),
        foot_dx=(float(rng.uniform(*FOOT_DX)), float(rng.uniform(*FOOT_DX))),
        foot_y=(float(rng.uniform(*_FOOT_Y)), float(rng.uniform(*_FOOT_Y))),
        foot_yaw=(float(rng.uniform(*_FOOT_YAW)), float(rng.uniform(*_FOOT_YAW))),
        stand_drop=float(rng.uniform(*_STAND_DROP)),
        stand_pitch=float(rng.uniform(*_STAND_PITCH)),
        stand_dx=float(rng.uniform(-0.015, 0.01)),
    )
    return p


def sample_arms(rng: np.random.Generator) -> np.ndarray:
    """Both arms, independently, in joint space (14,): left arm, then right arm (ranges mirrored)."""
    left = np.array([rng.uniform(lo, hi) for lo, hi in _ARM_RANGES])
    right = np.array([rng.uniform(lo, hi) for lo, hi in _ARM_RANGES]) * _ARM_MIRROR
    return np.concatenate([left, right])
