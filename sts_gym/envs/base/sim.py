"""The batched simulator: one MuJoCo model, `nworld` worlds on one device, torch views of the state.

Knows nothing about robots or rewards. The control step (`substeps` x `mujoco_warp.step`) is one captured CUDA
graph on CUDA; on Warp's CPU device the same code runs eagerly.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
import torch
import warp as wp

wp.config.quiet = True
wp.config.log_level = wp.LOG_WARNING

import mujoco_warp as mjw  # noqa: E402  (after Warp's logging is set)


# Overflow bits that mean a buffer ran full (contacts or constraints were dropped). ITERATIONS and
# LS_ITERATIONS only say the solver stopped at its iteration limit, which is expected with few iterations.
BUFFER_OVERFLOW = mjw.OverflowType.ALL & ~(mjw.OverflowType.ITERATIONS | mjw.OverflowType.LS_ITERATIONS)
_NUM_OVERFLOW_BITS = int(mjw.OverflowType.ALL).bit_length()


class ContactBufferOverflow(RuntimeError):
    """The contact or constraint buffers were too small for the scene; the message says what to raise."""


@dataclass
class SimOptions:
    nconmax: int = 48  # contacts per world (the pool holds nconmax * nworld)
    njmax: int = 192  # constraint rows per world
    substeps: int = 10
    use_cuda_graph: bool = True
    batched_model_fields: tuple[str, ...] = ("geom_pos",)


def warp_device(device: str) -> str:
    """torch device string -> Warp device string ("cuda" -> "cuda:0")."""
    dev = torch.device(device)
    if dev.type == "cuda":
        return f"cuda:{dev.index or 0}"
    if dev.type == "cpu":
        return "cpu"
    raise ValueError(f"unsupported device {device!r}: use 'cpu' or 'cuda[:N]'")


class WorldFieldsMixin:
    """Per-world helpers shared by the simulators (BatchedSim, MujocoCSim), written against their torch views."""

    def reset_worlds(self, mask: torch.Tensor, qpos: torch.Tensor, qvel: torch.Tensor | None = None) -> None:
        """Set the state of the worlds where `mask` is True; no host sync.

        `qpos`/`qvel` are (nworld, nq)/(nworld, nv) full-size tensors whose masked rows are used. Clears the
        applied forces, accelerations and solver warm start of those worlds, so nothing leaks from the last episode.
        """
        m = mask.view(-1, 1)
        self.qpos.copy_(torch.where(m, qpos, self.qpos))
        self.qvel.copy_(torch.where(m, 0.0 if qvel is None else qvel, self.qvel))
        self.qacc_warmstart.masked_fill_(m, 0.0)
        self.qacc.masked_fill_(m, 0.0)
        self.qfrc_applied.masked_fill_(m, 0.0)
        self.xfrc_applied.masked_fill_(m.view(-1, 1, 1), 0.0)
        self.time.masked_fill_(mask, 0.0)

    def buffer_usage(self) -> dict[str, int]:
        """Peak contact/constraint usage since construction, and the overflow bits seen (one host sync)."""
        return {
            "max_contacts_total": int(self.max_nacon),
            "contact_capacity_total": self.naconmax,
            "max_constraints_per_world": int(self.max_nefc),
            "constraint_capacity_per_world": self.opt.njmax,
            "overflow_bits": self.overflow_bits_seen(),
        }

    def set_static_geom_pos(self, geom_id: int, pos: torch.Tensor) -> None:
        """Move a geom of the world body per world (pos: (nworld, 3)).

        mujoco_warp computes the pose of geoms attached to the world body once, in make_data, so the batched
        model field and the cached world position are written together.
        """
        if "geom_pos" not in self.model_fields:
            raise RuntimeError("geom_pos is not a batched model field: add it to SimOptions.batched_model_fields")
        if self.mjm.geom_bodyid[geom_id] != 0:
            raise ValueError(f"geom {geom_id} is not attached to the world body")
        self.model_fields["geom_pos"][:, geom_id] = pos
        self.geom_xpos[:, geom_id] = pos

    def count_contacts(self, pair_mask: torch.Tensor) -> torch.Tensor:
        """Per-world number of live contacts whose geom pair is True in `pair_mask` (ngeom, ngeom); no sync."""
        g = self.contact_geom.long()
        live = (self._contact_index < self.nacon[0]) & pair_mask[g[:, 0], g[:, 1]]
        counts = torch.zeros(self.nworld, device=self.torch_device)
        world = self.contact_worldid.long().clamp(0, self.nworld - 1)
        return counts.index_add_(0, world, live.float())


class BatchedSim(WorldFieldsMixin):
    """`nworld` copies of an `MjModel` stepped together with mujoco_warp.

    Attributes named like MuJoCo's (qpos, qvel, ctrl, xfrc_applied, xpos, xquat, site_xpos, sensordata, ...) are
    zero-copy torch views of the Warp arrays: writing into them changes the simulation state.
    """

    def __init__(self, mjm: mujoco.MjModel, nworld: int, device: str, options: SimOptions | None = None):
        if nworld < 1:
            raise ValueError(f"nworld must be >= 1, got {nworld}")
        self.mjm = mjm
        self.nworld = nworld
        self.opt = options or SimOptions()
        self.torch_device = torch.device(device)
        self.wp_device = warp_device(device)
        self.is_cuda = self.torch_device.type == "cuda"
        with wp.ScopedDevice(self.wp_device):
            self.model = mjw.put_model(mjm, batch_sizes={f: nworld for f in self.opt.batched_model_fields})
            self.data = mjw.make_data(mjm, nworld=nworld, nconmax=self.opt.nconmax, njmax=self.opt.njmax)
            # Overflows are still flagged per world; `check_overflow` reports them once, with the numbers, instead
            # of a device printf at every substep.
            self.model.opt.warn_overflow = 0
            # The model's default state in every world (qpos0, zero velocity), with derived quantities.
            mjw.reset_data(self.model, self.data)
            mjw.forward(self.model, self.data)
        self._bind_views()
        self._graph = None
        self.naconmax = int(self.data.naconmax)
        # Overflow bookkeeping stays on the device; `check_overflow` reads it (one sync) when asked.
        self.max_nacon = torch.zeros((), dtype=torch.int32, device=self.torch_device)
        self.max_nefc = torch.zeros((), dtype=torch.int32, device=self.torch_device)
        self.overflow_seen = torch.zeros(_NUM_OVERFLOW_BITS, dtype=torch.bool, device=self.torch_device)
        self._bit_shifts = torch.arange(_NUM_OVERFLOW_BITS, dtype=torch.int32, device=self.torch_device)

    def _bind_views(self) -> None:
        t = wp.to_torch
        d, m = self.data, self.model
        self.qpos, self.qvel, self.ctrl = t(d.qpos), t(d.qvel), t(d.ctrl)
        self.qacc, self.qacc_warmstart, self.qfrc_applied = t(d.qacc), t(d.qacc_warmstart), t(d.qfrc_applied)
        self.xfrc_applied = t(d.xfrc_applied)  # (nworld, nbody, 6): force, torque in world frame at the COM
        self.xpos, self.xquat, self.xipos = t(d.xpos), t(d.xquat), t(d.xipos)
        self.site_xpos, self.site_xmat = t(d.site_xpos), t(d.site_xmat)
        self.geom_xpos = t(d.geom_xpos)
        self.subtree_com = t(d.subtree_com)
        self.cvel = t(d.cvel)
        self.sensordata = t(d.sensordata)
        self.actuator_force = t(d.actuator_force)
        self.time = t(d.time)
        self.nacon, self.nefc, self.overflow = t(d.nacon), t(d.nefc), t(d.overflow)
        # The contact pool is shared by all worlds: entry i is live iff i < nacon, and belongs to world worldid[i].
        self.contact_geom, self.contact_worldid = t(d.contact.geom), t(d.contact.worldid)
        self.contact_dist = t(d.contact.dist)
        self._contact_index = torch.arange(self.contact_geom.shape[0], device=self.torch_device)
        self.model_fields = {name: t(getattr(m, name)) for name in self.opt.batched_model_fields}

    # ------------------------------------------------------------------------------------------------ stepping
    def _substeps(self) -> None:
        for _ in range(self.opt.substeps):
            mjw.step(self.model, self.data)

    def step(self) -> None:
        """Advance every world by one control step (`substeps` physics steps)."""
        with wp.ScopedDevice(self.wp_device):
            if self.is_cuda and self.opt.use_cuda_graph:
                if self._graph is None:
                    self._substeps()  # compile and load every kernel before capturing them
                    with wp.ScopedCapture() as capture:
                        self._substeps()
                    self._graph = capture.graph
                wp.capture_launch(self._graph)
            else:
                self._substeps()
        self._track_buffers()

    def forward(self) -> None:
        """Recompute derived quantities (kinematics, contacts, sensors) from qpos/qvel/ctrl in every world."""
        with wp.ScopedDevice(self.wp_device):
            mjw.forward(self.model, self.data)

    def kinematics(self) -> None:
        """Recompute positions only (bodies, sites, geoms) from qpos in every world; cheap."""
        with wp.ScopedDevice(self.wp_device):
            mjw.kinematics(self.model, self.data)
            mjw.com_pos(self.model, self.data)

    # ----------------------------------------------------------------------------------------------- overflow
    def _track_buffers(self) -> None:
        torch.maximum(self.max_nacon, self.nacon[0], out=self.max_nacon)
        torch.maximum(self.max_nefc, self.nefc.max(), out=self.max_nefc)
        bits = ((self.overflow.unsqueeze(1) >> self._bit_shifts) & 1).amax(dim=0) > 0
        self.overflow_seen.logical_or_(bits)

    def overflow_bits_seen(self) -> int:
        return sum(1 << i for i, on in enumerate(self.overflow_seen.tolist()) if on)

    def check_overflow(self) -> None:
        """Raise ContactBufferOverflow, with the numbers to raise, if any buffer ran full (one host sync)."""
        u = self.buffer_usage()
        contacts_full = u["max_contacts_total"] >= u["contact_capacity_total"]
        constraints_full = u["max_constraints_per_world"] >= u["constraint_capacity_per_world"]
        buffer_bits = u["overflow_bits"] & int(BUFFER_OVERFLOW)
        if not (contacts_full or constraints_full or buffer_bits):
            return
        names = [b.name for b in mjw.OverflowType if b.value & buffer_bits and b != mjw.OverflowType.ALL]
        per_world = u["max_contacts_total"] / self.nworld
        raise ContactBufferOverflow(
            "MuJoCo Warp ran out of buffer space, so contacts or constraints were dropped and the physics is wrong: "
            f"peak contacts {u['max_contacts_total']} of {u['contact_capacity_total']} "
            f"({per_world:.1f}/world, nconmax={self.opt.nconmax}), peak constraint rows per world "
            f"{u['max_constraints_per_world']} of njmax={self.opt.njmax}, overflows: {', '.join(names) or 'none'}. "
            "Raise cfg.sim.nconmax and/or cfg.sim.njmax (e.g. to twice the peak) and restart; nothing saved was "
            "touched."
        )


def body_id(mjm: mujoco.MjModel, name: str) -> int:
    i = mujoco.mj_name2id(mjm, mujoco.mjtObj.mjOBJ_BODY, name)
    if i < 0:
        raise KeyError(f"body {name!r} not in the model")
    return i


def site_id(mjm: mujoco.MjModel, name: str) -> int:
    i = mujoco.mj_name2id(mjm, mujoco.mjtObj.mjOBJ_SITE, name)
    if i < 0:
        raise KeyError(f"site {name!r} not in the model")
    return i


def geom_id(mjm: mujoco.MjModel, name: str) -> int:
    i = mujoco.mj_name2id(mjm, mujoco.mjtObj.mjOBJ_GEOM, name)
    if i < 0:
        raise KeyError(f"geom {name!r} not in the model")
    return i


def sensor_slice(mjm: mujoco.MjModel, name: str) -> slice:
    i = mujoco.mj_name2id(mjm, mujoco.mjtObj.mjOBJ_SENSOR, name)
    if i < 0:
        raise KeyError(f"sensor {name!r} not in the model")
    adr, dim = int(mjm.sensor_adr[i]), int(mjm.sensor_dim[i])
    return slice(adr, adr + dim)


def joint_qpos_adr(mjm: mujoco.MjModel, names: list[str]) -> np.ndarray:
    return np.array([mjm.jnt_qposadr[mujoco.mj_name2id(mjm, mujoco.mjtObj.mjOBJ_JOINT, n)] for n in names])


def joint_dof_adr(mjm: mujoco.MjModel, names: list[str]) -> np.ndarray:
    return np.array([mjm.jnt_dofadr[mujoco.mj_name2id(mjm, mujoco.mjtObj.mjOBJ_JOINT, n)] for n in names])
