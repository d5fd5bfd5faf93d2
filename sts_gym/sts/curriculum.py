"""Coupled assist-force / action-bound / chair-lane curriculum (paper Sec. 2.2, Table 1).

Per-step call order in the env (all on device, no host sync)::

    cur.record_head_height(head_h)          # every step, after physics
    cur.update(done)                        # after termination/time-out flags are known
    cur.reset_envs(done)                    # when the done envs are reset
    lanes = cur.sample_lanes(done, current=lanes)
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import torch
from torch import Tensor

__all__ = ["AssistCurriculum", "DEFAULT_LANE_TABLE"]

# Table 1: "if F_max > f_above, the unlocked lanes are `lanes`", evaluated top-down.
DEFAULT_LANE_TABLE: tuple[tuple[float, tuple[int, ...]], ...] = (
    (100.0, (0,)),
    (80.0, (0, 1)),
    (60.0, (0, 1, 2, 3)),
    (40.0, (0, 1, 2, 3, 4, 5)),
    (20.0, (0, 1, 2, 3, 4, 5, 6, 7)),
    (-math.inf, (1, 2, 3, 4, 5, 6, 7)),
)

_DEFAULTS: dict[str, Any] = dict(
    f_max_init=200.0,
    f_max_step=20.0,
    f_max_min=0.0,
    beta_init=1.0,
    beta_step=0.02,
    beta_min=0.6,
    window=35,
    pass_fraction=0.6,
    gate_height=1.2706,  # g1_29dof_figures.json: head_gate_m (85% of the base-chair rise)
    final_steps=50,
    lane_table=DEFAULT_LANE_TABLE,
    num_lanes=8,
    schedule=True,
    fresh_episodes_only=True,
)


def _public_attrs(obj: Any) -> dict[str, Any]:
    """Public attributes of a config object or class (legged_gym-style nested classes too)."""
    return {n: getattr(obj, n) for n in dir(obj) if not n.startswith("_")}


class AssistCurriculum:
    """Gate-driven decay of ``F_max`` and ``beta_max`` with progressive chair-lane unlocking.

    Config comes from ``cfg`` (an object with attributes, a class, or a mapping) and is
    overridden by keyword arguments; unknown attributes are ignored. ``schedule_off=True``
    in the config is accepted as ``schedule=False``.

    Device state (updated in place, so references held by the env stay valid):
    ``f_max``, ``beta_max`` (0-dim float), ``window_buf`` (window,) bool, ``window_ptr``,
    ``window_count``, ``num_passes`` (0-dim long), ``pass_rate`` (0-dim float, success
    fraction of the window at the last ``update``, before a pass clears it).
    """

    def __init__(self, num_envs: int, device: torch.device | str = "cpu", cfg: Any = None, **kwargs: Any):
        p = dict(_DEFAULTS)
        if cfg is not None:
            src = cfg if isinstance(cfg, Mapping) else _public_attrs(cfg)
            p.update({name: src[name] for name in p if name in src})
            sched_off = src.get("schedule_off")
            if sched_off is not None and "schedule" not in kwargs:
                p["schedule"] = not bool(sched_off)
        if "schedule_off" in kwargs:
            kwargs["schedule"] = not bool(kwargs.pop("schedule_off"))
        unknown = set(kwargs) - set(p)
        if unknown:
            raise TypeError(f"unknown curriculum arguments: {sorted(unknown)}")
        p.update(kwargs)

        self.num_envs = int(num_envs)
        self.device = torch.device(device)
        self.f_max_init = float(p["f_max_init"])
        self.f_max_step = float(p["f_max_step"])
        self.f_max_min = float(p["f_max_min"])
        self.beta_init = float(p["beta_init"])
        self.beta_step = float(p["beta_step"])
        self.beta_min = float(p["beta_min"])
        self.window = int(p["window"])
        self.pass_fraction = float(p["pass_fraction"])
        self.gate_height = float(p["gate_height"])
        self.final_steps = int(p["final_steps"])
        self.num_lanes = int(p["num_lanes"])
        self.schedule = bool(p["schedule"])
        # Only episodes that began after the last pass count towards the next one. With thousands of envs, dozens
        # of episodes end every step, and episodes started under the old (stronger) assist would otherwise pass
        # the gate again within a few steps: on an H100 at 16384 envs the assist fell 200 -> 60 N in a handful
        # of iterations and the policy collapsed back onto the seat.
        self.fresh_episodes_only = bool(p["fresh_episodes_only"])
        if self.window < 1 or self.final_steps < 1:
            raise ValueError("window and final_steps must be >= 1")
        # Integer threshold avoids float round-off at exactly pass_fraction (21/35 == 0.6).
        self.required_successes = max(math.ceil(self.pass_fraction * self.window - 1e-9), 0)

        self.lane_table = [(float(f), tuple(int(l) for l in lanes)) for f, lanes in p["lane_table"]]
        if not self.lane_table:
            raise ValueError("lane_table must not be empty")
        dev = self.device
        self._thresholds = torch.tensor([f for f, _ in self.lane_table], dtype=torch.float32, device=dev)
        masks = torch.zeros(len(self.lane_table), self.num_lanes, dtype=torch.bool)
        for r, (_, lanes) in enumerate(self.lane_table):
            if not lanes or min(lanes) < 0 or max(lanes) >= self.num_lanes:
                raise ValueError(f"lane_table row {r} has invalid lanes {lanes}")
            masks[r, list(lanes)] = True
        self._lane_masks = masks.to(dev)
        self._lane_ids = torch.arange(self.num_lanes, device=dev)
        self._last_row = torch.tensor(len(self.lane_table) - 1, device=dev)

        self._f_max = torch.tensor(self.f_max_init, dtype=torch.float32, device=dev)
        self._beta_max = torch.tensor(self.beta_init, dtype=torch.float32, device=dev)
        self.window_buf = torch.zeros(self.window, dtype=torch.bool, device=dev)
        self.window_ptr = torch.zeros((), dtype=torch.long, device=dev)
        self.window_count = torch.zeros((), dtype=torch.long, device=dev)
        self.num_passes = torch.zeros((), dtype=torch.long, device=dev)
        self.pass_rate = torch.zeros((), dtype=torch.float32, device=dev)
        self.last_passed = torch.zeros((), dtype=torch.bool, device=dev)

        self.head_buf = torch.zeros(self.num_envs, self.final_steps, dtype=torch.float32, device=dev)
        self.head_count = torch.zeros(self.num_envs, dtype=torch.long, device=dev)
        self._head_ptr = torch.zeros((), dtype=torch.long, device=dev)  # shared write column
        self._cols = torch.arange(self.final_steps, device=dev)
        self.episode_start_pass = torch.zeros(self.num_envs, dtype=torch.long, device=dev)

    # ---- scalar state (assignable: cur.f_max = 0.0 writes in place) ----
    @property
    def f_max(self) -> Tensor:
        return self._f_max

    @f_max.setter
    def f_max(self, value: float | Tensor) -> None:
        self._f_max.copy_(torch.as_tensor(value, dtype=torch.float32))

    @property
    def beta_max(self) -> Tensor:
        return self._beta_max

    @beta_max.setter
    def beta_max(self, value: float | Tensor) -> None:
        self._beta_max.copy_(torch.as_tensor(value, dtype=torch.float32))

    def set_eval_state(self, f_max: float = 0.0, beta_max: float | None = None) -> None:
        """Force-free evaluation state; ``beta_max=None`` keeps the current (e.g. loaded) value."""
        self.f_max = f_max
        if beta_max is not None:
            self.beta_max = beta_max

    # ---- per-env head-height buffer ----
    def record_head_height(self, h: Tensor) -> None:
        """Append this step's head height (N,) for every env."""
        self.head_buf.index_copy_(1, self._head_ptr.view(1), h.to(self.head_buf.dtype).view(-1, 1))
        self._head_ptr.copy_((self._head_ptr + 1) % self.final_steps)
        self.head_count.copy_((self.head_count + 1).clamp_max(self.final_steps))

    def episode_final_mean(self) -> Tensor:
        """(N,) mean head height over the last min(count, final_steps) steps; 0 where count is 0."""
        age = (self._head_ptr - 1 - self._cols) % self.final_steps  # 0 = newest column
        valid = age[None, :] < self.head_count[:, None]
        s = (self.head_buf * valid).sum(dim=-1)
        return s / self.head_count.clamp_min(1).to(s.dtype)

    def reset_envs(self, mask: Tensor) -> None:
        """Clear the head buffers of the envs in ``mask`` (N,) bool."""
        m = mask.bool()
        self.head_count.masked_fill_(m, 0)
        self.head_buf.masked_fill_(m[:, None], 0.0)
        self.episode_start_pass.copy_(torch.where(m, self.num_passes, self.episode_start_pass))

    # ---- gate ----
    def update(self, done: Tensor) -> Tensor:
        """Push outcomes of the ``done`` (N,) envs into the window and evaluate the gate.

        Returns the 0-dim bool "passed this step". Head buffers are not cleared here.
        """
        d = done.bool().view(-1)
        if self.fresh_episodes_only:
            d = d & (self.episode_start_pass == self.num_passes)
        success = self.episode_final_mean() > self.gate_height
        n_done = d.sum()
        rank = torch.cumsum(d.long(), dim=0) - 1  # order among this step's done envs
        skip = (n_done - self.window).clamp_min(0)  # overflow: keep only the last `window`
        keep = d & (rank >= skip)
        slot = (self.window_ptr + rank - skip) % self.window
        slot = torch.where(keep, slot, torch.full_like(slot, self.window))  # dummy slot
        ext = torch.cat([self.window_buf, self.window_buf.new_zeros(1)])
        ext = ext.scatter(0, slot, success)  # dummy slot absorbs non-kept envs
        added = n_done.clamp_max(self.window)
        self.window_buf.copy_(ext[: self.window])
        self.window_ptr.copy_((self.window_ptr + added) % self.window)
        self.window_count.copy_((self.window_count + n_done).clamp_max(self.window))

        n_succ = self.window_buf.sum()
        self.pass_rate.copy_(n_succ.float() / self.window_count.clamp_min(1).float())
        passed = (self.window_count >= self.window) & (n_succ >= self.required_successes)
        self.last_passed.copy_(passed)

        f_next = (self._f_max - self.f_max_step).clamp_min(self.f_max_min)
        beta_next = (self._beta_max - self.beta_step).clamp_min(self.beta_min)
        self._f_max.copy_(torch.where(passed, f_next, self._f_max))
        self._beta_max.copy_(torch.where(passed, beta_next, self._beta_max))
        self.num_passes.add_(passed.long())
        self.window_buf.logical_and_(~passed)
        self.window_ptr.masked_fill_(passed, 0)
        self.window_count.masked_fill_(passed, 0)
        return passed

    # ---- lanes ----
    def unlocked_lanes(self) -> Tensor:
        """(num_lanes,) bool mask of the lanes unlocked at the current ``f_max``."""
        if not self.schedule:
            return torch.ones(self.num_lanes, dtype=torch.bool, device=self.device)
        cond = self._f_max > self._thresholds
        row = torch.where(cond.any(), cond.int().argmax(), self._last_row)
        return self._lane_masks.index_select(0, row.view(1)).squeeze(0)  # no 0-dim tensor indexing

    def sample_lanes(
        self, n: int | Tensor, generator: torch.Generator | None = None, current: Tensor | None = None
    ) -> Tensor:
        """Uniformly sample unlocked lanes (long).

        ``n`` int -> (n,) samples. ``n`` a (N,) bool mask -> (N,) samples; with ``current``
        the envs outside the mask keep ``current``, otherwise every env gets a fresh sample.
        """
        count = n if isinstance(n, int) else n.shape[0]
        noise = torch.rand(count, self.num_lanes, generator=generator, device=self.device)
        # argmax of iid uniforms over the unlocked lanes is a uniform pick among them.
        noise = torch.where(self.unlocked_lanes()[None, :], noise, torch.full_like(noise, -1.0))
        lanes = noise.argmax(dim=-1)
        if isinstance(n, Tensor) and current is not None:
            lanes = torch.where(n.bool(), lanes, current.to(lanes.dtype))
        return lanes

    # ---- checkpointing / logging ----
    def state_dict(self) -> dict[str, Any]:
        """Plain-Python snapshot of the curriculum (host sync; not for the step)."""
        return {
            "f_max": float(self._f_max.item()),
            "beta_max": float(self._beta_max.item()),
            "window_buffer": [bool(x) for x in self.window_buf.cpu().tolist()],
            "window_ptr": int(self.window_ptr.item()),
            "window_count": int(self.window_count.item()),
            "num_passes": int(self.num_passes.item()),
            "pass_rate": float(self.pass_rate.item()),
        }

    def load_state_dict(self, d: Mapping[str, Any]) -> None:
        """Restore a :meth:`state_dict` snapshot (per-env head buffers are not part of it)."""
        self.f_max = d["f_max"]
        self.beta_max = d["beta_max"]
        buf = torch.as_tensor(list(d["window_buffer"]), dtype=torch.bool)
        if buf.numel() != self.window:
            raise ValueError(f"window_buffer has {buf.numel()} entries, expected {self.window}")
        self.window_buf.copy_(buf)
        self.window_ptr.fill_(int(d.get("window_ptr", int(d["window_count"]) % self.window)))
        self.window_count.fill_(int(d["window_count"]))
        self.num_passes.fill_(int(d["num_passes"]))
        self.episode_start_pass.fill_(int(d["num_passes"]))  # running episodes count as started now
        self.pass_rate.fill_(float(d.get("pass_rate", 0.0)))

    def log_dict(self) -> dict[str, Tensor]:
        """0-dim float tensors for ``extras["log"]`` (rsl-rl logs keys with "/" verbatim)."""
        unlocked = self.unlocked_lanes()
        highest = torch.where(unlocked, self._lane_ids, torch.full_like(self._lane_ids, -1)).max()
        return {
            "Curriculum/f_max": self._f_max.clone(),
            "Curriculum/beta_max": self._beta_max.clone(),
            "Curriculum/num_unlocked_lanes": unlocked.sum().float(),
            "Curriculum/highest_lane": highest.float(),
            "Curriculum/gate_pass_rate": self.pass_rate.clone(),
            "Curriculum/window_fill": self.window_count.float(),
            "Curriculum/num_passes": self.num_passes.float(),
        }
