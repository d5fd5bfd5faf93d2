"""A run's TensorBoard scalars as a per-iteration table (CSV), for committing next to a checkpoint."""

from __future__ import annotations

import csv
import math
import statistics
from pathlib import Path


def read_scalars(run_dir: str | Path) -> dict[str, dict[int, float]]:
    """{tag: {iteration: value}} of every scalar in the run's event files (the latest value per step)."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    run_dir = Path(run_dir)
    if not any(run_dir.glob("events.out.tfevents.*")):
        raise FileNotFoundError(f"no TensorBoard event file in {run_dir}")
    acc = EventAccumulator(str(run_dir), size_guidance={"scalars": 0})
    acc.Reload()
    return {tag: {e.step: float(e.value) for e in acc.Scalars(tag)} for tag in acc.Tags()["scalars"]}


def write_curves_csv(run_dir: str | Path, path: str | Path, tags: list[str] | None = None) -> Path:
    """One row per iteration, one column per scalar tag (all of them by default; time-indexed tags left out)."""
    scalars = read_scalars(run_dir)
    names = sorted(t for t in scalars if not t.endswith("/time")) if tags is None else tags
    steps = sorted({s for t in names for s in scalars.get(t, {})})
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    with open(tmp, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["iteration", *names])
        for s in steps:
            w.writerow([s, *(_fmt(scalars.get(t, {}).get(s)) for t in names)])
    tmp.replace(path)
    return path


def _fmt(v: float | None) -> str:
    return "" if v is None or not math.isfinite(v) else f"{v:.6g}"


def median_between(values: dict[int, float], first: int, last: int) -> float | None:
    """Median of the values at iterations first..last (inclusive), None if there are none."""
    picked = [v for s, v in values.items() if first <= s <= last]
    return statistics.median(picked) if picked else None
