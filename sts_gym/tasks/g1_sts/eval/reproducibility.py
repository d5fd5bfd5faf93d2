"""The record of from-scratch runs (`resources/policies/<task>/reproducibility.json`): one entry per run.

An entry says what was run (seed, commit, the `--set` overrides it was launched with, card, how many runs shared the
card, envs, env steps, wall time from launch to the final checkpoint) and how its final checkpoint did: the pooled
figures of its fresh-draw evaluations (the paper's protocol; all on one simulator and device, which the entry names)
and the success of its MuJoCo C evaluation.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch

from sts_gym.envs.mdp.metrics import summarise
from sts_gym.utils.checkpoints import atomic_write
from sts_gym.utils.errors import UserError

SCHEMA = "sts_gym.reproducibility/1"
POOLED = {
    "success_pct": "success_pct",
    "falls_pct": "fall_pct",
    "t_stand_s": "t_stand_s",
    "energy_J": "energy_J",
    "S_q": "S_q",
    "action_jitter": "action_jitter",
    "dof_jitter": "dof_jitter",
    "S_tau": "S_tau",
}
# The per-trial columns the pooled means are taken over (trials not terminated early, as the protocol does).
MEAN_COLUMNS = ("t_stand_s", "energy_J", "S_q", "action_jitter", "dof_jitter", "S_tau")


class RecordError(UserError, ValueError):
    """An input the record cannot be made from (a missing file, evaluations of other checkpoints)."""


def _read_json(path: str | Path) -> dict[str, Any]:
    try:
        with open(path) as f:
            return json.load(f)
    except FileNotFoundError:
        raise RecordError(f"{path} does not exist") from None
    except (OSError, json.JSONDecodeError) as e:
        raise RecordError(f"{path} cannot be read as JSON ({e})") from None


def pooled_figures(evaluations: Sequence[dict[str, Any]]) -> dict[str, float]:
    """The protocol's figures over the trials of several evaluations of one checkpoint, pooled per lane as one
    evaluation of all their trials would report them; ``trials`` is their number."""
    if not evaluations:
        raise RecordError("no evaluation to pool")
    shas = {e.get("checkpoint_sha256") for e in evaluations}
    if len(shas) != 1:
        raise RecordError("the evaluations are of different checkpoints (checkpoint_sha256 differs)")

    def column(e: dict[str, Any], key: str) -> torch.Tensor:  # evaluation files write NaN as null
        return torch.tensor([math.nan if v is None else float(v) for v in e["trials"][key]], dtype=torch.float64)

    missing = sorted({k for e in evaluations for k in MEAN_COLUMNS if k not in e["trials"]})
    if missing:
        raise RecordError(f"the evaluations' trials lack {', '.join(missing)}: re-run evaluate.py to rewrite them")
    cat = {k: torch.cat([column(e, k) for e in evaluations]) for k in ("lane", "terminated", "success", *MEAN_COLUMNS)}
    num_lanes = max(len(e["lane_heights"]) for e in evaluations)
    overall = summarise(
        {k: cat[k] for k in MEAN_COLUMNS},
        cat["lane"],
        cat["terminated"].bool(),
        cat["success"].bool(),
        num_lanes,
    )["overall"]
    out: dict[str, Any] = {name: float(overall[key]) for name, key in POOLED.items()}
    out = {k: None if math.isnan(v) else v for k, v in out.items()}  # e.g. t_stand when no trial stood
    out["trials"] = int(cat["lane"].numel())
    return out


def run_entry(
    run_dir: str | Path,
    evaluations: Sequence[str | Path],
    *,
    card: str,
    commit: str,
    wall_minutes: float,
    c_evaluation: str | Path | None = None,
    runs_on_card: int = 1,
) -> dict[str, Any]:
    """One record entry for the run in `run_dir`, judged on its final checkpoint's `evaluations`. `runs_on_card`:
    how many trainings shared its GPU (the wall time is the run's own only when 1). The `--set` overrides come from
    the run's args.json (train.py writes it); a run folder without one records them as unknown (None)."""
    run_dir = Path(run_dir)
    env_cfg, train_cfg = (_read_json(run_dir / name) for name in ("env_cfg.json", "train_cfg.json"))
    if not (isinstance(runs_on_card, int) and runs_on_card >= 1):
        raise RecordError(f"runs_on_card must be a whole number >= 1, got {runs_on_card!r}")
    overrides = _read_json(run_dir / "args.json").get("overrides", []) if (run_dir / "args.json").exists() else None
    evals = [_read_json(p) for p in evaluations]
    sims = {(e.get("backend"), e.get("device_name")) for e in evals}
    if len(sims) != 1:
        raise RecordError(f"the evaluations ran on different simulators or devices {sorted(map(str, sims))}")
    ((backend, device_name),) = sims
    iterations = {int(e["checkpoint_iteration"]) for e in evals}
    if len(iterations) != 1:
        raise RecordError(f"the evaluations are of different iterations {sorted(iterations)}")
    final = max((int(p.stem.split("_")[1]) for p in run_dir.glob("model_*.pt")), default=None)
    (iteration,) = iterations
    if final is not None and iteration != final:
        raise RecordError(f"the evaluations are of iteration {iteration}, the run's final checkpoint is {final}")
    num_envs = int(env_cfg["env"]["num_envs"])
    steps_per_env = int(train_cfg["runner"]["num_steps_per_env"])
    entry: dict[str, Any] = {
        "run": run_dir.name,
        "seed": int(train_cfg.get("seed", env_cfg.get("seed"))),
        "commit": commit,
        "overrides": overrides,
        "card": card,
        "runs_on_card": runs_on_card,
        "num_envs": num_envs,
        "iterations": iteration + 1,
        "env_steps": (iteration + 1) * steps_per_env * num_envs,
        "wall_minutes": round(float(wall_minutes), 2),
        "evaluation_backend": backend,  # "warp" (MuJoCo Warp) or "mujoco" (MuJoCo C)
        "evaluation_device": device_name,
        "evaluation_seeds": [int(e["seed"]) for e in evals],
        **pooled_figures(evals),
        "c_success_pct": None,  # no MuJoCo C evaluation given
    }
    if c_evaluation is not None:
        c = _read_json(c_evaluation)
        if c.get("checkpoint_sha256") != evals[0].get("checkpoint_sha256"):
            raise RecordError(f"{c_evaluation} is of another checkpoint than the evaluations")
        entry["c_success_pct"] = float(c["summary"]["overall"]["success_pct"])
    return entry


def add_entry(record: str | Path, entry: dict[str, Any], schema: str = SCHEMA) -> dict[str, Any]:
    """Add `entry` to the record file (made with `schema` if missing), replacing an entry of the same run; written
    atomically. A file of another schema is refused."""
    record = Path(record)
    data = _read_json(record) if record.exists() else {"schema": schema, "runs": []}
    if data.get("schema") != schema:
        raise RecordError(f"{record} is a {data.get('schema')!r} record, not {schema!r}: name the right file")
    data["runs"] = [r for r in data["runs"] if r.get("run") != entry["run"]] + [entry]
    data["runs"].sort(key=lambda r: (r.get("commit", ""), r.get("seed", 0)))
    os.makedirs(record.parent, exist_ok=True)
    with atomic_write(record, text=True) as f:
        json.dump(data, f, indent=1, allow_nan=False)
        f.write("\n")
    return data
