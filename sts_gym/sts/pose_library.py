"""IK pose library of seated starts and paired standing references for the G1 sit-to-stand task.

Paper Sec. 2.2 ("Randomisation"): joint-space noise on a contact-rich seated pose either clips through the chair
or has to be tiny, so the initial seated states are produced by whole-body inverse kinematics (mink) over the
randomised DOFs

* the seat height (a small jitter inside each of the eight chair lanes),
* the pelvis position along the seat plane (x, small y), the pelvis pitch and the torso pitch,
* the planar position (and a small toe-out yaw) of each foot, flat on the floor,

with the arms randomised in joint space (free of the seat, the thighs and the body). Each seated pose is paired
with a standing reference of the same stance (same foot placements, upright, knees nearly straight). Every stored
pose is checked with MuJoCo (C) before it is kept: penetration, contacts, self-collision, joint ranges and, for
seated poses, a 0.5 s settle under the PD hold (see :class:`_PoseWorker`).

Lane 0 is fitted to our model (:func:`fit_lane0_seat_height`): the seat top at which the robot sits deep, pelvis
on the seat, hip-knee line horizontal, shins vertical and feet flat. The other lanes sit at the paper's offsets
above it (figures: ``paper_chair_lanes.offsets_above_lane0_m``).

Regenerate the shipped library (deterministic from the seed, whatever the worker count)::

    python sts_gym/scripts/make_pose_library.py --force    # ~29.3k poses, 2 workers, over the shipped file

Use in the env::

    lib = PoseLibrary.load(default_library_path(), mjm, device="cuda")
    idx = lib.sample(lanes)                                  # (N,) pose indices, on device
    qpos0, qpos_ref, h0 = lib.seated_qpos[idx], lib.standing_qpos[idx], lib.head_height_seated[idx]
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
import os
import time
import zipfile
from collections import Counter
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
import torch

from sts_gym.sts.constants import FEASIBLE_SEAT_RANGE, H_STAND, LANE0_SEAT_TOP, LANE_OFFSETS
from sts_gym.utils.checkpoints import atomic_write
from sts_gym.utils.errors import UserError
from sts_gym.utils.progress import progress_bar

__all__ = [
    "FEASIBLE_SEAT_RANGE",
    "GENERATOR_VERSION",
    "H_STAND",
    "LANE0_SEAT_TOP",
    "LANE_OFFSETS",
    "PoseLibrary",
    "PoseLibraryError",
    "read_library_file",
    "check_seat_heights",
    "default_lane_heights",
    "default_library_path",
    "default_model_path",
    "fit_lane0_seat_height",
    "generate",
    "model_fingerprint",
    "save_library",
]

GENERATOR_VERSION = 1
_ROOT = Path(__file__).resolve().parents[2]
_REGEN_HINT = "regenerate it with `python sts_gym/scripts/make_pose_library.py` (--force replaces the shipped one)"

SEAT_JITTER = 0.004  # +-4 mm seat-height jitter inside a lane (lanes are >= 10 mm apart: bands never overlap)
DEFAULT_POSES_PER_LANE = 3658  # 8 x 3658 = 29,264 >= the paper's 29,260
DEFAULT_SEED = 0

# --- validity thresholds -------------------------------------------------------------------------------------
MAX_PENETRATION = 0.002  # every contact must have dist > -2 mm
IK_TOL = 2e-4  # task error norm (m / rad) the IK must reach
FOOT_FLAT_COS = math.cos(math.radians(2.0))  # sole normal within 2 deg of vertical
MIN_FOOT_GEOMS = 5  # of the 7 sole capsules per foot touching the floor
SETTLE_TIME = 0.5  # s of PD hold on the chair
SETTLE_MAX_PELVIS_SHIFT = 0.03  # m
SETTLE_MAX_HEAD_DROP = 0.03  # m
SETTLE_MIN_SEAT_LOAD = 0.25  # share of the normal contact force carried by the seat after the settle
SIM_PEN = 0.0005  # target sinking of pelvis sphere / soles into seat / floor (so the contacts exist)
MAX_ATTEMPTS = 200  # per pose before the height is declared infeasible

REJECT_REASONS = (
    "ik_not_converged",
    "joint_range",
    "penetration",
    "self_collision",
    "bad_contact",
    "feet_not_flat",
    "pelvis_not_on_seat",
    "arms_in_collision",
    "settle_slid",
    "settle_head_drop",
    "settle_lost_contact",
    "standing_ik_not_converged",
    "standing_invalid",
)


class PoseLibraryError(UserError, RuntimeError):
    """A pose-library file is missing, corrupt, stale or made for another robot model."""


# ==============================================================================================================
# Paths, lanes, fingerprint
# ==============================================================================================================


def default_library_path() -> Path:
    return _ROOT / "resources" / "robots" / "g1" / "poses" / "g1_sts_poses.npz"


def default_model_path() -> Path:
    return _ROOT / "resources" / "robots" / "g1" / "scene_sts.xml"


def default_lane_heights(lane0: float = LANE0_SEAT_TOP) -> list[float]:
    return [round(lane0 + o, 6) for o in LANE_OFFSETS]


def model_fingerprint(mjm: mujoco.MjModel) -> str:
    """Hash of what the poses depend on (robot only, not the scene): nq, joint names and ranges, the robot's
    body names, masses and offsets, its collision geoms' sizes and placements."""
    h = hashlib.sha256()
    root = mjm.body("pelvis").id
    bodies = np.flatnonzero(mjm.body_rootid == mjm.body_rootid[root])
    geoms = np.flatnonzero(np.isin(mjm.geom_bodyid, bodies) & ((mjm.geom_contype | mjm.geom_conaffinity) > 0))
    h.update(f"nq={mjm.nq};nv={mjm.nv};njnt={mjm.njnt}".encode())
    h.update(",".join(mjm.joint(i).name for i in range(mjm.njnt)).encode())
    h.update(",".join(mjm.body(int(i)).name for i in bodies).encode())
    for arr in (
        mjm.jnt_range,
        mjm.body_mass[bodies],
        mjm.body_pos[bodies],
        mjm.body_quat[bodies],
        mjm.geom_size[geoms],
        mjm.geom_pos[geoms],
        mjm.geom_quat[geoms],
    ):
        h.update(np.round(np.asarray(arr, dtype=np.float64), 6).tobytes())
    return h.hexdigest()[:16]


def _load_model(path: str | Path | None) -> mujoco.MjModel:
    path = Path(path) if path is not None else default_model_path()
    if not path.is_file():
        raise FileNotFoundError(f"robot scene not found: {path}")
    return mujoco.MjModel.from_xml_path(str(path))


# ==============================================================================================================
# Small geometry helpers
# ==============================================================================================================


def _quat_yp(yaw: float, pitch: float) -> np.ndarray:
    """wxyz quaternion of R_z(yaw) R_y(pitch)."""
    cz, sz, cy, sy = math.cos(yaw / 2), math.sin(yaw / 2), math.cos(pitch / 2), math.sin(pitch / 2)
    return np.array([cz * cy, -sz * sy, cz * sy, sz * cy])


QPOS_QUANTUM = 2.0**-16  # stored qpos grid (15 um / 15 urad): the npz compresses to ~5 MB instead of ~7 MB


def _store(q: np.ndarray) -> np.ndarray:
    """The pose as it will be stored (float32 on a 2^-16 grid, unit quaternion), back in float64.

    Every check runs on this value, so what is shipped is exactly what was validated.
    """
    x = np.asarray(q, dtype=np.float64).copy()
    x[np.abs(x) < 1e-6] = 0.0
    x = np.round(x / QPOS_QUANTUM) * QPOS_QUANTUM
    x[3:7] /= np.linalg.norm(x[3:7])
    return x.astype(np.float32).astype(np.float64)


def _set_seat(mjm: mujoco.MjModel, seat_gid: int, seat_top: float) -> None:
    mjm.geom_pos[seat_gid, 2] = seat_top - mjm.geom_size[seat_gid, 2]


def fit_lane0_seat_height(mjm: mujoco.MjModel | None = None) -> float:
    """Lowest (default) chair fitted to our model: the deep-seat seat top.

    Pose: pelvis upright with its collision sphere resting on the seat, hip pitch such that the hip-knee line is
    horizontal (thighs horizontal, over the seat), knees bent so the shins are vertical, ankles so the feet are
    flat. The seat top is the height at which those soles touch the floor: the highest chair on which the robot
    still sits deep with horizontal thighs (higher chairs force the thighs down), which also gives the paper's
    ~0.34 m head rise.
    """
    mjm = _load_model(None) if mjm is None else mjm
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
_SPHERE_X_DEEP = (-0.27, -0.17)
_SPHERE_X_FRONT = -0.107  # most forward sphere centre (7 mm behind the edge, so it rests on the top face)
_SPHERE_X_MIN_WIDTH = 0.02  # narrowest sphere-x band (high chairs)
_HIP_PEN_CALIB = 0.0015  # hip-capsule/seat penetration allowed at the calibration pose (< MAX_PENETRATION)
_SPHERE_Y = 0.02
_PELVIS_PITCH = (-0.12, 0.05)  # rad, + = forward (anterior) tilt
_TORSO_PITCH = (-0.06, 0.09)  # rad, torso_link world pitch, + = leaning forward
_FOOT_DX = (0.29, 0.42)  # foot site x minus pelvis origin x
_FOOT_Y = (0.10, 0.16)  # |foot y - pelvis y|
_FOOT_YAW = (-0.05, 0.20)  # toe-out (mirrored for the right foot)
_STAND_DROP = (0.008, 0.025)  # pelvis below its straight-leg height when standing
_STAND_PITCH = (-0.02, 0.05)
# Arm joints (left side; the right arm is drawn independently, roll/yaw ranges mirrored). Zero elbow = forearm forward, horizontal.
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
_ARM_TRIES = 20


def _sample_params(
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
        foot_dx=(float(rng.uniform(*_FOOT_DX)), float(rng.uniform(*_FOOT_DX))),
        foot_y=(float(rng.uniform(*_FOOT_Y)), float(rng.uniform(*_FOOT_Y))),
        foot_yaw=(float(rng.uniform(*_FOOT_YAW)), float(rng.uniform(*_FOOT_YAW))),
        stand_drop=float(rng.uniform(*_STAND_DROP)),
        stand_pitch=float(rng.uniform(*_STAND_PITCH)),
        stand_dx=float(rng.uniform(-0.015, 0.01)),
    )
    return p


def _sample_arms(rng: np.random.Generator) -> np.ndarray:
    """Both arms, independently, in joint space (14,): left arm, then right arm (ranges mirrored)."""
    left = np.array([rng.uniform(lo, hi) for lo, hi in _ARM_RANGES])
    right = np.array([rng.uniform(lo, hi) for lo, hi in _ARM_RANGES]) * _ARM_MIRROR
    return np.concatenate([left, right])


# ==============================================================================================================
# Worker: IK + MuJoCo validation (one per process)
# ==============================================================================================================


class _PoseWorker:
    """Holds the models, MuJoCo data and mink tasks of one process."""

    def __init__(self, mjm_path: str | Path | None = None):
        import mink  # local: only the generator needs mink

        self.mink = mink
        self.m = _load_model(mjm_path)
        m = self.m
        # The seat is a world-body geom moved through geom_pos. MuJoCo's midphase uses a BVH of each body's
        # geoms built at compile time, which does not see that move (contacts with a raised seat are missed),
        # so the midphase is off in our copies (the model is small: the broadphase alone is cheap).
        m.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_MIDPHASE
        self.d = mujoco.MjData(m)
        # Self-collision variant: robot geoms collide with each other too (parent/child filter and <exclude>s
        # still apply); robot-world bits are unchanged in effect.
        self.ms = copy.deepcopy(m)
        rob = (self.ms.geom_bodyid > 0) & ((self.ms.geom_contype | self.ms.geom_conaffinity) > 0)
        self.ms.geom_contype[rob] = 3
        self.ms.geom_conaffinity[rob] = 3
        self.ds = mujoco.MjData(self.ms)

        self.seat = m.geom("seat").id
        self.floor = m.geom("floor").id
        self.pelvis_geom = m.geom("pelvis_collision").id
        self.head_site = m.site("head").id
        self.pelvis_body = m.body("pelvis").id
        self.ankle_body = [m.body("left_ankle_roll_link").id, m.body("right_ankle_roll_link").id]
        names = [m.geom(g).name or "" for g in range(m.ngeom)]
        body_of = m.geom_bodyid
        body_names = [m.body(i).name for i in range(m.nbody)]
        self.is_robot = body_of > 0
        self.foot_geoms = [
            {g for g in range(m.ngeom) if names[g].startswith(f"{s}_foot")} for s in ("left", "right")
        ]
        # Geoms allowed to touch the seat: pelvis sphere, hip and thigh capsules (sitting on them).
        self.seat_ok = {g for g in range(m.ngeom) if names[g] == "pelvis_collision" or "hip_collision" in names[g]
                        or "thigh_collision" in names[g]}
        arm_bodies = {i for i, n in enumerate(body_names) if any(k in n for k in ("shoulder", "elbow", "wrist"))}
        self.arm_geoms = {g for g in range(m.ngeom) if body_of[g] in arm_bodies}
        self.jnt_lo = m.jnt_range[1:, 0].copy()
        self.jnt_hi = m.jnt_range[1:, 1].copy()
        jn = [m.joint(i).name for i in range(1, m.njnt)]
        self.arm_q = np.array([7 + i for i, n in enumerate(jn) if any(k in n for k in ("shoulder", "elbow", "wrist"))])
        assert len(self.arm_q) == 14
        self.nsettle = int(round(SETTLE_TIME / m.opt.timestep))

        # mink
        self.cfg = mink.Configuration(m)
        self.t_pelvis = mink.FrameTask("pelvis", "body", position_cost=10.0, orientation_cost=10.0)
        self.t_feet = [
            mink.FrameTask(f"{s}_foot", "site", position_cost=10.0, orientation_cost=10.0) for s in ("left", "right")
        ]
        self.t_torso = mink.FrameTask("torso_link", "body", position_cost=0.0, orientation_cost=5.0)
        self.t_post = mink.PostureTask(m, cost=1e-2)
        self.limits = [mink.ConfigurationLimit(m)]
        import qpsolvers

        if "daqp" not in qpsolvers.available_solvers:
            raise ImportError("the pose-library generator needs the DAQP QP solver for mink: pip install daqp")
        self.solver = "daqp"  # fixed (not "whatever is installed"): the library must not depend on the solver
        # Generic seated / standing initial guesses (fixed: a pose never depends on another pose).
        self.q_sit0 = m.qpos0.copy()
        self.q_stand0 = m.qpos0.copy()
        for o in (0, 6):
            self.q_sit0[7 + o] = -1.45
            self.q_sit0[10 + o] = 1.55
            self.q_stand0[7 + o] = -0.2
            self.q_stand0[10 + o] = 0.4
            self.q_stand0[11 + o] = -0.2
        # sole (site) offset: foot site is 2 mm below the sole capsules' bottom
        self.site_below_sole = 0.002

    # ---------------------------------------------------------------------------------------------------------
    def _ik(self, q_init: np.ndarray, pelvis_pos, pelvis_quat, torso_quat, feet, iters: int = 40):
        mink = self.mink
        SE3, SO3 = mink.SE3, mink.SO3
        self.t_pelvis.set_target(SE3.from_rotation_and_translation(SO3(pelvis_quat), np.asarray(pelvis_pos)))
        self.t_torso.set_target(SE3.from_rotation_and_translation(SO3(torso_quat), np.zeros(3)))
        for task, (pos, quat) in zip(self.t_feet, feet):
            task.set_target(SE3.from_rotation_and_translation(SO3(quat), np.asarray(pos)))
        q = q_init.copy()
        q[0:3] = pelvis_pos
        q[3:7] = pelvis_quat
        self.cfg.update(q)
        self.t_post.set_target(q_init)
        tasks = [self.t_pelvis, *self.t_feet, self.t_torso, self.t_post]
        err = np.inf
        for _ in range(iters):
            v = mink.solve_ik(self.cfg, tasks, 1.0, self.solver, damping=1e-4, limits=self.limits)
            self.cfg.integrate_inplace(v, 1.0)
            err = max(
                float(np.linalg.norm(self.t_pelvis.compute_error(self.cfg))),
                float(np.linalg.norm(self.t_feet[0].compute_error(self.cfg))),
                float(np.linalg.norm(self.t_feet[1].compute_error(self.cfg))),
                float(np.linalg.norm(self.t_torso.compute_error(self.cfg)[3:])),
            )
            if err < IK_TOL:
                break
        return self.cfg.q.copy(), err

    # ---------------------------------------------------------------------------------------------------------
    def _contacts(self, q: np.ndarray, seat: float):
        """Contacts of pose q in the self-collision model: a list of (geom1, geom2, dist)."""
        ms, ds = self.ms, self.ds
        _set_seat(ms, self.seat, seat)
        ds.qpos[:] = q
        mujoco.mj_kinematics(ms, ds)
        mujoco.mj_collision(ms, ds)
        return [(int(c.geom1), int(c.geom2), float(c.dist)) for c in ds.contact[: ds.ncon]], ds

    def _check_static(self, q: np.ndarray, seat: float, seated: bool, ignore_arms: bool = False) -> str | None:
        """None if pose q is valid, else the rejection reason (penetration, contacts, self-collision, ranges)."""
        if np.any(q[7:] < self.jnt_lo - 1e-6) or np.any(q[7:] > self.jnt_hi + 1e-6):
            return "joint_range"
        contacts, ds = self._contacts(q, seat)
        feet = [set(), set()]
        pelvis_on_seat = False
        for g1, g2, dist in contacts:
            if ignore_arms and (g1 in self.arm_geoms or g2 in self.arm_geoms):
                continue
            if dist < -MAX_PENETRATION:
                return "penetration"
            r1, r2 = self.is_robot[g1], self.is_robot[g2]
            if r1 and r2:
                return "arms_in_collision" if (g1 in self.arm_geoms or g2 in self.arm_geoms) else "self_collision"
            w, r = (g1, g2) if r2 else (g2, g1)
            if r in self.arm_geoms:
                return "arms_in_collision"
            if w == self.floor:
                for k in (0, 1):
                    if r in self.foot_geoms[k]:
                        feet[k].add(r)
                        break
                else:
                    return "bad_contact"
            elif w == self.seat:
                if not seated or r not in self.seat_ok:
                    return "bad_contact"
                pelvis_on_seat |= r == self.pelvis_geom
        for k in (0, 1):
            zax = ds.xmat[self.ankle_body[k]].reshape(3, 3)[:, 2]
            if len(feet[k]) < MIN_FOOT_GEOMS or zax[2] < FOOT_FLAT_COS:
                return "feet_not_flat"
        if seated and not pelvis_on_seat:
            return "pelvis_not_on_seat"
        return None

    def _settle(self, q: np.ndarray, seat: float) -> tuple[str | None, float]:
        """0.5 s under the PD hold (ctrl = the pose's joint angles) on the chair; returns (reason, seat load)."""
        m, d = self.m, self.d
        _set_seat(m, self.seat, seat)
        mujoco.mj_resetData(m, d)
        d.qpos[:] = q
        d.ctrl[:] = q[7:]
        mujoco.mj_forward(m, d)
        p0 = d.xpos[self.pelvis_body].copy()
        h0 = d.site_xpos[self.head_site][2]
        for _ in range(self.nsettle):
            mujoco.mj_step(m, d)
        mujoco.mj_forward(m, d)
        if np.linalg.norm(d.xpos[self.pelvis_body] - p0) > SETTLE_MAX_PELVIS_SHIFT:
            return "settle_slid", 0.0
        if h0 - d.site_xpos[self.head_site][2] > SETTLE_MAX_HEAD_DROP:
            return "settle_head_drop", 0.0
        f6 = np.zeros(6)
        seat_f = floor_f = 0.0
        feet = [False, False]
        for i in range(d.ncon):
            c = d.contact[i]
            g1, g2 = int(c.geom1), int(c.geom2)
            mujoco.mj_contactForce(m, d, i, f6)
            if self.seat in (g1, g2):
                seat_f += f6[0]
            elif self.floor in (g1, g2):
                floor_f += f6[0]
                r = g2 if g1 == self.floor else g1
                feet[0] |= r in self.foot_geoms[0]
                feet[1] |= r in self.foot_geoms[1]
        load = float(seat_f / max(seat_f + floor_f, 1e-9))
        # Still seated: the seat (pelvis sphere or, on the front edge of high chairs, the hip capsules) carries a
        # real share of the weight, and both feet are still down.
        if load < SETTLE_MIN_SEAT_LOAD or not (feet[0] and feet[1]):
            return "settle_lost_contact", 0.0
        return None, load

    def head_height(self, q: np.ndarray) -> float:
        self.d.qpos[:] = q
        mujoco.mj_kinematics(self.m, self.d)
        return float(self.d.site_xpos[self.head_site][2])

    # ---------------------------------------------------------------------------------------------------------
    def attempt(self, p: dict[str, Any], arms_rng: np.random.Generator, settle: bool = True):
        """One candidate pair from the sampled DOFs p. Returns (reason or None, seated q, standing q, extras)."""
        seat = p["seat"]
        pos, pquat, tquat, feet = self.seated_targets(p)
        q, err = self._ik(self.q_sit0, pos, pquat, tquat, feet)
        if err > IK_TOL:
            return "ik_not_converged", None, None, None
        q = _store(q)  # validate what is stored
        reason = self._check_static(q, seat, seated=True, ignore_arms=True)
        if reason is not None:
            return reason, None, None, None
        # Arms in joint space: resample until free of the seat, the thighs and the body (one rejection if none is).
        for _ in range(_ARM_TRIES):
            q[self.arm_q] = np.clip(_sample_arms(arms_rng), self.jnt_lo[self.arm_q - 7], self.jnt_hi[self.arm_q - 7])
            q = _store(q)
            reason = self._check_static(q, seat, seated=True)
            if reason is None:
                break
        if reason is not None:
            return "arms_in_collision", None, None, None
        load = float("nan")
        if settle:
            reason, load = self._settle(q, seat)
            if reason is not None:
                return reason, None, None, None
        # Standing reference: same foot placements, pelvis above the feet, upright, knees nearly straight.
        mid = 0.5 * (feet[0][0] + feet[1][0])
        straight = self.m.qpos0[2]  # pelvis height of the zero (straight-leg) pose, 0.793 m
        spos = np.array([mid[0] - 0.04 + p["stand_dx"], mid[1], straight - p["stand_drop"]])
        qs_init = self.q_stand0.copy()
        qs_init[self.arm_q] = q[self.arm_q]
        qs, err = self._ik(qs_init, spos, _quat_yp(0.0, p["stand_pitch"]), _quat_yp(0.0, 0.0), feet)
        if err > IK_TOL:
            return "standing_ik_not_converged", None, None, None
        qs = _store(qs)
        if self._check_static(qs, seat, seated=False) is not None:
            return "standing_invalid", None, None, None
        extras = dict(
            head_seated=self.head_height(q),
            head_standing=self.head_height(qs),
            seat_load=load,
        )
        return None, q, qs, extras

    # ---------------------------------------------------------------------------------------------------------
    def seated_targets(self, p: dict[str, Any]):
        seat, pp = p["seat"], p["pelvis_pitch"]
        # Pelvis origin from the collision sphere centre (0, 0, -0.08 in the pelvis frame) resting on the seat.
        zc = seat + self.m.geom_size[self.pelvis_geom][0] - SIM_PEN
        pos = np.array([p["sphere_x"] + 0.08 * math.sin(pp), p["sphere_y"], zc + 0.08 * math.cos(pp)])
        feet = []
        for k, sgn in ((0, 1.0), (1, -1.0)):
            fpos = np.array([pos[0] + p["foot_dx"][k], pos[1] + sgn * p["foot_y"][k], -SIM_PEN - self.site_below_sole])
            feet.append((fpos, _quat_yp(sgn * p["foot_yaw"][k], 0.0)))
        return pos, _quat_yp(0.0, pp), _quat_yp(0.0, p["torso_pitch"]), feet

    def _seat_penetration(self, p: dict[str, Any]) -> float:
        """Deepest robot-seat penetration (>= 0, m) of the seated IK solution of p (inf if the IK fails)."""
        q, err = self._ik(self.q_sit0, *self.seated_targets(p))
        if err > IK_TOL:
            return math.inf
        contacts, _ = self._contacts(q, p["seat"])
        return max([0.0] + [-dist for g1, g2, dist in contacts if self.seat in (g1, g2)])

    def calibrate(self, seat_nominal: float, jitter: float) -> tuple[float, float] | None:
        """Pelvis-sphere x band for a seat height, or None if no band is feasible.

        Deep (``_SPHERE_X_DEEP``) where the thighs clear the seat; on high chairs the thighs slope down and the hip
        capsules would cut into the seat unless the pelvis sits towards the front edge: bisect for the most
        backward sphere centre at which a conservative pose (highest seat of the band, feet near the chair) keeps
        the hip capsules within ``_HIP_PEN_CALIB`` of the seat surface.
        """
        base = dict(
            seat=seat_nominal + jitter, sphere_y=0.0, pelvis_pitch=0.0, torso_pitch=0.0,
            foot_dx=(0.5 * (_FOOT_DX[0] + _FOOT_DX[1]),) * 2, foot_y=(0.13, 0.13), foot_yaw=(0.0, 0.0),
        )

        def pen(x: float) -> float:
            return self._seat_penetration({**base, "sphere_x": x})

        lo, hi = _SPHERE_X_DEEP[0], _SPHERE_X_FRONT
        if pen(hi) > _HIP_PEN_CALIB:
            return None
        if pen(lo) > _HIP_PEN_CALIB:
            for _ in range(14):
                mid = 0.5 * (lo + hi)
                if pen(mid) > _HIP_PEN_CALIB:
                    lo = mid
                else:
                    hi = mid
            lo = hi
        if lo > _SPHERE_X_FRONT - 0.005:
            return None
        upper = min(max(_SPHERE_X_DEEP[1], lo + _SPHERE_X_MIN_WIDTH), _SPHERE_X_FRONT)
        return (float(lo), float(upper))


# ==============================================================================================================
# Generation (multiprocessing over chunks; every pose has its own RNG stream, so results do not depend on the
# worker count or the chunking)
# ==============================================================================================================

_CHUNK = 48
_WORKER: _PoseWorker | None = None


def _init_worker(mjm_path: str | None) -> None:
    global _WORKER
    _WORKER = _PoseWorker(mjm_path)


def _height_key(h: float) -> int:
    return int(round(h * 1e6))


def _pose_rng(seed: int, height: float, index: int) -> np.random.Generator:
    return np.random.default_rng([int(seed), GENERATOR_VERSION, _height_key(height), int(index)])


def _make_pose(w: _PoseWorker, seed: int, height: float, index: int, jitter: float, band, rejects: Counter):
    rng = _pose_rng(seed, height, index)
    for _ in range(MAX_ATTEMPTS):
        p = _sample_params(rng, height, jitter, band)
        reason, q, qs, extras = w.attempt(p, rng)
        if reason is None:
            return q, qs, p["seat"], extras
        rejects[reason] += 1
    return None


def _run_chunk(task):
    hi, height, start, stop, seed, jitter, band = task
    w = _WORKER
    assert w is not None
    n = stop - start
    nq = w.m.nq
    out = dict(
        seated=np.zeros((n, nq), np.float32),
        standing=np.zeros((n, nq), np.float32),
        seat=np.zeros(n, np.float32),
        head_seated=np.zeros(n, np.float32),
        head_standing=np.zeros(n, np.float32),
        seat_load=np.zeros(n, np.float32),
    )
    rejects: Counter = Counter()
    for k, i in enumerate(range(start, stop)):
        res = _make_pose(w, seed, height, i, jitter, band, rejects)
        if res is None:
            return hi, start, None, rejects
        q, qs, seat, ex = res
        out["seated"][k] = q
        out["standing"][k] = qs
        out["seat"][k] = seat
        out["head_seated"][k] = ex["head_seated"]
        out["head_standing"][k] = ex["head_standing"]
        out["seat_load"][k] = ex["seat_load"]
    return hi, start, out, rejects


def _infeasible(height: float, why: str) -> ValueError:
    lo, hi = FEASIBLE_SEAT_RANGE
    return ValueError(
        f"seat height {height:.4f} m: the robot cannot sit on it ({why}); feasible seat tops are "
        f"{lo:.2f}-{hi:.2f} m for this model (lane 0 = {LANE0_SEAT_TOP:.4f} m)"
    )


def check_seat_heights(seat_heights, jitter: float = SEAT_JITTER, mjm_path=None, worker: _PoseWorker | None = None):
    """ValueError (with the feasible range) for heights the robot cannot sit on; returns the sphere-x bands."""
    heights = [float(h) for h in seat_heights]
    if not heights:
        raise ValueError("seat_heights is empty")
    lo, hi = FEASIBLE_SEAT_RANGE
    for h in heights:
        if not (math.isfinite(h) and lo <= h - jitter and h + jitter <= hi):
            raise _infeasible(h, "outside the feasible range, jitter included")
    w = worker or _PoseWorker(mjm_path)
    bands = []
    for h in heights:
        band = w.calibrate(h, jitter)
        if band is None:
            raise _infeasible(h, "the thighs cannot clear the seat with the pelvis on it")
        # Pilot: a few candidates (own RNG stream, not part of the library) must yield a valid pose.
        rng = np.random.default_rng([7919, _height_key(h)])
        for _ in range(12):
            if w.attempt(_sample_params(rng, h, jitter, band), rng)[0] is None:
                break
        else:
            raise _infeasible(h, "no valid seated pose in the pilot draws")
        bands.append(band)
    return bands


def generate(
    seat_heights: list[float] | None = None,
    poses_per_lane: int = DEFAULT_POSES_PER_LANE,
    seed: int = DEFAULT_SEED,
    workers: int = 2,
    mjm_path: str | Path | None = None,
    progress: bool | None = None,
    seat_jitter: float = SEAT_JITTER,
) -> dict[str, Any]:
    """Generate ``poses_per_lane`` validated seated poses (+ paired standing references) per seat height.

    ``seat_heights`` are nominal seat tops (default: fitted lane 0 + the paper's offsets); each pose's seat is the
    nominal height + U(-seat_jitter, seat_jitter). Any height in ``FEASIBLE_SEAT_RANGE`` works (unseen chairs
    for evaluation: e.g. ``generate([0.31, 0.42], 64, seed=1, seat_jitter=0.0)``); others raise ValueError
    before any work. Deterministic: same arguments -> bitwise-identical arrays, whatever ``workers``.
    ``progress``: a bar of the poses done (None: only when stdout is a terminal, see `progress_bar`).

    Returns a dict of numpy arrays (``seated_qpos``, ``standing_qpos`` (P, nq) float32, ``lane`` (P,) int64,
    ``seat_height``, ``head_height_seated``, ``head_height_standing``, ``seat_load`` (P,) float32) and ``meta``.
    """
    t0 = time.time()
    heights = default_lane_heights() if seat_heights is None else [float(h) for h in seat_heights]
    poses_per_lane = int(poses_per_lane)
    if poses_per_lane < 1:
        raise ValueError("poses_per_lane must be >= 1")
    mjm = _load_model(mjm_path)
    worker = _PoseWorker(mjm_path)
    bands = check_seat_heights(heights, seat_jitter, worker=worker)
    tasks = [
        (hi, h, s, min(s + _CHUNK, poses_per_lane), int(seed), float(seat_jitter), bands[hi])
        for hi, h in enumerate(heights)
        for s in range(0, poses_per_lane, _CHUNK)
    ]
    P = poses_per_lane * len(heights)
    nq = mjm.nq
    arrays = dict(
        seated_qpos=np.zeros((P, nq), np.float32),
        standing_qpos=np.zeros((P, nq), np.float32),
        lane=np.repeat(np.arange(len(heights), dtype=np.int64), poses_per_lane),
        seat_height=np.zeros(P, np.float32),
        head_height_seated=np.zeros(P, np.float32),
        head_height_standing=np.zeros(P, np.float32),
        seat_load=np.zeros(P, np.float32),
    )
    rejects = [Counter() for _ in heights]
    bar = progress_bar(total=P, desc="pose library", unit="pose", show=progress, smoothing=0.05)

    def collect(res):
        hi, start, out, rej = res
        rejects[hi].update(rej)
        if out is None:
            raise _infeasible(heights[hi], f"a pose needed more than {MAX_ATTEMPTS} candidates")
        sl = slice(hi * poses_per_lane + start, hi * poses_per_lane + start + len(out["seat"]))
        arrays["seated_qpos"][sl] = out["seated"]
        arrays["standing_qpos"][sl] = out["standing"]
        arrays["seat_height"][sl] = out["seat"]
        arrays["head_height_seated"][sl] = out["head_seated"]
        arrays["head_height_standing"][sl] = out["head_standing"]
        arrays["seat_load"][sl] = out["seat_load"]
        bar.update(len(out["seat"]))

    workers = max(1, int(workers))
    try:
        if workers == 1:
            global _WORKER
            prev, _WORKER = _WORKER, worker
            try:
                for t in tasks:
                    collect(_run_chunk(t))
            finally:
                _WORKER = prev
        else:
            import multiprocessing as mp

            # fork where there is one (works from any caller, e.g. a REPL or pytest; the children only run
            # MuJoCo/mink/numpy, never torch or CUDA); spawn elsewhere.
            ctx = mp.get_context("fork" if "fork" in mp.get_all_start_methods() else "spawn")
            env_keep = {k: os.environ.get(k) for k in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")}
            os.environ.update({k: "1" for k in env_keep})
            try:
                init_args = (None if mjm_path is None else str(mjm_path),)
                with ctx.Pool(workers, initializer=_init_worker, initargs=init_args) as pool:
                    for res in pool.imap_unordered(_run_chunk, tasks):
                        collect(res)
            finally:
                for k, v in env_keep.items():
                    if v is None:
                        os.environ.pop(k, None)
                    else:
                        os.environ[k] = v
    finally:
        bar.close()

    rise = H_STAND - arrays["head_height_seated"].astype(np.float64)
    per_lane = []
    for hi, h in enumerate(heights):
        sl = slice(hi * poses_per_lane, (hi + 1) * poses_per_lane)
        r = rise[sl]
        acc = poses_per_lane
        rej = dict(sorted(rejects[hi].items()))
        per_lane.append(
            dict(
                lane=hi,
                seat_top_nominal=h,
                seat_top_range=[float(arrays["seat_height"][sl].min()), float(arrays["seat_height"][sl].max())],
                count=acc,
                attempts=acc + sum(rej.values()),
                rejections=rej,
                head_rise_min=float(r.min()),
                head_rise_max=float(r.max()),
                head_rise_mean=float(r.mean()),
                head_seated_mean=float(arrays["head_height_seated"][sl].mean()),
                head_standing_range=[
                    float(arrays["head_height_standing"][sl].min()),
                    float(arrays["head_height_standing"][sl].max()),
                ],
                seat_load_mean=float(arrays["seat_load"][sl].mean()),
                seat_load_min=float(arrays["seat_load"][sl].min()),
                sphere_x_band=list(bands[hi]),
            )
        )
    total_rej: Counter = Counter()
    for c in rejects:
        total_rej.update(c)
    meta = dict(
        format="sts_gym pose library",
        generator_version=GENERATOR_VERSION,
        seed=int(seed),
        seat_heights=heights,
        lane_heights=heights,
        lane0_fit=LANE0_SEAT_TOP,
        lane_offsets_paper=list(LANE_OFFSETS),
        seat_jitter=float(seat_jitter),
        poses_per_lane=poses_per_lane,
        counts_per_lane=[poses_per_lane] * len(heights),
        total=P,
        rejections=dict(sorted(total_rej.items())),
        lanes=per_lane,
        head_rise_range_per_lane=[[d["head_rise_min"], d["head_rise_max"]] for d in per_lane],
        h_stand=H_STAND,
        model_fingerprint=model_fingerprint(mjm),
        nq=int(mjm.nq),
        joint_names=[mjm.joint(i).name for i in range(mjm.njnt)],
        qpos_layout="free joint (pos xyz, quat wxyz) + 29 hinges in joint_names order",
        checks=dict(
            max_penetration_m=MAX_PENETRATION,
            ik_tol=IK_TOL,
            min_foot_geoms_in_contact=MIN_FOOT_GEOMS,
            foot_flat_deg=2.0,
            settle_s=SETTLE_TIME,
            settle_max_pelvis_shift_m=SETTLE_MAX_PELVIS_SHIFT,
            settle_max_head_drop_m=SETTLE_MAX_HEAD_DROP,
            settle_min_seat_load=SETTLE_MIN_SEAT_LOAD,
        ),
        workers=workers,
        generation_wall_s=round(time.time() - t0, 1),
    )
    return dict(arrays, meta=meta)


def save_library(lib: dict[str, Any], path: str | Path) -> Path:
    """Write a generate() result as a compressed npz (arrays + a JSON ``meta`` entry), atomically: a failed or
    killed write leaves the old file and no temporary one."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {k: v for k, v in lib.items() if k != "meta"}
    arrays["lane"] = np.asarray(arrays["lane"]).astype(np.int16)
    with atomic_write(path) as f:
        np.savez_compressed(f, meta=np.array(json.dumps(lib["meta"])), **arrays)
    return path


# ==============================================================================================================
# Loading + device sampling
# ==============================================================================================================

_REQUIRED = ("seated_qpos", "standing_qpos", "lane", "seat_height", "head_height_seated", "meta")
_PER_POSE_FIELDS = ("lane", "seat_height", "head_height_seated", "head_height_standing", "seat_load")
_FINITE_FIELDS = ("seated_qpos", "standing_qpos", "seat_height", "head_height_seated", "head_height_standing")
# What a loaded library may hold: the generator's seat tops (float32 round-off allowed), heads above the floor
# and below twice the standing height.
_PLAUSIBLE_SEAT = (FEASIBLE_SEAT_RANGE[0] - 1e-5, FEASIBLE_SEAT_RANGE[1] + 1e-5)
_PLAUSIBLE_HEAD = (0.0, 2.0 * H_STAND)


def read_library_file(path: str | Path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """The arrays and the JSON meta of a pose-library file, with its lane heights checked (values and shapes of
    the arrays are `PoseLibrary.load`'s to check); PoseLibraryError if it is missing, unreadable or not one."""
    path = Path(path)
    if not path.is_file():
        raise PoseLibraryError(f"pose library not found: {path}; {_REGEN_HINT}")
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = [k for k in _REQUIRED if k not in z.files]
            if missing:
                raise PoseLibraryError(f"pose library {path} is corrupt (missing {missing}); {_REGEN_HINT}")
            arrays = {k: z[k] for k in z.files}
        meta = json.loads(str(arrays.pop("meta")))
    except PoseLibraryError:
        raise
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, json.JSONDecodeError, KeyError) as e:
        raise PoseLibraryError(f"pose library {path} is corrupt or unreadable ({e}); {_REGEN_HINT}") from e
    if not isinstance(meta, dict) or meta.get("format") != "sts_gym pose library":
        raise PoseLibraryError(f"{path} is not an sts_gym pose library; {_REGEN_HINT}")
    problem = _lane_heights_problem(meta.get("lane_heights"))
    if problem:
        raise PoseLibraryError(f"pose library {path} is corrupt: {problem}; {_REGEN_HINT}")
    return arrays, meta


def _outside(values: np.ndarray, plausible: tuple[float, float]) -> np.ndarray:
    return np.flatnonzero((values < plausible[0]) | (values > plausible[1]))


def _lane_heights_problem(lane_heights: Any) -> str | None:
    """What is wrong with the meta's nominal seat top per lane, or None."""
    if not isinstance(lane_heights, list) or not lane_heights:
        return f"meta lane_heights is {lane_heights!r}, expected a list of seat tops (m), one per lane"
    if not all(isinstance(h, (int, float)) and not isinstance(h, bool) and math.isfinite(h) for h in lane_heights):
        return f"meta lane_heights {lane_heights} are not all finite numbers"
    out = _outside(np.asarray(lane_heights, dtype=np.float64), _PLAUSIBLE_SEAT)
    if out.size:
        return (f"meta lane_heights {[lane_heights[i] for i in out]} lie outside the plausible seat tops "
                f"{FEASIBLE_SEAT_RANGE[0]:.2f}-{FEASIBLE_SEAT_RANGE[1]:.2f} m")
    return None


def _arrays_problem(arrays: dict[str, np.ndarray], num_lanes: int, nq: int) -> str | None:
    """What is wrong with the shapes and values of a library's arrays (for a model with ``nq``), or None."""
    for name, a in arrays.items():
        if not np.issubdtype(a.dtype, np.number):
            return f"{name} has dtype {a.dtype}, expected numbers"
    seated = arrays["seated_qpos"]
    if seated.ndim != 2 or seated.shape[0] == 0 or seated.shape[1] != nq:
        return f"seated_qpos has shape {seated.shape}, expected (poses, {nq}) with at least one pose"
    num_poses = seated.shape[0]
    expected = {"standing_qpos": (num_poses, nq), **{name: (num_poses,) for name in _PER_POSE_FIELDS}}
    for name, shape in expected.items():
        if name in arrays and arrays[name].shape != shape:
            return f"{name} has shape {arrays[name].shape}, expected {shape} (one row per pose of seated_qpos)"
    lane = arrays["lane"]
    if not np.issubdtype(lane.dtype, np.integer):
        return f"lane has dtype {lane.dtype}, expected integer lane ids"
    if lane.min() < 0 or lane.max() >= num_lanes:
        return (f"lane ids span {lane.min()}..{lane.max()}, outside 0..{num_lanes - 1} (meta lane_heights has "
                f"{num_lanes} lanes)")
    empty = np.flatnonzero(np.bincount(lane, minlength=num_lanes) == 0)
    if empty.size:
        return f"lanes {empty.tolist()} have no poses"
    for name in _FINITE_FIELDS:
        if name in arrays:
            bad = np.flatnonzero(~np.isfinite(arrays[name]).reshape(num_poses, -1).all(axis=1))
            if bad.size:
                return f"{name} holds NaN/inf in {bad.size} of {num_poses} poses (the first: pose {bad[0]})"
    plausible = {"seat_height": _PLAUSIBLE_SEAT, "head_height_seated": _PLAUSIBLE_HEAD,
                 "head_height_standing": _PLAUSIBLE_HEAD}
    for name, (lo, hi) in plausible.items():
        if name in arrays:
            out = _outside(arrays[name], (lo, hi))
            if out.size:
                return (f"{name} {arrays[name][out[0]]:.3f} m of pose {out[0]} ({out.size} poses in all) lies "
                        f"outside the plausible {max(lo, 0.0):.2f}-{hi:.2f} m")
    return None


class PoseLibrary:
    """The pose library on a torch device.

    Attributes: ``seated_qpos`` / ``standing_qpos`` (P, nq) float32 (row i of standing is the reference paired
    with seated pose i), ``lane`` (P,) long, ``seat_height`` (P,) seat top (m), ``head_height_seated`` (P,) h0,
    ``head_height_standing`` (P,), ``lane_heights`` (nominal seat top per lane), ``meta`` (dict),
    ``lane_offsets`` / ``lane_counts`` (L,) long (poses are stored grouped by lane).
    """

    def __init__(
        self,
        seated_qpos: torch.Tensor,
        standing_qpos: torch.Tensor,
        lane: torch.Tensor,
        seat_height: torch.Tensor,
        head_height_seated: torch.Tensor,
        head_height_standing: torch.Tensor,
        lane_heights: list[float],
        meta: dict,
    ):
        self.seated_qpos = seated_qpos
        self.standing_qpos = standing_qpos
        self.lane = lane
        self.seat_height = seat_height
        self.head_height_seated = head_height_seated
        self.head_height_standing = head_height_standing
        self.lane_heights = list(lane_heights)
        self.meta = meta
        num_lanes = len(self.lane_heights)
        counts = torch.bincount(lane, minlength=num_lanes)
        self.lane_counts = counts.to(torch.long)
        self.lane_offsets = (torch.cumsum(counts, 0) - counts).to(torch.long)

    @property
    def device(self) -> torch.device:
        return self.seated_qpos.device

    @property
    def num_lanes(self) -> int:
        return len(self.lane_heights)

    def __len__(self) -> int:
        return int(self.seated_qpos.shape[0])

    def __repr__(self) -> str:
        return (
            f"PoseLibrary({len(self)} poses, {self.num_lanes} lanes "
            f"{[round(h, 4) for h in self.lane_heights]}, device={self.device})"
        )

    @classmethod
    def from_arrays(cls, arrays: dict[str, Any], device: str | torch.device = "cpu") -> PoseLibrary:
        meta = arrays["meta"]
        lane = np.asarray(arrays["lane"]).astype(np.int64)
        order = np.argsort(lane, kind="stable")  # group by lane (generate() already does)

        def t(x, dtype=torch.float32):
            return torch.as_tensor(np.ascontiguousarray(np.asarray(x)[order]), dtype=dtype, device=device)

        hs = arrays.get("head_height_standing")
        if hs is None:
            hs = np.full(lane.shape, np.nan, np.float32)
        return cls(
            seated_qpos=t(arrays["seated_qpos"]),
            standing_qpos=t(arrays["standing_qpos"]),
            lane=t(lane, torch.long),
            seat_height=t(arrays["seat_height"]),
            head_height_seated=t(arrays["head_height_seated"]),
            head_height_standing=t(hs),
            lane_heights=meta["lane_heights"],
            meta=meta,
        )

    @classmethod
    def load(cls, path: str | Path, mjm: mujoco.MjModel, device: str | torch.device = "cpu") -> PoseLibrary:
        """Load and validate a library file against the robot model ``mjm`` (PoseLibraryError if unusable)."""
        path = Path(path)
        arrays, meta = read_library_file(path)
        version = meta.get("generator_version")
        if version != GENERATOR_VERSION:
            raise PoseLibraryError(
                f"pose library {path} is stale: made by generator version {version}, this code is version "
                f"{GENERATOR_VERSION}; {_REGEN_HINT}"
            )
        fp = model_fingerprint(mjm)
        if meta.get("nq") != mjm.nq or meta.get("model_fingerprint") != fp:
            raise PoseLibraryError(
                f"pose library {path} was made for another robot model (fingerprint {meta.get('model_fingerprint')}, "
                f"nq {meta.get('nq')}; this model: {fp}, nq {mjm.nq}); {_REGEN_HINT}"
            )
        problem = _arrays_problem(arrays, len(meta["lane_heights"]), mjm.nq)
        if problem:
            raise PoseLibraryError(f"pose library {path} is corrupt: {problem}; {_REGEN_HINT}")
        return cls.from_arrays({**arrays, "meta": meta}, device=device)

    def to(self, device: str | torch.device) -> PoseLibrary:
        def mv(x: torch.Tensor) -> torch.Tensor:
            return x.to(device)

        return PoseLibrary(
            mv(self.seated_qpos),
            mv(self.standing_qpos),
            mv(self.lane),
            mv(self.seat_height),
            mv(self.head_height_seated),
            mv(self.head_height_standing),
            self.lane_heights,
            self.meta,
        )

    def sample(self, lanes: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        """(N,) long lane per env -> (N,) pose indices, each uniform over that lane's poses (on device, no sync).

        ``lanes`` must lie in [0, num_lanes) (not checked: a check would sync). ``generator``, if given, must live
        on the library's device.
        """
        lanes = lanes.to(device=self.device, dtype=torch.long)
        counts = self.lane_counts[lanes]
        u = torch.rand(lanes.shape, device=self.device, generator=generator)
        k = torch.minimum((u * counts).long(), counts - 1)
        return self.lane_offsets[lanes] + k
