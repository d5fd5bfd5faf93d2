"""What one evaluation produced (`EvalResult`) and its files: `<stem>.json` (schema `SCHEMA`) and `<stem>.md`
(`sts_gym.eval.output.write_report` writes any report's two files)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from torch import Tensor

from sts_gym.envs.mdp import metrics
from sts_gym.eval.output import json_safe, write_report
from sts_gym.tasks.g1_sts.eval.trials import (
    BALANCE_PARTS,
    FAILURE_CAUSES,
    FELL_AFTER_GATE,
    FELL_BEFORE_GATE,
    NEVER_REACHED_GATE,
    UNBALANCED,
    Protocol,
)

SCHEMA = "sts_gym.evaluation/1"


@dataclass
class EvalResult:
    """Everything one evaluation produced; `to_json()` is what the CLI writes."""

    summary: dict
    per_trial: dict[str, Tensor]
    lane: Tensor
    pose_index: Tensor
    seat_height: Tensor
    terminated: Tensor
    success: Tensor
    steps: Tensor
    lane_heights: list[float]
    trace: dict[str, Tensor] = field(default_factory=dict)
    trace_envs: list[int] = field(default_factory=list)
    # {joint: share of all trial steps past its range}, largest first, joints that never left it left out
    joints_past_range: dict[str, float] = field(default_factory=dict)
    # {joint: share of the rising steps of the trials that reached the gate with its action at the clip}, largest
    # first (`TrialAccumulator.joints_at_clip_rising`); empty if none rose to the gate
    joints_at_clip_rising: dict[str, float] = field(default_factory=dict)
    # {joint: share of the standing steps at the edge of its reach, within `edge_rad` of a stop}, largest first,
    # joints never there left out (`TrialAccumulator.joints_at_edge_standing`); empty if none stood
    joints_at_edge_standing: dict[str, float] = field(default_factory=dict)
    edge_rad: float = math.nan
    # why our successes fail the released evaluator's test (`trials.released_test_failures`); empty if not computed
    released_test: dict = field(default_factory=dict)
    # why the trials that are not successes fail (`trials.failure_causes`): per trial a cause (None for a success)
    # and, for an unbalanced one, the parts of the test it broke; and the counts. Empty if not computed.
    failure: list = field(default_factory=list)
    unbalanced_parts: list = field(default_factory=list)
    failures: dict = field(default_factory=dict)
    meta: dict = field(default_factory=dict)
    env_info: dict = field(default_factory=dict, repr=False)  # what the figures need from the env (not saved)

    @property
    def overall(self) -> dict:
        return self.summary["overall"]

    def table_rows(self, name: str = "Full") -> dict[str, dict]:
        rows = {name: self.overall}
        for lane, row in self.summary["lanes"].items():
            rows[f"lane {lane} (seat {self.lane_heights[int(lane)]:.3f} m)"] = row
        return rows

    def markdown(self, name: str = "Full") -> str:
        notes = []
        released = self.overall.get("success_released_test_pct")
        if released is not None:
            lanes = " / ".join(f"{r['success_released_test_pct']:.0f}" for r in self.summary["lanes"].values())
            notes.append(
                f"Success by the paper's released evaluator's test (trunk tilt from the pelvis, capture point "
                f"inside the support polygon): {released:.1f}% (per lane {lanes})" + self._released_why()
            )
        why = self._failures_note()
        if why:
            notes.append(why)
        if self.joints_past_range:
            shares = ", ".join(f"{j} {100 * v:.1f}%" for j, v in self.joints_past_range.items())
            notes.append(
                f"Steps past the joint's range (share of all trial steps; S_q counts a step with any): {shares}"
            )
        rise = self._rise_note()
        if rise:
            notes.append(rise)
        named = {j: v for j, v in self.joints_at_edge_standing.items() if v >= self.EDGE_NOTE_MIN}
        if named:
            notes.append(
                f"Standing (from the head's first pass of the gate), joints at the edge of their reach (within "
                f"{self.edge_rad:.2f} rad of a stop, where the PD targets end) in this share of the steps: "
                + ", ".join(f"{j} {100 * v:.0f}%" for j, v in named.items())
            )
        table = metrics.markdown_table(self.table_rows(name))
        return "\n\n".join([table.rstrip(), *notes])

    CLIP_NOTE_MIN = 0.25  # joints at the clip in at least this share of the rising steps are named in the note
    EDGE_NOTE_MIN = 0.05  # joints at the edge of their reach in at least this share of the standing steps: named

    def _rise_note(self) -> str:
        o = self.overall
        start, rise = o.get("t_rise_start_s"), o.get("rise_s")
        if start is None or rise is None or not (math.isfinite(start) and math.isfinite(rise)):
            return ""
        lanes = " / ".join(f"{r['t_rise_start_s']:.2f} + {r['rise_s']:.2f}" for r in self.summary["lanes"].values())
        cm = 100 * self.meta.get("protocol", {}).get("rise_start_m", Protocol.rise_start_m)
        text = (
            f"t_stand in two parts (means, seconds): until the head is {cm:g} cm above its seated start "
            f"{start:.2f}, then to the gate {rise:.2f} (per lane: {lanes})"
        )
        named = {j: v for j, v in self.joints_at_clip_rising.items() if v >= self.CLIP_NOTE_MIN}
        if named:
            text += (
                "; rising, the action is at the clip (the delta law's most) in this share of the steps: "
                + ", ".join(f"{j} {100 * v:.0f}%" for j, v in named.items())
            )
        return text

    def _failures_note(self) -> str:
        f = self.failures
        if not f:
            return ""
        failed = sum(f[c] for c in FAILURE_CAUSES)
        if not failed:
            return "Every trial is a success."
        fell = f[FELL_BEFORE_GATE] + f[FELL_AFTER_GATE]
        parts = f["unbalanced_parts"]
        p = self.meta.get("protocol", {})
        limits = {
            "head_low": "head at or below the gate",
            "com_fast": f"COM speed at or above {p.get('com_speed_max', Protocol.com_speed_max):g} m/s",
            "tilted": f"trunk tilt at or above {p.get('trunk_tilt_max', Protocol.trunk_tilt_max):g} rad",
        }
        text = (
            f"Why the {failed} trials that are not successes fail: {fell} fell ({f[FELL_BEFORE_GATE]} before their "
            f"head first reached the gate, {f[FELL_AFTER_GATE]} after), {f[NEVER_REACHED_GATE]} ran to the end "
            f"without reaching it, {f[UNBALANCED]} stood but were not balanced through the final second"
        )
        if f[UNBALANCED]:
            text += (
                " ("
                + ", ".join(f"{limits[k]} in {parts[k]}" for k in BALANCE_PARTS)
                + " at some step of it; a trial can count under several)"
            )
        return text

    def _released_why(self) -> str:
        r = self.released_test
        if not r or not r["our_successes"]:
            return ""
        spread = r["pelvis_tilt_final_max_of_ours_rad"]
        return (
            f"; of our {r['our_successes']} successes, {r['ours_failing_tilt']} fail its tilt limit of "
            f"{r['tilt_max_rad']:g} rad (the final second's largest pelvis tilt: median {spread['median']:.2f}, "
            f"{spread['min']:.2f}-{spread['max']:.2f} rad) and {r['ours_failing_capture_point']} its capture point"
        )

    def to_json(self, name: str = "Full") -> dict:
        trials = {
            "lane": self.lane.tolist(),
            "pose_index": self.pose_index.tolist(),
            "seat_height": self.seat_height.tolist(),
            "terminated": self.terminated.tolist(),
            "success": self.success.tolist(),
            "steps": self.steps.tolist(),
            **{k: v.tolist() for k, v in self.per_trial.items()},
        }
        if self.failures:
            trials["failure"] = list(self.failure)
            trials["unbalanced_parts"] = list(self.unbalanced_parts)
        out = {
            "schema": SCHEMA,
            **self.meta,
            "lane_heights": list(self.lane_heights),
            "summary": self.summary,
            "table_markdown": self.markdown(name),
            "joints_past_range": self.joints_past_range,
            "joints_at_clip_rising": self.joints_at_clip_rising,
            "joints_at_edge_standing": self.joints_at_edge_standing,
            "edge_rad": self.edge_rad,
            "released_test": self.released_test,
            "failures": self.failures,
            "trials": trials,
        }
        return json_safe(out)


def write_result(
    result: EvalResult, out_dir: str | Path, name: str = "Full", stem: str = "evaluation"
) -> tuple[Path, Path]:
    """`<out>/<stem>.json` and `<out>/<stem>.md`."""
    return write_report(result.to_json(name), result.markdown(name), out_dir, stem)
