"""What the backends share: masked resets, per-world geom positions, contact counts, buffer usage and the one
overflow check, written against the torch views of `SimState` and the bookkeeping declared below."""

from __future__ import annotations

from contextlib import AbstractContextManager

import torch
from torch import Tensor

from sts_gym.sim.interface import SimState
from sts_gym.sim.overflow import Overflow, overflow_error


class SimBase(SimState):
    """Base of the backends: they set every `SimState` attribute and the ones below, and define the stepping
    calls (step, forward, kinematics), `overflow_bits_seen` and `close`."""

    backend_name: str  # how errors name the backend
    overflow_advice: str  # what to raise when a buffer ran full (the end of check_overflow's message)
    naconmax: int  # capacity of the contact pool (nconmax * nworld)
    max_nacon: Tensor  # () int32 peak contacts in the pool since construction
    max_nefc: Tensor  # () int32 peak constraint rows of any world since construction
    _contact_index: Tensor  # (naconmax,) arange, the pool entries' indices
    supports_step_capture: bool = False  # whether `join_capture` works (MuJoCo Warp on CUDA)

    def join_capture(self) -> AbstractContextManager[None]:
        raise RuntimeError(
            f"the {self.backend_name} backend on {self.torch_device} cannot join a CUDA graph capture "
            "(MuJoCo Warp on CUDA can): set cfg.sim.capture_env_step = False"
        )

    def overflow_bits_seen(self) -> Overflow:
        raise NotImplementedError

    def reset_worlds(self, mask: Tensor, qpos: Tensor, qvel: Tensor | None = None) -> None:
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

    def set_static_geom_pos(self, geom_id: int, pos: Tensor) -> None:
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

    def count_contacts(self, pair_mask: Tensor) -> Tensor:
        """Per-world number of live contacts whose geom pair is True in `pair_mask` (ngeom, ngeom); no sync."""
        g = self.contact_geom.long()
        live = (self._contact_index < self.nacon[0]) & pair_mask[g[:, 0], g[:, 1]]
        counts = torch.zeros(self.nworld, device=self.torch_device)
        world = self.contact_worldid.long().clamp(0, self.nworld - 1)
        return counts.index_add_(0, world, live.float())

    def buffer_usage(self) -> dict[str, int]:
        """Peak contact/constraint usage since construction, and the `Overflow` flags seen (one host sync)."""
        return {
            "max_contacts_total": int(self.max_nacon),
            "contact_capacity_total": self.naconmax,
            "max_constraints_per_world": int(self.max_nefc),
            "constraint_capacity_per_world": self.opt.njmax,
            "overflow_bits": int(self.overflow_bits_seen()),
        }

    def check_overflow(self) -> None:
        """Raise ContactBufferOverflow, with the numbers to raise, if any `Overflow` flag was raised (one sync)."""
        usage = self.buffer_usage()
        bits = Overflow(usage["overflow_bits"])
        if bits:
            raise overflow_error(
                self.backend_name, bits, usage, self.nworld, self.opt.nconmax, self.opt.njmax, self.overflow_advice
            )
