"""Two evaluations of the same trials, paired: which trials end differently, and whether that is chance.

Two `evaluation*.json` files from the same seed and protocol hold the same starting poses in the same order (the
lane and pose index of every trial), whatever the policy or the simulator. Paired, the question "does B stand more
often than A" is McNemar's: only the trials that stand with exactly one of the two count, and under no difference
each of them is a fair coin. `compare()` gives those counts with the exact two-sided p, the trials whose outcome
(stood, fell, neither) is the same in both (the sim-to-sim figure when A and B are one policy in two simulators),
per-lane success, and the paired change of t_stand over the trials both stand in. Where both files carry the
per-trial failure causes (evaluations written since they were added), the trials that stand with only one of the two
are also sorted by why they fail with the other.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sts_gym.tasks.g1_sts.eval.result import SCHEMA
from sts_gym.tasks.g1_sts.eval.trials import (
    FAILURE_CAUSES,
    FELL_AFTER_GATE,
    FELL_BEFORE_GATE,
    NEVER_REACHED_GATE,
    UNBALANCED,
)

OUTCOMES = ("stood", "fell", "neither")


class NotComparable(ValueError):
    """The two evaluations do not hold the same trials, so a paired comparison means nothing."""


def mcnemar_exact_p(only_a: int, only_b: int) -> float:
    """Exact two-sided McNemar p: twice the binomial tail of the smaller discordant count at p = 1/2, at most 1."""
    if only_a < 0 or only_b < 0:
        raise ValueError(f"discordant counts must be >= 0, got {only_a} and {only_b}")
    n, k = only_a + only_b, min(only_a, only_b)
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2.0**n
    return min(1.0, 2.0 * tail)


# The per-trial columns of evaluation.json that a comparison reads; `failure` (a cause from FAILURE_CAUSES, or null
# for a success) only where the file has it.
PAIRED_COLUMNS = ("lane", "pose_index", "success", "terminated", "t_stand_s")
CAUSE_COLUMN = "failure"


def load_evaluation(path: str | Path) -> dict[str, Any]:
    """An evaluation file written by `evaluate.py`, its `trials` cut to `PAIRED_COLUMNS` as numpy arrays (and
    `failure`, where present, as an object array); a clear error otherwise."""
    path = Path(path)
    if not path.is_file():
        raise NotComparable(f"{path}: no such file (give the evaluation*.json that evaluate.py wrote)")
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise NotComparable(f"{path}: not a JSON file ({e})") from None
    return paired_view(data, str(path))


def paired_view(data: Any, path: str) -> dict[str, Any]:
    """A copy of an evaluation's JSON (a file's, or `EvalResult.to_json()`; `data` is left as it is), its `trials` cut
    to what `compare` reads; `path` names it in messages and in the comparison."""
    if not isinstance(data, dict) or data.get("schema") != SCHEMA:
        found = data.get("schema") if isinstance(data, dict) else type(data).__name__
        raise NotComparable(
            f"{path}: not a sit-to-stand evaluation (schema {found!r}, expected {SCHEMA!r}); a push "
            f"sweep's evaluation_push.json has no chairs to pair"
        )
    trials = data.get("trials")
    missing = [k for k in PAIRED_COLUMNS if k not in (trials or {})]
    if missing:
        raise NotComparable(f"{path}: its trials lack {', '.join(missing)}")
    # Only the columns the pairing reads become arrays (others, such as `unbalanced_parts`, are ragged lists);
    # t_stand is null in the trials that never stood.
    paired = {
        k: np.array([np.nan if x is None else x for x in trials[k]], dtype=float)
        if k == "t_stand_s"
        else np.asarray(trials[k])
        for k in PAIRED_COLUMNS
    }
    if CAUSE_COLUMN in trials:
        causes = trials[CAUSE_COLUMN]
        unknown = sorted({str(c) for c in causes if c is not None and c not in FAILURE_CAUSES})
        if len(causes) != paired["lane"].size or unknown:
            raise NotComparable(
                f"{path}: its trials' {CAUSE_COLUMN!r} column is not one cause per trial "
                f"(length {len(causes)}, unknown causes {unknown}); re-run evaluate.py to rewrite it"
            )
        paired[CAUSE_COLUMN] = np.array(causes, dtype=object)
    return {**data, "trials": paired, "path": path}


def outcomes(trials: dict[str, np.ndarray]) -> np.ndarray:
    """Per trial: 0 stood (success), 1 fell (terminated), 2 neither (ran to the end without meeting the test)."""
    success, fell = trials["success"].astype(bool), trials["terminated"].astype(bool)
    return np.where(success, 0, np.where(fell, 1, 2))


@dataclass
class Comparison:
    a: str
    b: str
    num_trials: int
    success_pct: tuple[float, float]
    fall_pct: tuple[float, float]
    both_stand: int
    only_a: int
    only_b: int
    neither_stands: int
    mcnemar_p: float
    same_outcome: int
    outcome_table: list[list[int]]  # [A's outcome][B's outcome], in OUTCOMES order
    lanes: list[dict[str, Any]]
    t_stand_both: int
    t_stand_median_s: tuple[float, float]
    t_stand_paired_median_change_s: float
    # {"only_a": why B fails the trials that stand only with A, "only_b": why A fails those only B stands in}, each
    # a count per FAILURE_CAUSES; None unless both files carry the per-trial causes.
    discordant_causes: dict[str, dict[str, int]] | None = None

    def to_json(self) -> dict[str, Any]:
        return asdict(self)

    def markdown(self) -> str:
        a, b = self.a, self.b
        lines = [
            f"A: `{a}`",
            f"B: `{b}`",
            "",
            "| | A | B |",
            "|---|---:|---:|",
            f"| success (%) | {self.success_pct[0]:.2f} | {self.success_pct[1]:.2f} |",
            f"| falls (%) | {self.fall_pct[0]:.2f} | {self.fall_pct[1]:.2f} |",
            f"| t_stand, median over the {self.t_stand_both} trials both stand in (s) | "
            f"{self.t_stand_median_s[0]:.2f} | {self.t_stand_median_s[1]:.2f} |",
            "",
            f"Of {self.num_trials} paired trials: {self.both_stand} stand in both, {self.only_a} only with A, "
            f"{self.only_b} only with B, {self.neither_stands} in neither; exact McNemar p {self.mcnemar_p:.3g}. "
            f"{self.same_outcome} end the same way (stood, fell or neither) in both. Paired change of t_stand "
            f"(B - A, median): {self.t_stand_paired_median_change_s:+.2f} s.",
            *self._discordant_lines(),
            "",
            "| lane | seat (m) | trials | A success (%) | B success (%) | only A | only B | McNemar p |",
            "|---|---:|---:|---:|---:|---:|---:|---:|",
        ]
        for lane in self.lanes:
            lines.append(
                f"| {lane['lane']} | {lane['seat_height']:.3f} | {lane['trials']} | "
                f"{lane['success_pct'][0]:.1f} | {lane['success_pct'][1]:.1f} | {lane['only_a']} | "
                f"{lane['only_b']} | {lane['mcnemar_p']:.3g} |"
            )
        return "\n".join(lines)

    def _discordant_lines(self) -> list[str]:
        if self.discordant_causes is None:
            return []
        words = {
            FELL_BEFORE_GATE: "fell before the head first reached the gate",
            FELL_AFTER_GATE: "fell after it",
            NEVER_REACHED_GATE: "never reached it",
            UNBALANCED: "stood but not balanced through the final second",
        }
        out = []
        for key, n, stands, fails in (("only_a", self.only_a, "A", "B"), ("only_b", self.only_b, "B", "A")):
            if n:
                counts = self.discordant_causes[key]
                out.append(
                    f"Of the {n} trials that stand only with {stands}, with {fails}: "
                    + ", ".join(f"{counts[c]} {words[c]}" for c in FAILURE_CAUSES if counts[c])
                    + "."
                )
        return ["", " ".join(out)] if out else []


def _median_or_nan(x: np.ndarray) -> float:
    return float(np.median(x)) if x.size else math.nan


def compare(a: dict[str, Any], b: dict[str, Any]) -> Comparison:
    """Pair `a` and `b` (from `load_evaluation`) trial by trial; `NotComparable` unless they hold the same trials."""
    ta, tb = a["trials"], b["trials"]
    name_a, name_b = a.get("path", "A"), b.get("path", "B")
    heights_a, heights_b = a.get("lane_heights") or [], b.get("lane_heights") or []
    if len(heights_a) != len(heights_b) or not np.allclose(heights_a, heights_b, atol=1e-4):
        raise NotComparable(
            f"the chairs differ: seat heights {heights_a} in {name_a}, {heights_b} in {name_b}: "
            f"evaluate both with the same --lanes or --seat-heights"
        )
    if ta["lane"].shape != tb["lane"].shape:
        raise NotComparable(
            f"{name_a} has {ta['lane'].size} trials, {name_b} {tb['lane'].size}: evaluate both with "
            f"the same --lanes and --resets (and --seat-heights)"
        )
    differ = int(((ta["lane"] != tb["lane"]) | (ta["pose_index"] != tb["pose_index"])).sum())
    if differ:
        raise NotComparable(
            f"{differ} of {ta['lane'].size} trials start from another lane or pose in {name_b} than "
            f"in {name_a} (seeds {a.get('seed')} and {b.get('seed')}): evaluate both with the same "
            f"--seed, --lanes, --resets and --seat-heights"
        )
    steps_a, steps_b = (x.get("protocol", {}).get("steps") for x in (a, b))
    if steps_a != steps_b:
        raise NotComparable(
            f"{name_a} ran {steps_a} steps per trial, {name_b} {steps_b}: evaluate both with the same --steps"
        )

    oa, ob = outcomes(ta), outcomes(tb)
    sa, sb = oa == 0, ob == 0
    table = [[int(((oa == i) & (ob == j)).sum()) for j in range(3)] for i in range(3)]
    lanes = []
    for lane in np.unique(ta["lane"]):
        m = ta["lane"] == lane
        only_a, only_b = int((sa & ~sb & m).sum()), int((sb & ~sa & m).sum())
        lanes.append(
            {
                "lane": int(lane),
                "seat_height": float(heights_a[lane]) if lane < len(heights_a) else float("nan"),
                "trials": int(m.sum()),
                "success_pct": (100.0 * sa[m].mean(), 100.0 * sb[m].mean()),
                "only_a": only_a,
                "only_b": only_b,
                "mcnemar_p": mcnemar_exact_p(only_a, only_b),
            }
        )
    both = sa & sb
    t_a, t_b = ta["t_stand_s"][both], tb["t_stand_s"][both]
    ok = np.isfinite(t_a) & np.isfinite(t_b)
    t_a, t_b = t_a[ok], t_b[ok]
    only_a, only_b = int((sa & ~sb).sum()), int((sb & ~sa).sum())
    discordant = None
    if CAUSE_COLUMN in ta and CAUSE_COLUMN in tb:
        discordant = {
            key: {c: int(((causes == c) & mask).sum()) for c in FAILURE_CAUSES}
            for key, causes, mask in (("only_a", tb[CAUSE_COLUMN], sa & ~sb), ("only_b", ta[CAUSE_COLUMN], sb & ~sa))
        }
    return Comparison(
        a=name_a,
        b=name_b,
        num_trials=int(sa.size),
        success_pct=(100.0 * sa.mean(), 100.0 * sb.mean()),
        fall_pct=(100.0 * (oa == 1).mean(), 100.0 * (ob == 1).mean()),
        both_stand=int(both.sum()),
        only_a=only_a,
        only_b=only_b,
        neither_stands=int((~sa & ~sb).sum()),
        mcnemar_p=mcnemar_exact_p(only_a, only_b),
        same_outcome=int((oa == ob).sum()),
        outcome_table=table,
        lanes=lanes,
        t_stand_both=int(t_a.size),
        t_stand_median_s=(_median_or_nan(t_a), _median_or_nan(t_b)),
        t_stand_paired_median_change_s=_median_or_nan(t_b - t_a),
        discordant_causes=discordant,
    )
