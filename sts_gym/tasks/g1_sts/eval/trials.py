"""The evaluator's rollout (Sec. 3, Table 3): every trial is one env of one batch, its figures running sums.

A trial starts from a fresh seated pose of its chair lane and runs until its first termination or the time-out
(2000 steps); later steps of that env (the env auto-resets it) are ignored. Per-trial figures are accumulated on
the device as running sums, with the conventions of `sts_gym.envs.mdp.metrics` (which `summarise` and
`markdown_table` turn into Table 3):

* alive steps: every step up to and including the trial's last one (its termination or time-out step);
* action jitter mean_t ||a_t - a_{t-1}||_1 (a_{-1} = 0), DoF jitter mean_t ||q_t - q_{t-1}||_1 (q_{-1} = the
  seated start);
* S_tau: fraction of steps with every commanded PD torque within the actuator limits; S_q: every joint in range;
* energy: sum over the first 4 s of sum_j |tau_j qdot_j| dt with the applied (saturated) actuator force, sampled
  once per control step (dt = 0.02 s; see `sts_gym.tasks.g1_sts.eval.evaluator.NOTES`);
* t_stand: first time (s, step t at (t + 1) dt) the head reaches the gate; capture-point fraction: steps with
  com_xy + v_xy / sqrt(g / z_com) inside the foot support polygon;
* t_stand's two parts: t_rise_start (first time the head is `rise_start_m` above its seated start) and rise_s (from
  there to the gate, t_stand - t_rise_start); over the rising steps (the rise started, the gate not yet reached),
  each joint's steps with its action at `control.clip_actions`, where the delta law gives all it can;
* balanced success: not terminated and, at every step of the final 1 s, head > gate, ||v_com_xy|| < 0.15 m/s,
  trunk tilt < 0.4 rad; beside it, the same by the paper's released evaluator's test (`released_tilt`);
* why a trial is not a success (`failure_causes`): it fell before or after its head first reached the gate, never
  reached it, or stood but broke one of the balanced test's three parts (counted per part, in steps of the final
  second) before the time-out.

The quantities of the step where a trial ends are read by a step observer (`env.step_observers`) that runs after
termination and rewards but before the env resets that trial, so they are the trial's own, not the next
episode's. `roll_out` is that loop for any such recorder (the push sweep's `PushTrials` too).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from sts_gym.envs.mdp.cop import capture_point, point_in_support_polygon
from sts_gym.eval.rollout import roll_out
from sts_gym.tasks.g1_sts.constants import HEAD_GATE
from sts_gym.utils import math as qmath


def released_tilt(pelvis_quat: Tensor) -> Tensor:
    """(N,) the tilt of the paper's released evaluator (g1_sit_eval.py): max(|roll|, |pitch|) of the pelvis, each
    the arcsine of a component of gravity in the pelvis frame. Its balanced-success test also needs the capture
    point inside the feet's support polygon at every step of the final second; the paper's text names neither."""
    g = qmath.projected_gravity(pelvis_quat).clamp(-1.0, 1.0)
    return torch.maximum(torch.asin(g[:, 1]).abs(), torch.asin(g[:, 0]).abs())


def released_test_failures(
    success: Tensor, released_success: Tensor, tilt_final_max: Tensor, capture_inside_final: Tensor, tilt_max: float
) -> dict:
    """Why the trials that pass our balanced-success test fail the released evaluator's (host; for the report):
    counts of our successes, of the released test's, of ours with the final second's pelvis tilt at or past
    `tilt_max` and of ours with the capture point outside at any final-second step, and the spread (rad) of the
    final second's largest pelvis tilt over our successes (None where there are none)."""
    ours = success.bool().cpu()
    tilt, cp = tilt_final_max.cpu()[ours], capture_inside_final.cpu()[ours]
    spread = None
    if ours.any():
        q = torch.quantile(tilt.double(), torch.tensor([0.0, 0.5, 1.0], dtype=torch.float64))
        spread = {"min": float(q[0]), "median": float(q[1]), "max": float(q[2])}
    return {
        "our_successes": int(ours.sum()),
        "released_successes": int(released_success.bool().sum()),
        "ours_failing_tilt": int((tilt >= tilt_max).sum()),
        "ours_failing_capture_point": int((cp < 1.0).sum()),
        "tilt_max_rad": float(tilt_max),
        "pelvis_tilt_final_max_of_ours_rad": spread,
    }


FELL_BEFORE_GATE, FELL_AFTER_GATE = "fell_before_gate", "fell_after_gate"
NEVER_REACHED_GATE, UNBALANCED = "never_reached_gate", "unbalanced_final_second"
FAILURE_CAUSES = (FELL_BEFORE_GATE, FELL_AFTER_GATE, NEVER_REACHED_GATE, UNBALANCED)
# The balanced test's parts, as named in `failure_causes`' counts: head at or below the gate, horizontal COM speed at
# or above its limit, trunk tilt at or above its limit.
BALANCE_PARTS = ("head_low", "com_fast", "tilted")


def failure_causes(
    success: Tensor, terminated: Tensor, reached_gate: Tensor, final_failing_steps: dict[str, Tensor]
) -> tuple[list[str | None], list[list[str] | None], dict]:
    """Why each trial is not a success (host; for the report). Returns, per trial, one of `FAILURE_CAUSES` (None for
    a success) and, for an unbalanced one, the `BALANCE_PARTS` it broke in at least one step of the final second
    (`final_failing_steps`: (N,) such steps per part; None for the others); and the counts: each cause's, and of the
    unbalanced trials those that broke each part (a trial can count under several).

    A trial that is neither a success nor terminated ran to the time-out; if its head reached the gate, some step
    of its final second broke a part of the test."""
    success, fell, reached = (x.detach().bool().cpu() for x in (success, terminated, reached_gate))
    cause = torch.full(success.shape, -1, dtype=torch.long)
    cause[fell & ~reached] = 0
    cause[fell & reached] = 1
    cause[~success & ~fell & ~reached] = 2
    unbalanced = ~success & ~fell & reached
    cause[unbalanced] = 3
    broke = {part: unbalanced & (final_failing_steps[part].detach().cpu() > 0) for part in BALANCE_PARTS}
    codes = [None if c < 0 else FAILURE_CAUSES[c] for c in cause.tolist()]
    parts = [
        [part for part in BALANCE_PARTS if broke[part][i]] if u else None for i, u in enumerate(unbalanced.tolist())
    ]
    counts = {name: int((cause == i).sum()) for i, name in enumerate(FAILURE_CAUSES)}
    counts["unbalanced_parts"] = {part: int(b.sum()) for part, b in broke.items()}
    return codes, parts, counts


@dataclass
class Protocol:
    """Thresholds of the paper's evaluation (g1_29dof_figures.json, paper_protocol_figures)."""

    steps: int = 2000  # episode length in control steps (40 s at 50 Hz)
    head_gate: float = HEAD_GATE  # m, 0.96 h_stand
    final_window_s: float = 1.0
    com_speed_max: float = 0.15  # m/s, horizontal COM speed
    trunk_tilt_max: float = 0.4  # rad
    energy_window_s: float = 4.0
    rise_start_m: float = 0.01  # the head this far above its seated start: the rise has begun

    def __post_init__(self) -> None:
        if int(self.steps) < 1:
            raise ValueError(f"steps must be >= 1, got {self.steps}")


# A joint this close (rad) to where its PD targets end counts as at the edge of its reach.
EDGE_TOLERANCE = 0.02


class TrialAccumulator:
    """Per-trial running sums on the device; optionally the full time series of a few envs (`trace_envs`)."""

    def __init__(self, env, protocol: Protocol, trace_envs: Tensor | None = None):
        n, dev = env.num_envs, env.device
        self.protocol = protocol
        self.dt = float(env.dt)
        self.num_envs = n
        self.final_steps = min(int(round(protocol.final_window_s / self.dt)), protocol.steps)
        self.energy_steps = int(round(protocol.energy_window_s / self.dt))
        # Control steps recorded so far (every trial starts at step 0 together): a device counter, so that `record`
        # changes no host state and can run inside the captured env step.
        self.step_index = torch.zeros((), dtype=torch.long, device=dev)
        zeros = lambda dtype=torch.float32: torch.zeros(n, dtype=dtype, device=dev)  # noqa: E731
        self.active = torch.ones(n, dtype=torch.bool, device=dev)  # not finished before the current step
        self.terminated = zeros(torch.bool)
        self.timed_out = zeros(torch.bool)
        self.alive_steps = zeros()
        self.sums = {k: zeros() for k in ("action_jitter", "dof_jitter", "S_tau", "S_q", "energy_J", "capture_inside")}
        # (N, J) steps each joint spent past its range: which joints S_q loses its steps to.
        self.past_range_steps = torch.zeros(n, env.dof_pos.shape[1], device=dev)
        self.first_stand = torch.full((n,), -1, dtype=torch.long, device=dev)
        self.head_start = env.head_height.clone()
        self.rise_start = torch.full((n,), -1, dtype=torch.long, device=dev)
        self.rising_steps = zeros()
        # (N, J) rising steps with each joint's action at the clip
        self.clip_steps_rising = torch.zeros(n, env.dof_pos.shape[1], device=dev)
        self.clip = float(env.cfg.control.clip_actions)
        # (N, J) standing steps (from the step the head first reaches the gate) with each joint at the edge of its
        # reach: within `edge` of a stop, i.e. where the PD targets end (`control.target_limit_margin` inside the
        # range) or past it. A joint held there rests on the end of its travel, which S_q does not see.
        self.edge = float(env.cfg.control.target_limit_margin) + EDGE_TOLERANCE
        self.standing_steps = zeros()
        self.edge_steps_standing = torch.zeros(n, env.dof_pos.shape[1], device=dev)
        self.balanced_run = zeros(torch.long)  # consecutive balanced steps ending at the trial's current step
        self.balanced_run_released = zeros(torch.long)  # the same by the test of the paper's released evaluator
        # Why a trial fails the released test, over the protocol's final second (steps final_start..steps-1, where
        # every trial that times out spends it): the largest released tilt and the steps with the capture point in.
        self.final_start = protocol.steps - self.final_steps
        self.final_released_tilt_max = zeros()
        self.final_capture_inside_steps = zeros()
        # Why a trial that stood fails ours: its final-second steps that broke each part of the balanced test.
        self.final_failing_steps = {part: zeros() for part in BALANCE_PARTS}
        self.q_prev = env.dof_pos.clone()  # the seated start: q_{-1} of the DoF jitter
        self.trace_envs = None if trace_envs is None else torch.as_tensor(trace_envs, device=dev).long()
        # (protocol.steps, K, ...) per key, written at row step_index (no list grows inside the step).
        self.trace: dict[str, Tensor] = {}
        if self.trace_envs is not None:
            first = self._trace_values(env)
            self.trace = {k: v.new_zeros((protocol.steps, *v.shape)) for k, v in first.items()}

    @property
    def t(self) -> int:
        """Control steps recorded so far (one host sync)."""
        return int(self.step_index)

    def record(self, env) -> None:
        """One control step; called with the post-physics, pre-reset state of every env."""
        p, act = self.protocol, self.active
        m = act.float()
        q = env.dof_pos
        self.alive_steps += m
        s = self.sums
        s["action_jitter"] += m * (env.actions - env.last_actions).abs().sum(dim=1)
        s["dof_jitter"] += m * (q - self.q_prev).abs().sum(dim=1)
        s["S_tau"] += m * (env.torques_cmd.abs() <= env.torque_limits).all(dim=1).float()
        in_range = (q >= env.q_low) & (q <= env.q_high)
        s["S_q"] += m * in_range.all(dim=1).float()
        self.past_range_steps += m[:, None] * (~in_range).float()
        in_energy_window = (self.step_index < self.energy_steps).float()
        s["energy_J"] += in_energy_window * m * (env.applied_torques * env.dof_vel).abs().sum(dim=1) * self.dt
        cp = capture_point(env.com, env.com_vel)
        inside = point_in_support_polygon(cp, env.touch_pos[:, :8, :2], env.foot_corner_contact)
        s["capture_inside"] += m * inside.float()
        head = env.head_height
        started = act & (head >= self.head_start + p.rise_start_m) & (self.rise_start < 0)
        self.rise_start.copy_(torch.where(started, self.step_index, self.rise_start))
        reached = act & (head >= p.head_gate) & (self.first_stand < 0)
        self.first_stand.copy_(torch.where(reached, self.step_index, self.first_stand))
        standing = (act & (self.first_stand >= 0)).float()
        self.standing_steps += standing
        at_edge = (q <= env.q_low + self.edge) | (q >= env.q_high - self.edge)
        self.edge_steps_standing += standing[:, None] * at_edge.float()
        rising = (act & (self.rise_start >= 0) & (self.first_stand < 0)).float()
        self.rising_steps += rising
        self.clip_steps_rising += rising[:, None] * (env.actions.abs() >= self.clip).float()
        head_above = head > p.head_gate
        still = torch.linalg.vector_norm(env.com_vel[:, :2], dim=1) < p.com_speed_max
        upright = env.trunk_tilt.abs() < p.trunk_tilt_max
        above_gate_and_still = head_above & still
        balanced = above_gate_and_still & upright
        run = torch.where(balanced, self.balanced_run + 1, torch.zeros_like(self.balanced_run))
        self.balanced_run = torch.where(act, run, self.balanced_run)
        pelvis_tilt = released_tilt(env.sim.xquat[:, env.root_body])
        released = above_gate_and_still & (pelvis_tilt < p.trunk_tilt_max) & inside
        run = torch.where(released, self.balanced_run_released + 1, torch.zeros_like(run))
        self.balanced_run_released = torch.where(act, run, self.balanced_run_released)
        in_final = act & (self.step_index >= self.final_start)
        self.final_released_tilt_max = torch.where(
            in_final, torch.maximum(self.final_released_tilt_max, pelvis_tilt), self.final_released_tilt_max
        )
        self.final_capture_inside_steps += (in_final & inside).float()
        for part, held in zip(BALANCE_PARTS, (head_above, still, upright)):
            self.final_failing_steps[part] += (in_final & ~held).float()
        self.q_prev = q.clone()

        if self.trace_envs is not None:
            self._trace(env)
        self.terminated |= act & env.terminated_buf
        self.timed_out |= act & env.time_out_buf & ~env.terminated_buf
        self.active = act & ~env.reset_buf
        self.step_index += 1

    def _trace(self, env) -> None:
        row = self.step_index.view(1)
        for k, v in self._trace_values(env).items():
            self.trace[k].index_copy_(0, row, v.unsqueeze(0))

    def _trace_values(self, env) -> dict[str, Tensor]:
        i = self.trace_envs
        values = {
            "qpos": env.sim.qpos,
            "pelvis_quat": env.sim.xquat[:, env.root_body],
            "dof_pos": env.dof_pos,
            "dof_vel": env.dof_vel,
            "actions": env.actions,
            "torques_cmd": env.torques_cmd,
            "applied_torques": env.applied_torques,
            "head_height": env.head_height,
            "com": env.com,
            "com_vel": env.com_vel,
            "trunk_tilt": env.trunk_tilt,
            "touch_force": env.touch_force,
            "touch_pos": env.touch_pos,
            "foot_corner_contact": env.foot_corner_contact,
            "cop": env.cop,
            "hull_centroid": env.hull_centroid,
            "alive": self.active,  # alive: this step belongs to the trial
        }
        return {k: v[i] for k, v in values.items()}

    @property
    def all_finished(self) -> Tensor:
        return ~self.active.any()

    def success(self) -> Tensor:
        """(N,) balanced success: not terminated, timed out, balanced over the whole final window."""
        return ~self.terminated & self.timed_out & (self.balanced_run >= self.final_steps)

    def failure_causes(self) -> tuple[list[str | None], list[list[str] | None], dict]:
        """`failure_causes` of these trials (host)."""
        return failure_causes(self.success(), self.terminated, self.first_stand >= 0, self.final_failing_steps)

    def success_released_test(self) -> Tensor:
        """(N,) `success` by the test of the paper's released evaluator (`released_tilt`, capture point inside)."""
        return ~self.terminated & self.timed_out & (self.balanced_run_released >= self.final_steps)

    def per_trial(self) -> dict[str, Tensor]:
        """(N,) per-trial figures keyed like `metrics.METRIC_KEYS[2:]`, and the two parts of the released test ours
        lacks, over the protocol's final second: the largest `released_tilt` (rad, `released_tilt_final_max`) and
        the share of steps with the capture point inside the support polygon (`capture_inside_final`). NaN where
        undefined (for those two: a trial that did not live to the protocol's last step)."""
        n = self.alive_steps
        out = {k: v / n for k, v in self.sums.items() if k != "energy_J"}
        out["energy_J"] = self.sums["energy_J"].clone()
        t = (self.first_stand + 1).float() * self.dt
        nan = torch.full_like(t, math.nan)
        out["t_stand_s"] = torch.where(self.first_stand >= 0, t, nan)
        t_start = (self.rise_start + 1).float() * self.dt
        out["t_rise_start_s"] = torch.where(self.rise_start >= 0, t_start, nan)
        out["rise_s"] = torch.where((self.rise_start >= 0) & (self.first_stand >= 0), t - t_start, nan)
        whole = self.alive_steps >= self.protocol.steps  # every trial starts at step 0
        out["released_tilt_final_max"] = torch.where(whole, self.final_released_tilt_max, nan)
        out["capture_inside_final"] = torch.where(whole, self.final_capture_inside_steps / self.final_steps, nan)
        return out

    def joints_past_range(self) -> Tensor:
        """(J,) each joint's share of all trials' steps (pooled) spent past its range."""
        return self.past_range_steps.sum(dim=0) / self.alive_steps.sum().clamp(min=1.0)

    def joints_at_clip_rising(self, trials: Tensor | None = None) -> Tensor:
        """(J,) each joint's share of the rising steps (pooled over `trials`, (N,) bool; default all) with its action
        at the clip; NaN where those trials have no rising step."""
        keep = torch.ones_like(self.terminated) if trials is None else trials.to(self.terminated.device).bool()
        steps = self.rising_steps[keep].sum()
        share = self.clip_steps_rising[keep].sum(dim=0) / steps.clamp(min=1.0)
        return torch.where(steps > 0, share, torch.full_like(share, math.nan))

    def joints_at_edge_standing(self) -> Tensor:
        """(J,) each joint's share of the standing steps (pooled over the trials) at the edge of its reach (within
        `edge` of a stop); NaN where no trial reached the gate."""
        steps = self.standing_steps.sum()
        share = self.edge_steps_standing.sum(dim=0) / steps.clamp(min=1.0)
        return torch.where(steps > 0, share, torch.full_like(share, math.nan))

    def stacked_trace(self) -> dict[str, Tensor]:
        """(T, K, ...) time series of the traced envs over the T steps recorded (empty dict if none)."""
        t = self.t
        return {k: v[:t] for k, v in self.trace.items()} if t else {}


def run_trials(
    env: Any,
    policy: Callable,
    protocol: Protocol,
    trace_envs: Tensor | None = None,
    early_exit_interval: int = 50,
    progress: bool | None = None,
) -> TrialAccumulator:
    """`roll_out` of the protocol: `protocol.steps` steps recorded by a `TrialAccumulator`."""
    return roll_out(
        env, policy, protocol.steps, lambda e: TrialAccumulator(e, protocol, trace_envs), early_exit_interval, progress
    )
