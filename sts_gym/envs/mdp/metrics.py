"""Evaluation metrics of the paper (Sec. 3, Table 3) over batched trajectories.

The per-trial functions are the definitions: the evaluator computes the same figures as running sums
(`sts_gym.tasks.g1_sts.eval.trials.TrialAccumulator`, no stored trajectories), and tests/test_evaluator.py checks
it against these on traced rollouts, as tests/test_cop_warp.py checks the Warp hull kernel against
`sts_gym.envs.mdp.cop`.

Trajectories are time-first: ``(T, N, ...)`` with ``alive: (T, N) bool`` False after an env
terminated. Per-trial functions return ``(N,)`` tensors and do not sync; ``summarise`` and
``markdown_table`` are reporting code and return Python values.

Conventions:
    * jitters are per-step L1 norms averaged over alive steps;
    * ``S_tau`` / ``S_q`` are fractions of alive steps with *all* joints within limits;
    * a trial with no alive step gets NaN for the per-step averages.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import torch
from torch import Tensor

__all__ = [
    "METRIC_KEYS",
    "action_jitter",
    "balanced_success",
    "capture_point_inside_fraction",
    "dof_jitter",
    "energy",
    "joint_safety",
    "markdown_table",
    "summarise",
    "t_stand",
    "torque_safety",
]

METRIC_KEYS = (
    "success_pct",
    "fall_pct",
    "action_jitter",
    "dof_jitter",
    "S_tau",
    "S_q",
    "energy_J",
    "t_stand_s",
    "capture_inside",
)
# Per-trial metrics averaged over non-terminated trials only.
_MEAN_KEYS = METRIC_KEYS[2:]


def _masked_time_mean(x: Tensor, mask: Tensor) -> Tensor:
    """Mean of x (T, N) over T where mask; NaN where no step is selected."""
    m = mask.to(x.dtype)
    return (x * m).sum(dim=0) / m.sum(dim=0)


def action_jitter(actions: Tensor, alive: Tensor) -> Tensor:
    """(N,) mean over alive steps of ||a_t - a_{t-1}||_1, with a_{-1} = 0."""
    prev = torch.cat([torch.zeros_like(actions[:1]), actions[:-1]], dim=0)
    return _masked_time_mean((actions - prev).abs().sum(dim=-1), alive.bool())


def dof_jitter(q: Tensor, alive: Tensor, q_init: Tensor | None = None) -> Tensor:
    """(N,) mean over alive steps of ||q_t - q_{t-1}||_1 (rad).

    ``q_{-1} = q_init`` when given; otherwise step 0 has no predecessor and is left out of
    both the sum and the step count.
    """
    alive = alive.bool()
    if q_init is not None:
        prev = torch.cat([q_init.unsqueeze(0).to(q.dtype), q[:-1]], dim=0)
        return _masked_time_mean((q - prev).abs().sum(dim=-1), alive)
    step = (q[1:] - q[:-1]).abs().sum(dim=-1)
    return _masked_time_mean(step, alive[1:])


def torque_safety(tau_cmd: Tensor, limits: Tensor, alive: Tensor) -> Tensor:
    """(N,) S_tau: fraction of alive steps with every |commanded torque| <= its limit."""
    ok = (tau_cmd.abs() <= limits.to(tau_cmd)).all(dim=-1)
    return _masked_time_mean(ok.to(tau_cmd.dtype), alive.bool())


def joint_safety(q: Tensor, q_low: Tensor, q_high: Tensor, alive: Tensor, tol: float = 0.0) -> Tensor:
    """(N,) S_q: fraction of alive steps with every joint in [q_low - tol, q_high + tol]."""
    ok = ((q >= q_low.to(q) - tol) & (q <= q_high.to(q) + tol)).all(dim=-1)
    return _masked_time_mean(ok.to(q.dtype), alive.bool())


def energy(tau: Tensor, qdot: Tensor, dt: float, window_steps: int, alive: Tensor) -> Tensor:
    """(N,) energy (J): sum over joints and the first ``window_steps`` alive steps of |tau*qdot|*dt."""
    w = min(int(window_steps), tau.shape[0])
    power = (tau[:w] * qdot[:w]).abs().sum(dim=-1)  # (w, N)
    return (power * alive[:w].to(power.dtype)).sum(dim=0) * dt


def t_stand(head_h: Tensor, gate: float, dt: float, alive: Tensor | None = None) -> Tensor:
    """(N,) first time (s) the head reaches ``gate`` (>=); step t is at (t+1)*dt; NaN if never."""
    reached = head_h >= gate
    if alive is not None:
        reached = reached & alive.bool()
    first = reached.to(torch.uint8).argmax(dim=0)  # first True (0 if none)
    t = (first + 1).to(head_h.dtype) * dt
    return torch.where(reached.any(dim=0), t, torch.full_like(t, math.nan))


def balanced_success(
    head_h: Tensor,
    com_vel_xy: Tensor,
    trunk_tilt: Tensor,
    terminated: Tensor,
    gate: float,
    final_steps: int,
    speed_max: float = 0.15,
    tilt_max: float = 0.4,
) -> Tensor:
    """(N,) bool balanced success.

    Not terminated early and, at every one of the final ``final_steps`` steps:
    head > gate, ||v_com_xy|| < speed_max and |trunk tilt| < tilt_max.
    """
    s = slice(max(head_h.shape[0] - int(final_steps), 0), None)
    ok = ((head_h[s] > gate) & (com_vel_xy[s].norm(dim=-1) < speed_max) & (trunk_tilt[s].abs() < tilt_max)).all(dim=0)
    return ok & ~terminated.bool()


def capture_point_inside_fraction(inside: Tensor, alive: Tensor) -> Tensor:
    """(N,) fraction of alive steps with the capture point inside the support polygon."""
    return _masked_time_mean(inside.float(), alive.bool())


def _nanmean(x: Tensor) -> float:
    x = x.double()
    x = x[~torch.isnan(x)]
    return float(x.mean()) if x.numel() else math.nan


def summarise(
    per_trial: Mapping[str, Tensor],
    lane: Tensor,
    terminated: Tensor,
    success: Tensor,
    num_lanes: int,
    percentages: Mapping[str, Tensor] | None = None,
) -> dict:
    """Per-lane and overall table (reporting; host sync).

    ``success_pct`` / ``fall_pct``, and each ``percentages`` entry ({key: (N,) bool per trial}, reported under that
    key), are the share (%) of every trial of a lane; the other metrics
    (``per_trial`` keys, typically :data:`METRIC_KEYS` [2:]) are NaN-aware means over the
    trials that were not terminated early. ``overall`` is the NaN-aware mean of the per-lane
    figures over lanes that have trials. Lanes also carry ``n_trials``.

    Returns:
        ``{"lanes": {"0": {...}, ...}, "overall": {...}}`` of Python floats.
    """
    lane = lane.detach().long().cpu()
    term = terminated.detach().bool().cpu()
    flags = {"success_pct": success, "fall_pct": terminated, **(percentages or {})}
    flags = {k: v.detach().bool().cpu() for k, v in flags.items()}
    trials = {k: v.detach().cpu() for k, v in per_trial.items()}
    keys = list(_MEAN_KEYS) + [k for k in trials if k not in _MEAN_KEYS and k not in METRIC_KEYS]

    lanes: dict[str, dict[str, float]] = {}
    for l in range(num_lanes):
        sel = lane == l
        n = int(sel.sum())
        row: dict[str, float] = {"n_trials": float(n)}
        if n == 0:
            row.update({k: math.nan for k in (*flags, *keys)})
        else:
            row.update({k: 100.0 * float(f[sel].double().mean()) for k, f in flags.items()})
            kept = sel & ~term
            for k in keys:
                row[k] = _nanmean(trials[k][kept]) if k in trials else math.nan
        lanes[str(l)] = row

    present = [r for r in lanes.values() if r["n_trials"] > 0]
    overall: dict[str, float] = {"n_trials": float(sum(r["n_trials"] for r in present))}
    for k in (*flags, *keys):
        overall[k] = _nanmean(torch.tensor([r[k] for r in present], dtype=torch.float64))
    return {"lanes": lanes, "overall": overall}


_TABLE_COLUMNS = (
    ("Success (%)", "success_pct", "{:.1f}"),
    ("Fall (%)", "fall_pct", "{:.1f}"),
    ("Act. jit.", "action_jitter", "{:.3f}"),
    ("DoF jit.", "dof_jitter", "{:.3f}"),
    ("S_tau", "S_tau", "{:.2f}"),
    ("S_q", "S_q", "{:.3f}"),
    ("Energy (J)", "energy_J", "{:.1f}"),
    ("t_stand (s)", "t_stand_s", "{:.2f}"),
)


def markdown_table(rows: Mapping[str, Mapping]) -> str:
    """Markdown table laid out like the paper's Table 3.

    ``rows`` maps a run name to its ``overall`` dict (a full :func:`summarise` result is
    accepted too). Missing or NaN values print as N/A.
    """
    header = "| Run | " + " | ".join(c for c, _, _ in _TABLE_COLUMNS) + " |"
    sep = "|---|" + "---:|" * len(_TABLE_COLUMNS)
    lines = [header, sep]
    for name, r in rows.items():
        if "overall" in r and isinstance(r["overall"], Mapping):
            r = r["overall"]
        cells = []
        for _, key, fmt in _TABLE_COLUMNS:
            v = r.get(key)
            cells.append("N/A" if v is None or math.isnan(float(v)) else fmt.format(float(v)))
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)
