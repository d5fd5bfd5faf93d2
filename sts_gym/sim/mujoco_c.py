"""MuJoCo C backend: MuJoCo's C simulator behind the `Simulator` interface (sim-to-sim checks against Warp).

One `MjModel` copy and one `MjData` per world, stepped on CPU threads (`mj_step` releases the GIL). The env sees
float32 torch mirror tensors, as with the Warp backend; they are synchronised with the float64 MjData around every
simulator call:

* before a call, every mirror row the env changed since the last call (a reset, ctrl, applied forces, a moved
  seat) is written into that world's MjData / MjModel. Rows the env did not touch are left alone, so the C state
  keeps its float64 precision between control steps instead of being rounded to float32 every step;
* after a call, every mirrored field is read back.

Semantics follow BatchedSim: `step()` runs `substeps` x `mj_step`, so derived quantities (positions, sensordata,
actuator_force, contacts) come from the `mj_forward` at the start of the last substep; `kinematics()` is
`mj_kinematics` + `mj_comPos`; contacts are packed world by world into a pool of `nconmax * nworld` entries
(entry i is live iff i < nacon[0]).
"""

from __future__ import annotations

import copy
import os
from concurrent.futures import ThreadPoolExecutor

import mujoco
import numpy as np
import torch

from sts_gym.sim.base import SimBase
from sts_gym.sim.interface import SimOptions
from sts_gym.sim.overflow import Overflow

# Fields the env may write; synchronised into MjData (only the rows that changed) before every call.
_STATE_FIELDS = ("qpos", "qvel", "ctrl", "qacc", "qacc_warmstart", "qfrc_applied", "xfrc_applied", "time")
# Fields computed by the simulator; read back after every call.
_DERIVED_FIELDS = (
    "xpos",
    "xquat",
    "xipos",
    "site_xpos",
    "site_xmat",
    "geom_xpos",
    "subtree_com",
    "cvel",
    "sensordata",
    "actuator_force",
)
# MuJoCo's arena warnings -> `Overflow` (the contact pool mirror running full is CONTACT_POOL, set in _publish).
_WARNINGS = {
    mujoco.mjtWarning.mjWARN_CONTACTFULL: Overflow.CONTACTS,
    mujoco.mjtWarning.mjWARN_CNSTRFULL: Overflow.CONSTRAINTS,
}


class MujocoCSim(SimBase):
    """`nworld` MuJoCo C worlds behind the `Simulator` interface (see the module docstring)."""

    backend_name = "MuJoCo (C)"
    # The C solver has no fixed constraint buffer (njmax is only reported): its arena holds contacts and rows.
    overflow_advice = "Raise cfg.sim.nconmax (the contact pool) or the model's <size memory> (MuJoCo's arena)"

    def __init__(
        self,
        mjm: mujoco.MjModel,
        nworld: int,
        device: str,
        options: SimOptions | None = None,
        num_threads: int | None = None,
    ):
        if nworld < 1:
            raise ValueError(f"nworld must be >= 1, got {nworld}")
        dev = torch.device(device)
        if dev.type not in ("cpu", "cuda"):
            raise ValueError(f"unsupported device {device!r}: use 'cpu' or 'cuda[:N]'")
        self.mjm = mjm
        self.nworld = nworld
        self.opt = options or SimOptions()
        self.torch_device = dev
        self.is_cuda = dev.type == "cuda"
        unknown = set(self.opt.batched_model_fields) - {"geom_pos"}
        if unknown:
            raise ValueError(f"MujocoCSim batches only geom_pos per world, not {sorted(unknown)}")

        base = copy.deepcopy(mjm)
        # The seat is a world-body geom moved per world through geom_pos. MuJoCo's midphase tests body pairs
        # against a BVH built at compile time that does not see such a move (contacts with a raised seat would be
        # missed), so it is off; mujoco_warp has no such midphase, so this also matches it.
        base.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_MIDPHASE
        # MuJoCo's auto-reset would put a world whose state went NaN/inf (or whose speeds passed 1e10) back at the
        # model's default pose inside mj_step, where the env cannot see it: such a world would go on, unflagged and
        # rewarded. Off, the bad state reaches the mirrors and the env terminates and counts the world, as it does
        # with MuJoCo Warp (which has no auto-reset).
        base.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_AUTORESET
        self.models = [copy.deepcopy(base) for _ in range(nworld)]
        self.datas = [mujoco.MjData(m) for m in self.models]
        for m, d in zip(self.models, self.datas):
            mujoco.mj_resetData(m, d)
            mujoco.mj_forward(m, d)

        self.naconmax = int(self.opt.nconmax) * nworld
        self._host: dict[str, np.ndarray] = {}
        shapes = {name: np.shape(getattr(self.datas[0], name)) for name in (*_STATE_FIELDS, *_DERIVED_FIELDS)}
        shapes["time"] = ()
        shapes["site_xmat"] = (mjm.nsite, 3, 3)  # as mujoco_warp's mat33 view
        for name, shape in shapes.items():
            self._host[name] = np.zeros((nworld, *shape), dtype=np.float64)
        self._host["geom_pos"] = np.repeat(base.geom_pos[None].astype(np.float64), nworld, axis=0)
        self._host["nefc"] = np.zeros(nworld, dtype=np.int64)
        self._host["overflow"] = np.zeros(nworld, dtype=np.int64)
        self._pool_full = np.zeros(nworld, dtype=bool)  # worlds whose contacts the pool mirror dropped, ever
        self._ncon = np.zeros(nworld, dtype=np.int64)
        self._contact_geom = [np.zeros((0, 2), dtype=np.int64)] * nworld
        self._contact_dist = [np.zeros(0, dtype=np.float64)] * nworld

        def zeros(shape, dtype=torch.float32):
            return torch.zeros(shape, dtype=dtype, device=dev)

        for name in (*_STATE_FIELDS, *_DERIVED_FIELDS):
            setattr(self, name, zeros(self._host[name].shape))
        self.nacon = zeros((1,), torch.int32)
        self.nefc = zeros((nworld,), torch.int32)
        self.overflow = zeros((nworld,), torch.int32)
        self.contact_geom = zeros((self.naconmax, 2), torch.int32)
        self.contact_worldid = zeros((self.naconmax,), torch.int32)
        self.contact_dist = zeros((self.naconmax,), torch.float32)
        self._contact_index = torch.arange(self.naconmax, device=dev)
        batched = "geom_pos" in self.opt.batched_model_fields
        self.model_fields = {"geom_pos": zeros((nworld, mjm.ngeom, 3))} if batched else {}
        # What the mirrors held after the last read-back: a row that differs from it was written by the env.
        self._seen: dict[str, torch.Tensor] = {}

        workers = num_threads or os.cpu_count() or 1
        self._num_chunks = max(1, min(workers, nworld))
        self._pool = ThreadPoolExecutor(max_workers=self._num_chunks) if self._num_chunks > 1 else None
        bounds = np.linspace(0, nworld, self._num_chunks + 1).round().astype(int)
        self._chunks = [(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:]) if b > a]

        self.max_nacon = torch.zeros((), dtype=torch.int32, device=dev)
        self.max_nefc = torch.zeros((), dtype=torch.int32, device=dev)
        self._overflow_seen = Overflow.NONE
        for i in range(nworld):
            self._read_world(i)
        self._publish()

    # -------------------------------------------------------------------------------------------- sync
    def _mirror_fields(self) -> dict[str, torch.Tensor]:
        out = {name: getattr(self, name) for name in _STATE_FIELDS}
        # set_static_geom_pos also writes geom_xpos, but geom_pos is what reaches the model (kinematics recomputes it)
        out.update({f"model:{k}": v for k, v in self.model_fields.items()})
        return out

    def _collect_writes(self) -> dict[str, tuple[dict[int, int], np.ndarray, np.ndarray]]:
        """{field: ({world: k}, values[k], changed[k])} for the worlds whose row the env changed since the last
        read-back; only the changed elements are written, so untouched float64 values are never rounded."""
        writes = {}
        for name, t in self._mirror_fields().items():
            diff = (t != self._seen[name]).reshape(self.nworld, -1)
            rows = torch.nonzero(diff.any(dim=1)).flatten()
            if rows.numel() == 0:
                continue
            where = {int(w): k for k, w in enumerate(rows.tolist())}
            values = t[rows].cpu().numpy().astype(np.float64).reshape(len(where), *t.shape[1:])
            writes[name] = (where, values, diff[rows].cpu().numpy().reshape(values.shape))
        return writes

    def _write_world(self, i: int, writes: dict[str, tuple[dict[int, int], np.ndarray, np.ndarray]]) -> None:
        m, d = self.models[i], self.datas[i]
        for name, (where, values, changed) in writes.items():
            k = where.get(i)
            if k is None:
                continue
            if name == "time":
                d.time = float(values[k])
                continue
            target = getattr(m, name.removeprefix("model:")) if name.startswith("model:") else getattr(d, name)
            target[changed[k]] = values[k][changed[k]]

    def _read_world(self, i: int) -> None:
        d, h = self.datas[i], self._host
        for name in _STATE_FIELDS:
            if name == "time":
                h["time"][i] = d.time
            else:
                h[name][i] = getattr(d, name)
        for name in _DERIVED_FIELDS:
            h[name][i] = getattr(d, name).reshape(h[name].shape[1:])
        h["geom_pos"][i] = self.models[i].geom_pos
        h["nefc"][i] = d.nefc
        h["overflow"][i] = sum(int(flag) for w, flag in _WARNINGS.items() if d.warning[w].number > 0)
        n = int(d.ncon)
        self._ncon[i] = n
        self._contact_geom[i] = np.array(d.contact.geom[:n], dtype=np.int64).reshape(n, 2)
        self._contact_dist[i] = np.array(d.contact.dist[:n], dtype=np.float64).reshape(n)

    def _publish(self) -> None:
        """Host arrays -> mirror tensors (one copy per field), contact pool, buffer tracking."""
        h, dev = self._host, self.torch_device
        for name in (*_STATE_FIELDS, *_DERIVED_FIELDS):
            getattr(self, name).copy_(torch.from_numpy(h[name]).to(dev, torch.float32))
        for name, t in self.model_fields.items():
            t.copy_(torch.from_numpy(h[name]).to(dev, torch.float32))
        self.nefc.copy_(torch.from_numpy(h["nefc"]).to(dev, torch.int32))

        total = int(self._ncon.sum())
        n = min(total, self.naconmax)
        geom = np.zeros((self.naconmax, 2), dtype=np.int64)
        dist = np.zeros(self.naconmax, dtype=np.float64)
        world = np.zeros(self.naconmax, dtype=np.int64)
        if total:
            geom[:n] = np.concatenate(self._contact_geom)[:n]
            dist[:n] = np.concatenate(self._contact_dist)[:n]
            world[:n] = np.repeat(np.arange(self.nworld), self._ncon)[:n]
        if total > self.naconmax:
            # The C physics is unaffected (MuJoCo's arena holds them); only the pool mirror drops contacts.
            self._pool_full[world[n - 1] :] = True
        overflow = h["overflow"] | np.where(self._pool_full, int(Overflow.CONTACT_POOL), 0)
        self.contact_geom.copy_(torch.from_numpy(geom).to(dev, torch.int32))
        self.contact_dist.copy_(torch.from_numpy(dist).to(dev, torch.float32))
        self.contact_worldid.copy_(torch.from_numpy(world).to(dev, torch.int32))
        self.nacon.fill_(n)
        self.overflow.copy_(torch.from_numpy(overflow).to(dev, torch.int32))
        self._seen = {name: t.clone() for name, t in self._mirror_fields().items()}
        # Usage as the Warp backend reports it: the live pool (capped at its capacity) and rows per world.
        self.max_nacon.fill_(max(int(self.max_nacon), total))
        self.max_nefc.fill_(max(int(self.max_nefc), int(h["nefc"].max())))
        self._overflow_seen |= Overflow(int(np.bitwise_or.reduce(overflow)))

    def _run(self, op) -> None:
        """Write the env's changes, apply `op(model, data)` to every world on the thread pool, read back."""
        writes = self._collect_writes()

        def work(lo: int, hi: int) -> None:
            for i in range(lo, hi):
                self._write_world(i, writes)
                op(self.models[i], self.datas[i])
                self._read_world(i)

        if self._pool is None:
            work(0, self.nworld)
        else:
            for f in [self._pool.submit(work, lo, hi) for lo, hi in self._chunks]:
                f.result()
        self._publish()

    # ------------------------------------------------------------------------------------------- stepping
    def step(self) -> None:
        """Advance every world by one control step (`substeps` x mj_step)."""
        substeps = int(self.opt.substeps)

        def op(m: mujoco.MjModel, d: mujoco.MjData) -> None:
            for _ in range(substeps):
                mujoco.mj_step(m, d)

        self._run(op)

    def forward(self) -> None:
        """Recompute derived quantities (kinematics, contacts, sensors) from qpos/qvel/ctrl in every world."""
        self._run(mujoco.mj_forward)

    def kinematics(self) -> None:
        """Recompute positions only (bodies, sites, geoms, subtree COMs) from qpos in every world."""

        def op(m: mujoco.MjModel, d: mujoco.MjData) -> None:
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)

        self._run(op)

    # ------------------------------------------------------------------------------------------- overflow
    def overflow_bits_seen(self) -> Overflow:
        """MuJoCo's arena warnings seen in any world, as `Overflow`, and a contact pool mirror that ran full."""
        return self._overflow_seen

    def close(self) -> None:
        """Stop the worker threads."""
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:
            pass
