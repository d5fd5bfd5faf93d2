"""Add a from-scratch run to the record of the recipe (sts_gym.tasks.g1_sts.eval.reproducibility), judged on its
final checkpoint.

    python sts_gym/tasks/g1_sts/scripts/record_run.py logs/g1_sts/<run> --evaluations <fresh draws>/evaluation*.json \\
        --c-evaluation <one draw>/evaluation_mujoco.json --card "NVIDIA H100 80GB HBM3" --commit <sha> \\
        --wall-minutes 9.4 [--runs-on-card 2]

Pools the evaluations' trials per lane (as one evaluation of all of them would), takes the C evaluation's success,
reads seed, envs and env steps from the run folder, and adds one entry to --record (default
resources/policies/g1_sts/reproducibility.json), replacing an entry of the same run. Every run of the recipe goes in,
failures too.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from pathlib import Path

from sts_gym import STS_GYM_ROOT
from sts_gym.tasks.g1_sts.eval.reproducibility import RecordError, add_entry, run_entry


def add_run_args(p: argparse.ArgumentParser, record: Path) -> None:
    """The flags that name a run and its evaluations (this script's and record_ablation.py's); `record`: --record's
    default."""
    p.add_argument("run", type=Path, help="the run folder (env_cfg.json, train_cfg.json, model_<it>.pt)")
    p.add_argument(
        "--evaluations",
        type=Path,
        nargs="+",
        required=True,
        help="evaluation*.json of the final checkpoint on fresh draws of the protocol",
    )
    p.add_argument("--c-evaluation", type=Path, default=None, help="its evaluation_mujoco.json on one of those draws")
    p.add_argument("--card", required=True, help="the GPU it trained on, as nvidia-smi names it")
    p.add_argument("--commit", required=True, help="the git commit it trained at")
    p.add_argument("--wall-minutes", type=float, required=True, help="launch to final checkpoint, minutes")
    p.add_argument(
        "--runs-on-card", type=int, default=1, help="how many trainings shared the GPU (1: it ran alone; default)"
    )
    p.add_argument("--record", type=Path, default=record, help=f"the record to add the run to (default: {record})")


def entry_of_args(args: argparse.Namespace) -> dict:
    """The record entry of `add_run_args`' flags; RecordError for a value it cannot be made from."""
    if not args.wall_minutes > 0:
        raise RecordError(f"--wall-minutes must be a positive number of minutes, got {args.wall_minutes}")
    if args.runs_on_card < 1:
        raise RecordError(f"--runs-on-card must be at least 1 (the run itself), got {args.runs_on_card}")
    return run_entry(
        args.run,
        args.evaluations,
        card=args.card,
        commit=args.commit,
        wall_minutes=args.wall_minutes,
        c_evaluation=args.c_evaluation,
        runs_on_card=args.runs_on_card,
    )


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(
        prog="record_run.py", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    add_run_args(p, Path(STS_GYM_ROOT) / "resources/policies/g1_sts/reproducibility.json")
    return record(p, p.parse_args(argv), entry_of_args)


def record(
    p: argparse.ArgumentParser, args: argparse.Namespace, entry_of: Callable[[argparse.Namespace], dict], **schema
) -> dict:
    """Make the entry of `args` with `entry_of` and add it to `args.record` (add_entry's `schema`); a RecordError is
    the script's one `error:` line (exit code 2)."""
    try:
        entry = entry_of(args)
        add_entry(args.record, entry, **schema)
    except RecordError as e:
        p.error(str(e))
    print(json.dumps(entry, indent=1))
    print(f"added to {args.record}")
    return entry


if __name__ == "__main__":
    main()
