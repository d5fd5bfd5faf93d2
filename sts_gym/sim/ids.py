"""Name -> index look-ups in an `MjModel` (bodies, sites, geoms, sensors, joints); KeyError for a missing name."""

from __future__ import annotations

import mujoco
import numpy as np


def _name2id(mjm: mujoco.MjModel, obj: mujoco.mjtObj, kind: str, name: str) -> int:
    i = mujoco.mj_name2id(mjm, obj, name)
    if i < 0:
        raise KeyError(f"{kind} {name!r} not in the model")
    return i


def body_id(mjm: mujoco.MjModel, name: str) -> int:
    return _name2id(mjm, mujoco.mjtObj.mjOBJ_BODY, "body", name)


def site_id(mjm: mujoco.MjModel, name: str) -> int:
    return _name2id(mjm, mujoco.mjtObj.mjOBJ_SITE, "site", name)


def geom_id(mjm: mujoco.MjModel, name: str) -> int:
    return _name2id(mjm, mujoco.mjtObj.mjOBJ_GEOM, "geom", name)


def sensor_slice(mjm: mujoco.MjModel, name: str) -> slice:
    """The sensor's columns of `sensordata`."""
    i = _name2id(mjm, mujoco.mjtObj.mjOBJ_SENSOR, "sensor", name)
    adr, dim = int(mjm.sensor_adr[i]), int(mjm.sensor_dim[i])
    return slice(adr, adr + dim)


def joint_qpos_adr(mjm: mujoco.MjModel, names: list[str]) -> np.ndarray:
    """Each joint's first column of `qpos`."""
    return np.array([mjm.jnt_qposadr[_name2id(mjm, mujoco.mjtObj.mjOBJ_JOINT, "joint", n)] for n in names])


def joint_dof_adr(mjm: mujoco.MjModel, names: list[str]) -> np.ndarray:
    """Each joint's first column of `qvel`."""
    return np.array([mjm.jnt_dofadr[_name2id(mjm, mujoco.mjtObj.mjOBJ_JOINT, "joint", n)] for n in names])
