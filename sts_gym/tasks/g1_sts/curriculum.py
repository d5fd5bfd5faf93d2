"""Assist / action-bound / chair-lane curriculum as levels (paper Sec. 2.2 and Table 1, made to hold at scale).

Level k sets the assist force F(k) = max(F_init - k F_step, F_min), the action bound beta(k) = max(beta_init -
k beta_step, beta_min), and the chairs of Table 1's row for F(k). Two ways to move between levels:

- ``mode = "per_env"`` (default; legged_gym's terrain-curriculum pattern): every env has its own level. An episode
  that passes the gate moves its env one level up, a fall or a finish below the gate one level down. The decision
  rests on every finished episode, so its sample grows with the population, and it goes back by itself when
  success collapses.

  With ``final_condition_share`` > 0, an env below the top level that has passed the gate once runs that share of
  its episodes at the final condition (the top level's assist, action bound and chairs, the full episode): a
  pass there moves it straight to the top level, a failure moves nothing. The climb then stops growing with the
  number of levels once the policy can do the final task, and the final condition is trained from the first pass
  on, not only after every level has been climbed.
- ``mode = "global"``: the paper's gate, one level for all envs. The window of finished episodes grows with the
  population (``max(window, global_window_per_env * num_envs)``), only episodes begun at the current level count,
  a pass rate >= ``pass_fraction`` moves one level up and a rate <= ``fall_back_fraction`` one level down.

Per-step call order in the env (all on the device, no host sync)::

    cur.record_head_height(head_h)          # every step, after physics
    cur.count_final_condition_steps()       # every training step, before the episodes end
    cur.update(done, certified)             # once termination / time-out flags are known
    cur.begin_episodes(reset)               # the condition of the next episode of the envs being reset
    cur.reset_envs(done)                    # when the done envs are reset
    lanes = cur.sample_lanes(num_envs)      # chairs for the reset envs, from each env's level (or the top's)
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping
from typing import Any

import torch
from torch import Tensor

from .constants import HEAD_GATE

__all__ = ["DEFAULT_LANE_TABLE", "MODES", "AssistCurriculum"]

MODES = ("per_env", "global")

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
    mode="per_env",
    f_max_init=200.0,
    f_max_step=20.0,
    f_max_min=0.0,
    beta_init=1.0,
    beta_step=0.02,
    beta_min=0.6,
    window=35,
    global_window_per_env=0.25,
    pass_fraction=0.6,
    fall_back_fraction=0.3,
    gate_height=HEAD_GATE,
    final_steps=50,
    lane_table=DEFAULT_LANE_TABLE,
    num_lanes=8,
    schedule=True,
    final_condition_share=0.0,
)


def _public_attrs(obj: Any) -> dict[str, Any]:
    """Public attributes of a config object or class (legged_gym-style nested classes too)."""
    return {n: getattr(obj, n) for n in dir(obj) if not n.startswith("_")}


def num_levels_for(
    f_max_init: float, f_max_step: float, f_max_min: float, beta_init: float, beta_step: float, beta_min: float
) -> int:
    """Levels from the initial state to the one where both F and beta sit on their floors."""
    steps_f = math.ceil((f_max_init - f_max_min) / f_max_step - 1e-9) if f_max_step > 0 else 0
    steps_b = math.ceil((beta_init - beta_min) / beta_step - 1e-9) if beta_step > 0 else 0
    return max(steps_f, steps_b, 0) + 1


class AssistCurriculum:
    """Levels of assist force, action bound and chair lanes, moved by the behavioural gate.

    Config comes from ``cfg`` (an object with attributes, a class, or a mapping) and is overridden by keyword
    arguments; unknown config attributes are ignored, unknown keyword arguments are an error.

    Device state, updated in place (references held by the env stay valid): ``level`` (N,) long; ``f_max`` and
    ``beta_max`` (N,) float, the values of each env's level (the top level's during a probe); ``probe`` and
    ``passed_once`` (N,) bool; ``final_condition_env_steps``, a 0-dim count; for ``mode="global"`` also the window
    of finished episodes (``window_buf``, ``window_ptr``, ``window_count``), ``num_passes`` and ``pass_rate``.
    """

    def __init__(self, num_envs: int, device: torch.device | str = "cpu", cfg: Any = None, **kwargs: Any):
        p = dict(_DEFAULTS)
        if cfg is not None:
            src = cfg if isinstance(cfg, Mapping) else _public_attrs(cfg)
            p.update({name: src[name] for name in p if name in src})
        unknown = set(kwargs) - set(p)
        if unknown:
            raise TypeError(f"unknown curriculum arguments: {sorted(unknown)}")
        p.update(kwargs)
        if p["mode"] not in MODES:
            raise ValueError(f"curriculum.mode must be one of {MODES}, got {p['mode']!r}")

        self.num_envs = int(num_envs)
        self.device = torch.device(device)
        self.mode = str(p["mode"])
        self.gate_height = float(p["gate_height"])
        self.final_steps = int(p["final_steps"])
        self.num_lanes = int(p["num_lanes"])
        self.schedule = bool(p["schedule"])
        self.final_condition_share = float(p["final_condition_share"])
        if not 0.0 <= self.final_condition_share <= 1.0:
            raise ValueError(f"final_condition_share must be in [0, 1], got {self.final_condition_share}")
        self.pass_fraction = float(p["pass_fraction"])
        self.fall_back_fraction = float(p["fall_back_fraction"])
        self.window = max(int(p["window"]), math.ceil(float(p["global_window_per_env"]) * self.num_envs))
        if self.window < 1 or self.final_steps < 1:
            raise ValueError("window and final_steps must be >= 1")
        # Integer thresholds avoid float round-off at exactly pass_fraction (21/35 == 0.6).
        self.required_successes = max(math.ceil(self.pass_fraction * self.window - 1e-9), 0)
        self.fall_back_successes = math.floor(self.fall_back_fraction * self.window + 1e-9)

        dev = self.device
        n_levels = num_levels_for(
            *(float(p[k]) for k in ("f_max_init", "f_max_step", "f_max_min", "beta_init", "beta_step", "beta_min"))
        )
        k = torch.arange(n_levels, dtype=torch.float32)
        self.f_of_level = (p["f_max_init"] - k * p["f_max_step"]).clamp_min(p["f_max_min"]).to(dev)
        self.beta_of_level = (p["beta_init"] - k * p["beta_step"]).clamp_min(p["beta_min"]).to(dev)
        self.num_levels = n_levels
        self.top_level = n_levels - 1
        self.lane_table = [(float(f), tuple(int(l) for l in lanes)) for f, lanes in p["lane_table"]]
        self.lanes_of_level = self._lane_masks(self.f_of_level.cpu()).to(dev)  # (levels, lanes) bool

        self.level = torch.zeros(self.num_envs, dtype=torch.long, device=dev)
        # Whether each env's current episode runs at the final condition although its level is below the top.
        self.probe = torch.zeros(self.num_envs, dtype=torch.bool, device=dev)
        self.passed_once = torch.zeros(self.num_envs, dtype=torch.bool, device=dev)
        self.final_condition_env_steps = torch.zeros((), dtype=torch.long, device=dev)
        self.f_max = torch.zeros(self.num_envs, device=dev)
        self.beta_max = torch.zeros(self.num_envs, device=dev)
        self.frozen = False
        self.eval_beta_override: float | None = None
        self._refresh_level_values()

        self.window_buf = torch.zeros(self.window, dtype=torch.bool, device=dev)
        self.window_ptr = torch.zeros((), dtype=torch.long, device=dev)
        self.window_count = torch.zeros((), dtype=torch.long, device=dev)
        self.num_passes = torch.zeros((), dtype=torch.long, device=dev)
        self.pass_rate = torch.zeros((), dtype=torch.float32, device=dev)
        self.episode_start_level = torch.zeros(self.num_envs, dtype=torch.long, device=dev)
        # Finished episodes and successes since the last log_dict(), for the logged success rate.
        self._done_since_log = torch.zeros((), device=dev)
        self._success_since_log = torch.zeros((), device=dev)

        self.head_buf = torch.zeros(self.num_envs, self.final_steps, dtype=torch.float32, device=dev)
        self.head_count = torch.zeros(self.num_envs, dtype=torch.long, device=dev)
        self._head_ptr = torch.zeros((), dtype=torch.long, device=dev)  # shared write column
        self._cols = torch.arange(self.final_steps, device=dev)

    def _lane_masks(self, f_of_level: Tensor) -> Tensor:
        if not self.lane_table:
            raise ValueError("lane_table must not be empty")
        rows = torch.zeros(len(self.lane_table), self.num_lanes, dtype=torch.bool)
        for r, (_, lanes) in enumerate(self.lane_table):
            if not lanes or min(lanes) < 0 or max(lanes) >= self.num_lanes:
                raise ValueError(
                    f"lane_table row {r} has invalid lanes {lanes} (the pose library has {self.num_lanes} lanes)"
                )
            rows[r, list(lanes)] = True
        if not self.schedule:
            return torch.ones(len(f_of_level), self.num_lanes, dtype=torch.bool)
        thresholds = torch.tensor([f for f, _ in self.lane_table])
        above = f_of_level[:, None] > thresholds[None, :]  # (levels, rows)
        row = torch.where(above.any(dim=1), above.int().argmax(dim=1), torch.tensor(len(self.lane_table) - 1))
        return rows[row]

    @property
    def condition_level(self) -> Tensor:
        """(N,) the level whose assist, action bound and chairs each env's current episode runs at."""
        return torch.where(self.probe, self.top_level, self.level)

    @property
    def final_condition(self) -> Tensor:
        """(N,) bool: the current episode runs at the final condition (the top level, or a probe of it)."""
        return self.probe | (self.level == self.top_level)

    def _refresh_level_values(self) -> None:
        if self.frozen:
            return
        at = self.condition_level
        self.f_max.copy_(self.f_of_level[at])
        self.beta_max.copy_(self.beta_of_level[at])

    # ---- evaluation ----
    def freeze(self, f_max: float = 0.0, beta_max: float | None = None) -> None:
        """Fix every env's assist and action bound (the evaluator: no assist, the final level's beta)."""
        self.f_max.fill_(float(f_max))
        self.beta_max.fill_(self.eval_beta_max() if beta_max is None else float(beta_max))
        self.frozen = True

    def unfreeze(self) -> None:
        """Back to training: each env's assist and action bound follow its level again."""
        self.frozen = False
        self._refresh_level_values()

    def eval_beta_max(self) -> float:
        """The action bound a checkpoint is evaluated at: the final level's (per_env), the current one's (global)."""
        if self.eval_beta_override is not None:
            return self.eval_beta_override
        if self.mode == "per_env":
            return float(self.beta_of_level[self.top_level])
        return float(self.beta_of_level[self.level[0]])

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
        """Clear the head buffers of the envs in ``mask`` (N,) bool; their next episode starts at their level."""
        m = mask.bool()
        self.head_count.masked_fill_(m, 0)
        self.head_buf.masked_fill_(m[:, None], 0.0)
        self.episode_start_level.copy_(torch.where(m, self.level, self.episode_start_level))

    # ---- the gate ----
    def episode_success(self, certified: Tensor | None = None) -> Tensor:
        """(N,) the gate: mean head height of the final steps above ``gate_height`` (and ``certified``, if given:
        e.g. no assist acting at the end)."""
        ok = self.episode_final_mean() > self.gate_height
        return ok if certified is None else ok & certified.bool()

    def gate_passed(self, certified: Tensor | None = None) -> Tensor:
        """(N,) the gate already holds over a full window of ``final_steps`` steps (an episode may end on it)."""
        return (self.head_count >= self.final_steps) & self.episode_success(certified)

    def update(self, done: Tensor, certified: Tensor | None = None, passed: Tensor | None = None) -> None:
        """Move levels on the outcomes of the ``done`` (N,) episodes; ``passed`` (N,) marks episodes ended on a pass
        of the gate found before this step's head height was recorded (they count as successes)."""
        self.eval_beta_override = None  # training on: the old checkpoint's beta no longer describes the policy
        d = done.bool().view(-1)
        success = self.episode_success(certified)
        if passed is not None:
            success = success | passed.bool()
        self._done_since_log += d.sum()
        self._success_since_log += (d & success).sum()
        self.passed_once.logical_or_(d & success)
        probe_done = d & self.probe
        if self.mode == "per_env":
            step = (d & success).long() - (d & ~success).long()
            stepped = (self.level + step).clamp(0, self.top_level)
            # A probe of the final condition: a pass moves the env to the top level, a failure moves nothing.
            on_probe = torch.where(success, torch.full_like(self.level, self.top_level), self.level)
            self.level.copy_(torch.where(probe_done, on_probe, stepped))
        else:
            # One level for all: a probe's outcome says nothing about the current level's window.
            self._update_global(d & ~self.probe & (self.episode_start_level == self.level), success)
        self._refresh_level_values()

    def begin_episodes(self, mask: Tensor, generator: torch.Generator | None = None) -> None:
        """Choose the condition of the next episode of the envs in ``mask`` (N,) bool: a probe of the final
        condition with probability ``final_condition_share`` for an env below the top that has passed the gate
        once, else its own level. Call it after :meth:`update`, before the lanes are sampled."""
        m = mask.bool().view(-1)
        if self.final_condition_share > 0.0:
            draw = torch.rand(self.num_envs, generator=generator, device=self.device) < self.final_condition_share
            new_probe = draw & self.passed_once & (self.level < self.top_level)
        else:
            new_probe = torch.zeros_like(self.probe)
        self.probe.copy_(torch.where(m, new_probe, self.probe))
        self._refresh_level_values()

    def count_final_condition_steps(self) -> None:
        """Add one env step for every env whose episode runs at the final condition now (training only)."""
        self.final_condition_env_steps.add_(self.final_condition.sum())

    def _update_global(self, d: Tensor, success: Tensor) -> None:
        """The paper's gate over a window of fresh episodes, able to fall back; one level for every env."""
        n_done = d.sum()
        rank = torch.cumsum(d.long(), dim=0) - 1  # order among this step's done envs
        skip = (n_done - self.window).clamp_min(0)  # more done than the window holds: keep the last `window`
        keep = d & (rank >= skip)
        slot = (self.window_ptr + rank - skip) % self.window
        slot = torch.where(keep, slot, torch.full_like(slot, self.window))  # dummy slot for the others
        ext = torch.cat([self.window_buf, self.window_buf.new_zeros(1)]).scatter(0, slot, success)
        self.window_buf.copy_(ext[: self.window])
        self.window_ptr.copy_((self.window_ptr + n_done.clamp_max(self.window)) % self.window)
        self.window_count.copy_((self.window_count + n_done).clamp_max(self.window))

        n_succ = self.window_buf.sum()
        self.pass_rate.copy_(n_succ.float() / self.window_count.clamp_min(1).float())
        full = self.window_count >= self.window
        passed = full & (n_succ >= self.required_successes)
        fell_back = full & (n_succ <= self.fall_back_successes)
        level = (self.level[0] + passed.long() - fell_back.long()).clamp(0, self.top_level)
        self.level.fill_(0).add_(level)  # no host sync: the new level is a device scalar
        self.num_passes.add_(passed.long())
        moved = passed | fell_back
        self.window_buf.logical_and_(~moved)
        self.window_ptr.masked_fill_(moved, 0)
        self.window_count.masked_fill_(moved, 0)

    # ---- lanes ----
    def unlocked_lanes(self) -> Tensor:
        """(N, num_lanes) bool: the chairs of each env's level (the top level's for a probe)."""
        return self.lanes_of_level[self.condition_level]

    def sample_lanes(self, n: int, generator: torch.Generator | None = None) -> Tensor:
        """(n,) long: a uniform pick among each env's unlocked lanes (n = num_envs)."""
        if n != self.num_envs:
            raise ValueError(f"sample_lanes draws one lane per env: n must be {self.num_envs}, got {n}")
        noise = torch.rand(n, self.num_lanes, generator=generator, device=self.device)
        # argmax of iid uniforms over the unlocked lanes is a uniform pick among them.
        return torch.where(self.unlocked_lanes(), noise, torch.full_like(noise, -1.0)).argmax(dim=-1)

    # ---- checkpointing / logging ----
    def state_dict(self) -> dict[str, Any]:
        """Plain-Python snapshot (host sync; not for the step). Levels are kept as a histogram, so a run can
        resume with another number of envs."""
        return {
            "mode": self.mode,
            "level_counts": torch.bincount(self.level, minlength=self.num_levels).cpu().tolist(),
            "f_of_level": self.f_of_level.cpu().tolist(),
            "beta_of_level": self.beta_of_level.cpu().tolist(),
            "window_buffer": [bool(x) for x in self.window_buf.cpu().tolist()],
            "window_ptr": int(self.window_ptr.item()),
            "window_count": int(self.window_count.item()),
            "num_passes": int(self.num_passes.item()),
            "pass_rate": float(self.pass_rate.item()),
            "eval_beta_max": self.eval_beta_max(),
            "final_condition_env_steps": int(self.final_condition_env_steps.item()),
        }

    def load_state_dict(self, d: Mapping[str, Any]) -> None:
        """Restore a :meth:`state_dict` snapshot (per-env head buffers are not part of it)."""
        if "level_counts" not in d:
            self._load_scalar_state(d)
            return
        self.eval_beta_override = None
        counts = torch.as_tensor(d["level_counts"], dtype=torch.long)
        if counts.numel() != self.num_levels:
            raise ValueError(
                f"the checkpoint's curriculum has {counts.numel()} levels, this config {self.num_levels}: "
                "resume with the curriculum config it was trained with"
            )
        if d.get("mode", self.mode) != self.mode:
            raise ValueError(f"the checkpoint's curriculum mode is {d['mode']!r}, this config's {self.mode!r}")
        # Spread this run's envs over the saved levels in proportion (exact when num_envs is unchanged).
        edges = torch.cumsum(counts.double(), 0) / counts.sum().clamp_min(1)
        quantile = (torch.arange(self.num_envs, dtype=torch.float64) + 0.5) / self.num_envs
        levels = torch.searchsorted(edges, quantile, right=True).clamp_max(self.num_levels - 1)
        self.level.copy_(levels[torch.randperm(self.num_envs)].to(self.device))
        if self.mode == "global":
            buf = torch.as_tensor(list(d["window_buffer"]), dtype=torch.bool)
            if buf.numel() == self.window:
                self.window_buf.copy_(buf)
                self.window_ptr.fill_(int(d["window_ptr"]))
                self.window_count.fill_(int(d["window_count"]))
            self.pass_rate.fill_(float(d.get("pass_rate", 0.0)))
        self.num_passes.fill_(int(d.get("num_passes", 0)))
        self.episode_start_level.copy_(self.level)
        # Which envs had passed the gate is not kept per env (levels are a histogram): those above level 0 have.
        self.passed_once.copy_(self.level > 0)
        self.probe.zero_()
        self.final_condition_env_steps.fill_(int(d.get("final_condition_env_steps", 0)))
        self._refresh_level_values()
        self._keep_trained_beta(d)

    def _keep_trained_beta(self, d: Mapping[str, Any]) -> None:
        """A checkpoint trained with other action bounds per level (e.g. ``--set curriculum.beta_min=0.7``) is
        evaluated at the bound it was trained to, not at this config's, until training updates the curriculum."""
        if "beta_of_level" not in d:
            return
        saved = torch.as_tensor(d["beta_of_level"], dtype=torch.float32)
        own = self.beta_of_level.cpu()
        if saved.shape == own.shape and torch.allclose(saved, own, atol=1e-6):
            return
        at = self.top_level if self.mode == "per_env" else int(self.level[0])
        self.eval_beta_override = float(d.get("eval_beta_max", saved[at]))
        warnings.warn(
            f"the checkpoint's curriculum lowers beta {float(saved[0]):g} -> {float(saved.min()):g}, this config's "
            f"{float(own[0]):g} -> {float(own.min()):g}: it is evaluated at beta_max {self.eval_beta_override:g}, "
            f"the bound it was trained to, but training on from it follows this config; to go on as it was trained, "
            f"pass the curriculum settings it was trained with (e.g. --set curriculum.beta_min={float(saved.min()):g})",
            stacklevel=2,
        )

    def _load_scalar_state(self, d: Mapping[str, Any]) -> None:
        """A checkpoint of the earlier single-gate curriculum (one F_max and beta_max): every env at the nearest
        level, and the checkpoint evaluated at the beta it was trained with."""
        # The nearest F_max (it sets the chairs), then the nearest beta.
        dist = (self.f_of_level - float(d["f_max"])).abs() * 1e3 + (self.beta_of_level - float(d["beta_max"])).abs()
        self.level.fill_(int(dist.argmin()))
        self.num_passes.fill_(int(d.get("num_passes", 0)))
        self.episode_start_level.copy_(self.level)
        self.eval_beta_override = float(d["beta_max"])
        self._refresh_level_values()

    def log_dict(self) -> dict[str, Tensor]:
        """0-dim float tensors for ``extras["log"]``: the level distribution and the gate's success rate."""
        hist = torch.bincount(self.level, minlength=self.num_levels).float() / self.num_envs
        lanes = self.unlocked_lanes()
        highest = torch.where(lanes, torch.arange(self.num_lanes, device=self.device), -1).amax(dim=1)
        out = {
            "Curriculum/f_max": self.f_max.mean(),
            "Curriculum/beta_max": self.beta_max.mean(),
            "Curriculum/level_mean": self.level.float().mean(),
            "Curriculum/level_max": self.level.amax().float(),
            "Curriculum/top_level_fraction": hist[self.top_level].clone(),
            "Curriculum/highest_lane_mean": highest.float().mean(),
            "Curriculum/gate_success_rate": self._success_since_log / self._done_since_log.clamp_min(1.0),
            "Curriculum/final_condition_fraction": self.final_condition.float().mean(),
            "Curriculum/final_condition_env_steps": self.final_condition_env_steps.float(),
            "Curriculum/probe_fraction": self.probe.float().mean(),
            "Curriculum/passed_once_fraction": self.passed_once.float().mean(),
        }
        for k in range(self.num_levels):
            out[f"Curriculum_levels/level_{k:02d}"] = hist[k].clone()
        if self.mode == "global":
            out["Curriculum/window_fill"] = self.window_count.float() / self.window
            out["Curriculum/window_pass_rate"] = self.pass_rate.clone()
            out["Curriculum/num_passes"] = self.num_passes.float()
        self._done_since_log.zero_()
        self._success_since_log.zero_()
        return out
