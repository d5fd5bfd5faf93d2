"""The simulator interface the env layer and the evaluator are written against, and its options.

A simulator holds `nworld` copies of one `MjModel` on one torch device. Attributes named like MuJoCo's `MjData`
fields are torch tensors with a leading world axis (float32 unless said); writing into the state ones (qpos, qvel,
ctrl, qacc_warmstart, qfrc_applied, xfrc_applied, time) changes the simulation, the derived ones are recomputed by
`step` / `forward` / `kinematics`. Backends: `sts_gym.sim.warp.BatchedSim` (MuJoCo Warp) and
`sts_gym.sim.mujoco_c.MujocoCSim` (MuJoCo's C simulator); `sts_gym.sim.factory.make_sim` builds either.
"""

from __future__ import annotations

from contextlib import AbstractContextManager
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import mujoco
import torch
from torch import Tensor

from sts_gym.sim.overflow import Overflow

# The mode of the CUDA stream capture an env step is recorded in (torch.cuda.graph's `capture_error_mode`); a
# simulator joining it (`join_capture`) declares the same one to its own capture machinery.
STEP_CAPTURE_MODE = "thread_local"


@dataclass
class SimOptions:
    nconmax: int = 48  # contacts per world (the pool holds nconmax * nworld)
    njmax: int = 192  # constraint rows per world
    substeps: int = 10  # physics steps per `step()` (one control step)
    use_cuda_graph: bool = True  # Warp on CUDA: the control step as one captured graph
    batched_model_fields: tuple[str, ...] = ("geom_pos",)  # model fields with one value per world


@runtime_checkable
class SimState(Protocol):
    """What a simulator holds: the model, the options and the torch views of every world's state."""

    mjm: mujoco.MjModel  # the host model the worlds were built from
    nworld: int  # number of worlds
    opt: SimOptions  # the options it was built with
    torch_device: torch.device  # where every tensor below lives
    # state (written by the env, kept by the simulator)
    qpos: Tensor  # (nworld, nq) generalised positions
    qvel: Tensor  # (nworld, nv) generalised velocities
    ctrl: Tensor  # (nworld, nu) actuator inputs (position targets for the G1's position actuators)
    qacc: Tensor  # (nworld, nv) accelerations of the last physics step
    qacc_warmstart: Tensor  # (nworld, nv) the solver's warm start for the next physics step
    qfrc_applied: Tensor  # (nworld, nv) applied generalised forces
    xfrc_applied: Tensor  # (nworld, nbody, 6) applied force, torque in the world frame at each body's COM
    time: Tensor  # (nworld,) simulated time
    # derived (recomputed by step / forward / kinematics)
    xpos: Tensor  # (nworld, nbody, 3) body frame positions
    xquat: Tensor  # (nworld, nbody, 4) body frame orientations (w, x, y, z)
    xipos: Tensor  # (nworld, nbody, 3) body COM positions
    site_xpos: Tensor  # (nworld, nsite, 3) site positions
    site_xmat: Tensor  # (nworld, nsite, 3, 3) site orientations
    geom_xpos: Tensor  # (nworld, ngeom, 3) geom positions
    subtree_com: Tensor  # (nworld, nbody, 3) COM of each body's subtree
    cvel: Tensor  # (nworld, nbody, 6) COM-based velocities (rotation, translation)
    sensordata: Tensor  # (nworld, nsensordata) sensor outputs (`ids.sensor_slice` finds a sensor's columns)
    actuator_force: Tensor  # (nworld, nu) actuator forces (joint torques), after saturation
    # contacts: one pool for all worlds; entry i is live iff i < nacon[0] and belongs to world contact_worldid[i]
    nacon: Tensor  # (1,) int32 live contacts in the pool
    nefc: Tensor  # (nworld,) int32 constraint rows per world
    contact_geom: Tensor  # (nworld * nconmax, 2) int32 the geom pair of each contact
    contact_worldid: Tensor  # (nworld * nconmax,) int32 the world of each contact
    contact_dist: Tensor  # (nworld * nconmax,) signed distance of each contact (negative: penetration)
    overflow: Tensor  # (nworld,) int32 `Overflow` flags each world raised since construction
    supports_step_capture: bool  # whether `join_capture` works (MuJoCo Warp on CUDA)
    model_fields: dict[str, Tensor]  # the batched model fields (SimOptions.batched_model_fields), (nworld, ...)


@runtime_checkable
class Simulator(SimState, Protocol):
    """A batched simulator: `SimState` and the calls that advance, reset, edit and check it."""

    def step(self) -> None:
        """Advance every world by one control step (`opt.substeps` physics steps)."""

    def forward(self) -> None:
        """Recompute derived quantities (kinematics, contacts, sensors) from qpos/qvel/ctrl in every world."""

    def join_capture(self) -> AbstractContextManager[None]:
        """Inside `torch.cuda.graph` (opened in `STEP_CAPTURE_MODE`): a block whose simulator calls are recorded into
        torch's capture (an env step captured whole, `StepGraph`); raises on a backend that cannot."""

    def kinematics(self) -> None:
        """Recompute positions only (bodies, sites, geoms, subtree COMs) from qpos in every world; cheap."""

    def reset_worlds(self, mask: Tensor, qpos: Tensor, qvel: Tensor | None = None) -> None:
        """Set qpos/qvel ((nworld, nq)/(nworld, nv); None: zero) of the worlds where `mask` is True, clearing
        their applied forces, accelerations, warm start and time; no host sync."""

    def set_static_geom_pos(self, geom_id: int, pos: Tensor) -> None:
        """Move a geom of the world body to `pos` ((nworld, 3)), one position per world."""

    def count_contacts(self, pair_mask: Tensor) -> Tensor:
        """(nworld,) number of live contacts whose geom pair is True in `pair_mask` ((ngeom, ngeom)); no sync."""

    def buffer_usage(self) -> dict[str, int]:
        """Peak usage since construction (one host sync): max_contacts_total, contact_capacity_total,
        max_constraints_per_world, constraint_capacity_per_world, overflow_bits (`Overflow` as an int)."""

    def overflow_bits_seen(self) -> Overflow:
        """Every `Overflow` flag raised in any world since construction (one host sync)."""

    def check_overflow(self) -> None:
        """Raise `ContactBufferOverflow`, with the numbers to raise, if any `Overflow` flag was raised."""

    def close(self) -> None:
        """Release threads or other resources; the simulator is not used afterwards."""
