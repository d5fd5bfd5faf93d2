"""One process's pose worker: whole-body IK (mink) for a candidate's targets, and its MuJoCo (C) validation.

Every stored pose is checked before it is kept: penetration, contacts, self-collision, joint ranges and, for
seated poses, a 0.5 s settle under the PD hold; every check runs on the pose as it will be stored.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from sts_gym.robots.self_collision import robot_self_collides
from sts_gym.tasks.g1_sts.poses.library import load_model
from sts_gym.tasks.g1_sts.poses.randomise import (
    FOOT_DX,
    SPHERE_X_DEEP,
    SPHERE_X_FRONT,
    SPHERE_X_MIN_WIDTH,
    sample_arms,
)

__all__ = [
    "IK_TOL",
    "MAX_PENETRATION",
    "MIN_FOOT_GEOMS",
    "REJECT_REASONS",
    "SETTLE_MAX_HEAD_DROP",
    "SETTLE_MAX_PELVIS_SHIFT",
    "SETTLE_MIN_SEAT_LOAD",
    "SETTLE_TIME",
    "PoseWorker",
]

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

_HIP_PEN_CALIB = 0.0015  # hip-capsule/seat penetration allowed at the calibration pose (< MAX_PENETRATION)
_ARM_TRIES = 20  # arm draws per candidate before it is rejected as arms_in_collision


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


# ==============================================================================================================
# Worker: IK + MuJoCo validation (one per process)
# ==============================================================================================================


class PoseWorker:
    """Holds the models, MuJoCo data and mink tasks of one process."""

    def __init__(self, mjm_path: str | Path | None = None):
        import mink  # local: mink is loaded only where a worker is built

        self.mink = mink
        self.m = load_model(mjm_path)
        m = self.m
        # The seat is a world-body geom moved through geom_pos. MuJoCo's midphase uses a BVH of each body's
        # geoms built at compile time, which does not see that move (contacts with a raised seat are missed),
        # so the midphase is off in our copies (the model is small: the broadphase alone is cheap).
        m.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_MIDPHASE
        self.d = mujoco.MjData(m)
        # The static checks see robot-robot contacts through the model's own collision bits, <exclude>s and
        # parent-child filter, on their own data. The model file must let the robot collide with itself: MuJoCo
        # filters body pairs by bits compiled into body_contype / body_conaffinity, which editing geom_contype
        # after compiling does not change.
        if not robot_self_collides(m):
            raise ValueError(
                f"{mjm_path or 'the G1 scene'}: the robot's geoms do not collide with each other, so the "
                "pose checks could not see self-collision; set the collision bits in the model file"
            )
        self.ms, self.ds = m, mujoco.MjData(m)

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
        self.foot_geoms = [{g for g in range(m.ngeom) if names[g].startswith(f"{s}_foot")} for s in ("left", "right")]
        # Geoms allowed to touch the seat: pelvis sphere, hip and thigh capsules (sitting on them).
        self.seat_ok = {
            g
            for g in range(m.ngeom)
            if names[g] == "pelvis_collision" or "hip_collision" in names[g] or "thigh_collision" in names[g]
        }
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
        """Contacts of pose q, robot-robot ones included: a list of (geom1, geom2, dist)."""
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
            q[self.arm_q] = np.clip(sample_arms(arms_rng), self.jnt_lo[self.arm_q - 7], self.jnt_hi[self.arm_q - 7])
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

        Deep (``SPHERE_X_DEEP``) where the thighs clear the seat; on high chairs the thighs slope down and the hip
        capsules would cut into the seat unless the pelvis sits towards the front edge: bisect for the most
        backward sphere centre at which a conservative pose (highest seat of the band, feet near the chair) keeps
        the hip capsules within ``_HIP_PEN_CALIB`` of the seat surface.
        """
        base = dict(
            seat=seat_nominal + jitter,
            sphere_y=0.0,
            pelvis_pitch=0.0,
            torso_pitch=0.0,
            foot_dx=(0.5 * (FOOT_DX[0] + FOOT_DX[1]),) * 2,
            foot_y=(0.13, 0.13),
            foot_yaw=(0.0, 0.0),
        )

        def pen(x: float) -> float:
            return self._seat_penetration({**base, "sphere_x": x})

        lo, hi = SPHERE_X_DEEP[0], SPHERE_X_FRONT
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
        if lo > SPHERE_X_FRONT - 0.005:
            return None
        upper = min(max(SPHERE_X_DEEP[1], lo + SPHERE_X_MIN_WIDTH), SPHERE_X_FRONT)
        return (float(lo), float(upper))
