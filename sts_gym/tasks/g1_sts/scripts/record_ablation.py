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
from sts_gym.tasks.g1_sts.eval.reproducibility import RecordError, add_entry, run_entry
from sts_gym.tasks.g1_sts.scripts.ablate import VARIANTS

SCHEMA = "sts_gym.table3/1"


def ablation_of(run: Path, named: str | None) -> str:
    """`named`, else the `--ablation` the run was trained with (args.json; none: "full")."""
    if named is not None:
        return named
    args_file = run / "args.json"
    if not args_file.is_file():
        raise RecordError(f"{run} has no args.json to read its ablation from: name it with --ablation")
    return json.loads(args_file.read_text()).get("ablation") or "full"


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(
        prog="record_ablation.py", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("run", type=Path, help="the run folder (env_cfg.json, train_cfg.json, model_<it>.pt)")
    p.add_argument("--evaluations", type=Path, nargs="+", required=True, help="its final checkpoint's fresh draws")
    p.add_argument("--c-evaluation", type=Path, default=None, help="its evaluation_mujoco.json on one of those draws")
    p.add_argument("--ablation", choices=list(VARIANTS), default=None, help="the variant (default: from args.json)")
    p.add_argument("--card", required=True, help="the GPU it trained on, as nvidia-smi names it")
    p.add_argument("--commit", required=True, help="the git commit it trained at")
    p.add_argument("--wall-minutes", type=float, required=True, help="launch to final checkpoint, minutes")
    p.add_argument("--runs-on-card", type=int, default=1, help="how many trainings shared the GPU (default 1)")
    p.add_argument("--record", type=Path, default=Path(STS_GYM_ROOT) / "resources/ablations/table3.json")
    args = p.parse_args(argv)
    if not args.wall_minutes > 0:
        p.error(f"--wall-minutes must be a positive number of minutes, got {args.wall_minutes}")
    if args.runs_on_card < 1:
        p.error(f"--runs-on-card must be at least 1 (the run itself), got {args.runs_on_card}")
    try:
        ablation = ablation_of(args.run, args.ablation)
        if ablation not in VARIANTS:
            raise RecordError(f"{args.run} was trained with --ablation {ablation!r}, not one of {', '.join(VARIANTS)}")
        entry = run_entry(
            args.run,
            args.evaluations,
            card=args.card,
            commit=args.commit,
            wall_minutes=args.wall_minutes,
            c_evaluation=args.c_evaluation,
            runs_on_card=args.runs_on_card,
        )
        entry = {"ablation": ablation, **entry}
        add_entry(args.record, entry, schema=SCHEMA)
    except RecordError as e:
        p.error(str(e))
    print(json.dumps(entry, indent=1))
    print(f"added to {args.record}")
    return entry


if __name__ == "__main__":
    main()
