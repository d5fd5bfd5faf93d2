"""Add a from-scratch run of Table 3 (the full method or one of its ablations) to the ablation record
(`resources/ablations/table3.json`), judged on its final checkpoint as `record_run.py` judges a run of the recipe.

    python sts_gym/tasks/g1_sts/scripts/record_ablation.py logs/g1_sts/<run> \\
        --evaluations <fresh draws>/evaluation*.json --c-evaluation <one draw>/evaluation_mujoco.json \\
        --card "NVIDIA H200" --commit <sha> --wall-minutes 17.8 --runs-on-card 3

The ablation is read from the run's args.json (train.py's `--ablation`; none: the full method) unless --ablation
names it. An entry holds the run, its ablation, seed, commit, card, env steps and wall time, and the pooled figures
of its evaluations (success, falls, action and DoF jitter, S_tau, S_q, energy, t_stand) beside its MuJoCo C
success; an entry of the same run is replaced. Every run goes in, failures too.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from sts_gym import STS_GYM_ROOT
from sts_gym.tasks.g1_sts.eval.reproducibility import RecordError
from sts_gym.tasks.g1_sts.scripts.ablate import VARIANTS
from sts_gym.tasks.g1_sts.scripts.record_run import add_run_args, entry_of_args, record

SCHEMA = "sts_gym.table3/1"


def ablation_of(args: argparse.Namespace) -> str:
    """--ablation, else the `--ablation` the run was trained with (its args.json; none: "full")."""
    if args.ablation is not None:
        return args.ablation
    args_file = args.run / "args.json"
    if not args_file.is_file():
        raise RecordError(f"{args.run} has no args.json to read its ablation from: name it with --ablation")
    ablation = json.loads(args_file.read_text()).get("ablation") or "full"
    if ablation not in VARIANTS:
        raise RecordError(f"{args.run} was trained with --ablation {ablation!r}, not one of {', '.join(VARIANTS)}")
    return ablation


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(
        prog="record_ablation.py", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    add_run_args(p, Path(STS_GYM_ROOT) / "resources/ablations/table3.json")
    p.add_argument("--ablation", choices=list(VARIANTS), default=None, help="the variant (default: from args.json)")
    return record(p, p.parse_args(argv), entry_of_ablation_args, schema=SCHEMA)


def entry_of_ablation_args(args: argparse.Namespace) -> dict:
    """record_run's entry of the run, its variant first."""
    return {"ablation": ablation_of(args), **entry_of_args(args)}


if __name__ == "__main__":
    main()
