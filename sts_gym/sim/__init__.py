"""The simulator room: the `Simulator` interface, its backends and the factory that picks one.

    interface.py  SimOptions, the `Simulator` protocol (the torch state views and the calls the env layer and the
                  evaluator use)
    factory.py    make_sim(backend, model, num_envs, device, options) and BACKENDS
    warp.py       BatchedSim: MuJoCo Warp (torch views over Warp arrays, CUDA-graph control step)
    mujoco_c.py   MujocoCSim: MuJoCo's C simulator on CPU threads behind the same interface
    base.py       SimBase: what both share (masked resets, per-world fields, contact counts, the overflow check)
    overflow.py   Overflow (one meaning of the overflow bits in every backend), ContactBufferOverflow
    ids.py        name -> id helpers (body_id, site_id, geom_id, sensor_slice, joint_qpos_adr, joint_dof_adr)

Importing this package does not import Warp; `make_sim("warp", ...)` does.
"""

import sts_gym.utils.quiet_mujoco  # noqa: F401  (no MUJOCO_LOG.TXT in the working folder)
from sts_gym.sim.factory import BACKENDS, check_backend, make_sim
from sts_gym.sim.ids import body_id, geom_id, joint_dof_adr, joint_qpos_adr, sensor_slice, site_id
from sts_gym.sim.interface import SimOptions, SimState, Simulator
from sts_gym.sim.overflow import ContactBufferOverflow, Overflow

__all__ = [
    "BACKENDS",
    "ContactBufferOverflow",
    "Overflow",
    "SimOptions",
    "SimState",
    "Simulator",
    "body_id",
    "check_backend",
    "geom_id",
    "joint_dof_adr",
    "joint_qpos_adr",
    "make_sim",
    "sensor_slice",
    "site_id",
]
