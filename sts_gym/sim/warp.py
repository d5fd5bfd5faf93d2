"""MuJoCo Warp backend: one MuJoCo model, `nworld` worlds on one device, torch views of the state.

Knows nothing about robots or rewards. The control step (`substeps` x `mujoco_warp.step`) is one captured CUDA
graph on CUDA; on Warp's CPU device the same code runs eagerly.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import mujoco
import torch

from sts_gym.sim.base import SimBase
from sts_gym.sim.interface import STEP_CAPTURE_MODE, SimOptions
from sts_gym.sim.overflow import Overflow
from sts_gym.utils.quiet_warp import wp

# isort: split
# mujoco_warp after quiet_warp: Warp's logging is set before mujoco_warp imports it.
import mujoco_warp as mjw

_OT = mjw.OverflowType
_NUM_OVERFLOW_BITS = int(_OT.ALL).bit_length()
# Warp's overflow flags -> ours (`Overflow`). ITERATIONS and LS_ITERATIONS only say the solver stopped at its
# iteration limit, which is expected with few iterations: no overflow. Any other flag is some other buffer.
_CONTACT_FLAGS = _OT.BROADPHASE | _OT.NARROWPHASE
_CONSTRAINT_FLAGS = _OT.NEFC | _OT.NJMAX_NNZ
_FROM_WARP = {
    Overflow.CONTACTS | Overflow.CONTACT_POOL: int(_CONTACT_FLAGS),
    Overflow.CONSTRAINTS: int(_CONSTRAINT_FLAGS),
    Overflow.OTHER_BUFFER: int(_OT.ALL & ~(_CONTACT_FLAGS | _CONSTRAINT_FLAGS | _OT.ITERATIONS | _OT.LS_ITERATIONS)),
}


def _from_warp(raw):
    """Warp's overflow flags (an int, or an int tensor per world) -> `Overflow` flags of the same kind."""
    out = 0
    for flag, mask in _FROM_WARP.items():
        out = out | ((raw & mask) != 0) * int(flag)
    return out


def warp_device(device: str) -> str:
    """torch device string -> Warp device string ("cuda" -> "cuda:0")."""
    dev = torch.device(device)
    if dev.type == "cuda":
        return f"cuda:{dev.index or 0}"
    if dev.type == "cpu":
        return "cpu"
    raise ValueError(f"unsupported device {device!r}: use 'cpu' or 'cuda[:N]'")


class BatchedSim(SimBase):
    """`nworld` copies of an `MjModel` stepped together with mujoco_warp (a `Simulator`).

    Attributes named like MuJoCo's (qpos, qvel, ctrl, xfrc_applied, xpos, xquat, site_xpos, sensordata, ...) are
    zero-copy torch views of the Warp arrays: writing into them changes the simulation state.
    """

    backend_name = "MuJoCo Warp"
    overflow_advice = "Raise cfg.sim.nconmax and/or cfg.sim.njmax (e.g. to twice the peak)"

    def __init__(self, mjm: mujoco.MjModel, nworld: int, device: str, options: SimOptions | None = None):
        if nworld < 1:
            raise ValueError(f"nworld must be >= 1, got {nworld}")
        self.mjm = mjm
        self.nworld = nworld
        self.opt = options or SimOptions()
        self.torch_device = torch.device(device)
        self.wp_device = warp_device(device)
        self.is_cuda = self.torch_device.type == "cuda"
        self.supports_step_capture = self.is_cuda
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
        self.nacon, self.nefc, self._warp_overflow = t(d.nacon), t(d.nefc), t(d.overflow)  # Warp's own flags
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
            # Inside an outer capture (`join_capture`) the substeps are recorded into it, not into a graph of ours.
            if self.is_cuda and self.opt.use_cuda_graph and not torch.cuda.is_current_stream_capturing():
                if self._graph is None:
                    self._substeps()  # compile and load every kernel before capturing them
                    with wp.ScopedCapture() as capture:
                        self._substeps()
                    self._graph = capture.graph
                wp.capture_launch(self._graph)
            else:
                self._substeps()
        self._track_buffers()

    @contextmanager
    def join_capture(self) -> Iterator[None]:
        """Within the block (itself inside `torch.cuda.graph`), Warp launches go to torch's capturing stream and are
        recorded into torch's graph, Warp knowing a capture is open (so mujoco_warp's conditional loops record)."""
        if not self.is_cuda:
            raise RuntimeError("join_capture needs a CUDA device: Warp's CPU device cannot join a torch capture")
        stream = wp.stream_from_torch(torch.cuda.current_stream(self.torch_device))
        # No sync on entry: waiting on Warp's previous stream would tie the capture to uncaptured work (CUDA error 905).
        with wp.ScopedDevice(self.wp_device), wp.ScopedStream(stream, sync_enter=False, sync_exit=False):
            # An external capture is declared in the mode torch opened it in.
            wp.capture_begin(stream=stream, external=True, capture_mode=wp.CaptureMode[STEP_CAPTURE_MODE.upper()])
            try:
                yield
            finally:
                wp.capture_end(stream=stream)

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
    @property
    def overflow(self) -> torch.Tensor:
        """(nworld,) int32 `Overflow` flags each world raised since construction (a pool that ran full is in
        `overflow_bits_seen` only)."""
        return _from_warp(self._warp_overflow).to(torch.int32)

    def _track_buffers(self) -> None:
        torch.maximum(self.max_nacon, self.nacon[0], out=self.max_nacon)
        torch.maximum(self.max_nefc, self.nefc.max(), out=self.max_nefc)
        bits = ((self._warp_overflow.unsqueeze(1) >> self._bit_shifts) & 1).amax(dim=0) > 0
        self.overflow_seen.logical_or_(bits)

    def overflow_bits_seen(self) -> Overflow:
        """Warp's flags seen in any world, as `Overflow`, and a contact pool or constraint rows that ran full."""
        bits = Overflow(_from_warp(sum(1 << i for i, on in enumerate(self.overflow_seen.tolist()) if on)))
        if int(self.max_nacon) >= self.naconmax:
            bits |= Overflow.CONTACTS | Overflow.CONTACT_POOL
        if int(self.max_nefc) >= self.opt.njmax:
            bits |= Overflow.CONSTRAINTS
        return bits

    def close(self) -> None:
        """Nothing to release: the Warp arrays go with the object."""
