"""Table 3: the full method and its four single-component ablations, evaluated with one protocol.

    python sts_gym/tasks/g1_sts/scripts/ablate.py --runs full=<run> cop_off=<run> ...      # evaluate given runs
    python sts_gym/tasks/g1_sts/scripts/ablate.py --train --max_iterations 3000            # train all, evaluate
    python sts_gym/tasks/g1_sts/scripts/ablate.py --train --variants full omega_off --runs full=<run>
                                                     # some given, some trained

A run is a run folder (its latest model_<it>.pt is used) or a checkpoint file. With --train, every variant
without a run is trained first through train.py (`--ablation <name>`, run name = the variant), one after the
other. Every variant is then evaluated with the same protocol and seed (the evaluate.py flags) into
<out>/ablation.json (one evaluate.py JSON per variant) and <out>/ablation.md (Table 3 layout).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import sts_gym.tasks  # noqa: F401  (registers the tasks)
from sts_gym.envs.mdp import metrics
from sts_gym.eval.rollout import default_resets
from sts_gym.tasks.g1_sts.eval.evaluator import check_lanes_exist, evaluate
from sts_gym.tasks.g1_sts.eval.protocol import add_protocol_args, check_protocol_args, protocol_from_args
from sts_gym.utils.checkpoints import write_texts_atomically
from sts_gym.utils.cli import add_common_args, exit_on_user_error
from sts_gym.utils.run_folders import (
    DEFAULT_LOG_ROOT,
    STS_GYM_ROOT_DIR,
    get_load_path,
    list_runs,
    require_writable_folder,
)
from sts_gym.utils.task_registry import task_registry

# variant -> (row name, removed component), in Table 3's order
VARIANTS = {
    "full": ("Full", "none (reference)"),
    "rise_frac_off": ("Rise-frac-off", "rise-fraction staging"),
    "cop_off": ("COP-off", "measured-COP shaping"),
    "schedule_off": ("Schedule-off", "progressive chair unlock"),
    "omega_off": ("Omega-off", "sagittal pitch-momentum"),
}
TRAIN_SCRIPT = Path(STS_GYM_ROOT_DIR) / "sts_gym" / "scripts" / "train.py"


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_common_args(p)
    add_protocol_args(p)
    g = p.add_argument_group("ablation")
    g.add_argument(
        "--variants",
        nargs="+",
        default=list(VARIANTS),
        choices=list(VARIANTS),
        help="variants in the table (default: all five)",
    )
    g.add_argument(
        "--runs",
        nargs="+",
        default=[],
        metavar="VARIANT=PATH",
        help="a run folder or checkpoint per variant, e.g. full=logs/g1_sts/2025-01-01_00-00-00",
    )
    g.add_argument("--train", action="store_true", help="train the variants that have no --runs entry")
    args = p.parse_args(argv)
    check_protocol_args(p, args)
    runs = {}
    for item in args.runs:
        name, sep, path = item.partition("=")
        if not sep or not path:
            p.error(f"--runs entries are VARIANT=PATH, got {item!r}")
        if name not in VARIANTS:
            p.error(f"--runs: unknown variant {name!r}; choose from {', '.join(VARIANTS)}")
        runs[name] = path
    args.run_paths = runs
    missing = [v for v in args.variants if v not in runs]
    if missing and not args.train:
        p.error(f"no run for {', '.join(missing)}: pass --runs {missing[0]}=<run folder>, or --train to train them")
    return args


def checkpoint_of(path: str | Path) -> Path:
    """A checkpoint file as is; a run folder -> its latest model_<it>.pt (FileNotFoundError naming the folder)."""
    path = Path(path).expanduser().resolve()
    if path.is_file():
        return path
    if path.is_dir():
        return Path(get_load_path(str(path.parent), str(path), -1))
    raise FileNotFoundError(f"run or checkpoint not found: {path}")


def train_variant(variant: str, args: argparse.Namespace) -> Path:
    """Train one variant with train.py in a child process; returns its run folder."""
    _, train_cfg = task_registry.get_cfgs(args.task)
    experiment = args.experiment_name or train_cfg.runner.experiment_name
    exp_dir = Path(args.logdir or DEFAULT_LOG_ROOT) / experiment
    before = set(list_runs(str(exp_dir))) if exp_dir.is_dir() else set()
    cmd = [
        sys.executable,
        str(TRAIN_SCRIPT),
        "--task",
        args.task,
        "--headless",
        "--run_name",
        variant,
        "--logdir",
        str(args.logdir or DEFAULT_LOG_ROOT),
    ]
    if variant != "full":
        cmd += ["--ablation", variant]
    for flag in ("num_envs", "max_iterations", "seed", "device", "experiment_name"):
        value = getattr(args, flag)
        if value is not None:
            cmd += [f"--{flag}", str(value)]
    print(f"[ablate] training {variant}: {' '.join(cmd)}", flush=True)
    subprocess.run(cmd, check=True)
    new = sorted(set(list_runs(str(exp_dir))) - before)
    mine = [r for r in new if r.endswith(f"_{variant}")]
    if not mine:
        raise RuntimeError(f"training {variant} finished but no new run folder ending in _{variant} is in {exp_dir}")
    return exp_dir / mine[-1]


def main(argv: list[str] | None = None) -> dict:
    args = parse_args(argv)
    # Before any variant is trained or evaluated: the task, the lanes and the output folder.
    task_registry.get_cfgs(args.task)
    if not args.seat_heights:
        check_lanes_exist(args.task, args.lanes, args.overrides)
    out = Path(args.out) if args.out else Path(args.logdir or DEFAULT_LOG_ROOT) / "ablation"
    require_writable_folder(out, "--out")
    runs = dict(args.run_paths)
    for v in args.variants:
        if v not in runs:
            runs[v] = str(train_variant(v, args))
    _, train_cfg = task_registry.get_cfgs(args.task)
    resets = args.resets or default_resets(args.device)
    seed = args.seed if args.seed is not None else int(train_cfg.seed)
    results, rows = {}, {}
    for v in args.variants:
        ckpt = checkpoint_of(runs[v])
        label, removed = VARIANTS[v]
        print(f"[ablate] evaluating {v}: {ckpt}", flush=True)
        res = evaluate(
            ckpt,
            task=args.task,
            lanes=args.lanes,
            resets=resets,
            seat_heights=args.seat_heights,
            protocol=protocol_from_args(args),
            backend=args.backend,
            device=args.device,
            seed=seed,
            progress=False if args.no_progress else None,
        )
        results[v] = {"run": str(runs[v]), "removed_component": removed, **res.to_json(label)}
        rows[label if v == "full" else f"{label} (no {removed})"] = res.overall
    table = metrics.markdown_table(rows)
    out.mkdir(parents=True, exist_ok=True)
    data = {"schema": "sts_gym.ablation/1", "variants": results, "table_markdown": table}
    write_texts_atomically(
        {out / "ablation.json": json.dumps(data, indent=2, allow_nan=False), out / "ablation.md": table + "\n"}
    )
    print(table)
    print(f"[ablate] wrote {out / 'ablation.json'} and {out / 'ablation.md'}")
    return data


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    with exit_on_user_error():
        main()
