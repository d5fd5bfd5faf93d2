"""How much steady torque the PD delta law can hold, against what holding a pose needs.

Under u = q + clip(a, +-1) * s * beta, the position actuator's steady torque kp (u - q) is at most kp * s * beta:
a joint whose pose needs more than that sags, whatever the policy does.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import mujoco
import numpy as np


def action_scales(
    action_scale: Sequence[float], by_joint: Mapping[str, float], joint_names: Sequence[str]
) -> list[float]:
    """(nu,) `action_scale` with `by_joint`'s entries ({joint name: rad per unit action}) in place of those joints'.

    Raises ValueError naming an unknown joint (and the known ones) or a scale that is not a positive number."""
    if not isinstance(by_joint, Mapping):
        raise ValueError(f"must be a dict {{joint name: rad per unit action}}, got {by_joint!r}")
    names = list(joint_names)
    unknown = [j for j in by_joint if j not in names]
    if unknown:
        raise ValueError(f"names no actuated joint: {', '.join(map(repr, unknown))}; known: {', '.join(names)}")
    out = [float(v) for v in action_scale]
    for joint, value in by_joint.items():
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
            raise ValueError(
                f"gives {joint} {value!r}: an action scale must be a positive number (rad per unit action)"
            )
        out[names.index(joint)] = float(value)
    return out


def steady_authority(kp: np.ndarray, action_scale: np.ndarray, beta: float) -> np.ndarray:
    """(nu,) the largest steady torque (N m) each joint can hold: kp * s * beta."""
    return np.asarray(kp, dtype=float) * np.asarray(action_scale, dtype=float) * float(beta)


def holding_torques(
    mjm: mujoco.MjModel,
    qpos_refs: np.ndarray,
    hold_s: float = 1.0,
    stiff_kp: float = 2000.0,
    stiff_kv: float = 100.0,
    timestep: float = 0.002,
) -> np.ndarray:
    """(n_refs, nu) the median |actuator torque| over the last half of `hold_s` seconds of holding each pose.

    Each reference (a full qpos, free base included) is held by stiff position servos aimed at it, in MuJoCo's
    C simulator with the floor and the robot's contacts, so the torques are what standing there needs (gravity,
    contact forces), not what any particular gain would deliver. The caller's model is not changed.

    The hold runs at its own `timestep` (the paper's 2 ms), not the task's: a static load does not depend on the
    step that trains the policy, and at 4 ms these servos gave an ankle 2.34x its load under doubled gravity.
    """
    m = _copy_with_stiff_servos(mjm, stiff_kp, stiff_kv)
    m.opt.timestep = timestep
    d = mujoco.MjData(m)
    joints = m.actuator_trnid[:, 0]
    qadr = m.jnt_qposadr[joints]
    steps = max(int(round(hold_s / m.opt.timestep)), 2)
    out = np.zeros((len(qpos_refs), m.nu))
    for i, q in enumerate(np.asarray(qpos_refs, dtype=float)):
        mujoco.mj_resetData(m, d)
        d.qpos[:] = q
        d.ctrl[:] = q[qadr]
        mujoco.mj_forward(m, d)
        samples = []
        for t in range(steps):
            mujoco.mj_step(m, d)
            if t >= steps // 2:
                samples.append(np.abs(d.actuator_force.copy()))
        out[i] = np.median(samples, axis=0)
    return out


def _copy_with_stiff_servos(mjm: mujoco.MjModel, kp: float, kv: float) -> mujoco.MjModel:
    m = mjm.__copy__()
    m.actuator_gainprm[:, 0] = kp
    m.actuator_biasprm[:, 1] = -kp
    m.actuator_biasprm[:, 2] = -kv
    m.actuator_forcelimited[:] = 0  # measure the need, not the motor's limit
    return m
