"""Table 3: the full method and its four single-component ablations, evaluated with one protocol.

    python sts_gym/tasks/g1_sts/scripts/ablate.py --runs full=<run> cop_off=<run> ...      # evaluate given runs
    python sts_gym/tasks/g1_sts/scripts/ablate.py --runs full=<s1> full=<s2> cop_off=<s1> cop_off=<s2> \\
        --seed 2 --resets 200                        # two seeds a variant, on 1600 fresh trials
    python sts_gym/tasks/g1_sts/scripts/ablate.py --train --max_iterations 3000            # train all, evaluate
    python sts_gym/tasks/g1_sts/scripts/ablate.py --train --train-seeds 1 2 --variants full omega_off
    python sts_gym/tasks/g1_sts/scripts/ablate.py --train --variants full omega_off --runs full=<run>
                                                     # some given, some trained

A run is a run folder (its latest model_<it>.pt is used) or a checkpoint file; a variant may have several (one a
training seed). With --train, every variant without a run is trained first through train.py (`--ablation <name>`,
run name = the variant and the seed), once for each of --train-seeds, one after the other. Every run is then
evaluated with the same protocol and seed (the evaluate.py flags), so all of them meet the same starting poses, into
<out>/ablation.json (one evaluate.py JSON per run), <out>/ablation.md (Table 3 layout, a row a run) and, for every
ablation run, a paired comparison against the full method's run of the same training seed (the first full run
where no seed matches): the trials that stand only with one of them and the exact McNemar p. `--set` applies to the
evaluated env, e.g. `--backend mujoco --set sim.dt=0.002 --set sim.substeps=10` for MuJoCo C at the paper's step.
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
from sts_gym.tasks.g1_sts.eval.compare import compare, paired_view
from sts_gym.tasks.g1_sts.eval.evaluator import check_lanes_exist
from sts_gym.tasks.g1_sts.eval.protocol import add_protocol_args, check_protocol_args, evaluate_as_asked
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
        help="a run folder or checkpoint of a variant, e.g. full=logs/g1_sts/2025-01-01_00-00-00; a variant given "
        "more than once has several runs (seeds)",
    )
    g.add_argument("--train", action="store_true", help="train the variants that have no --runs entry")
    g.add_argument(
        "--train-seeds",
        type=int,
        nargs="+",
        default=None,
        metavar="S",
        help="with --train: train each missing variant once per seed (default: the task's training seed)",
    )
    args = p.parse_args(argv)
    check_protocol_args(p, args)
    runs: dict[str, list[str]] = {}
    for item in args.runs:
        name, sep, path = item.partition("=")
        if not sep or not path:
            p.error(f"--runs entries are VARIANT=PATH, got {item!r}")
        if name not in VARIANTS:
            p.error(f"--runs: unknown variant {name!r}; choose from {', '.join(VARIANTS)}")
        runs.setdefault(name, []).append(path)
    if args.train_seeds is not None and not args.train:
        p.error("--train-seeds is for --train: pass --train too, or leave --train-seeds out")
    if args.train_seeds is not None and len(set(args.train_seeds)) != len(args.train_seeds):
        p.error(f"--train-seeds repeats a seed: {args.train_seeds}")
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


def training_seed(ckpt: Path) -> int | None:
    """The seed the checkpoint's run trained with (its train_cfg.json beside it), or None where none is saved."""
    cfg = ckpt.parent / "train_cfg.json"
    try:
        seed = json.loads(cfg.read_text()).get("seed")
    except (OSError, json.JSONDecodeError):
        return None
    return None if seed is None else int(seed)


def train_variant(variant: str, args: argparse.Namespace, seed: int | None) -> Path:
    """Train one variant with train.py in a child process (seed None: the task's); returns its run folder."""
    _, train_cfg = task_registry.get_cfgs(args.task)
    experiment = args.experiment_name or train_cfg.runner.experiment_name
    exp_dir = Path(args.logdir or DEFAULT_LOG_ROOT) / experiment
    before = set(list_runs(str(exp_dir))) if exp_dir.is_dir() else set()
    run_name = variant if seed is None else f"{variant}_s{seed}"
    cmd = [
        sys.executable,
        str(TRAIN_SCRIPT),
        "--task",
        args.task,
        "--headless",
        "--run_name",
        run_name,
        "--logdir",
        str(args.logdir or DEFAULT_LOG_ROOT),
    ]
    if variant != "full":
        cmd += ["--ablation", variant]
    if seed is not None:
        cmd += ["--seed", str(seed)]
    for flag in ("num_envs", "max_iterations", "device", "experiment_name"):
        value = getattr(args, flag)
        if value is not None:
            cmd += [f"--{flag}", str(value)]
    print(f"[ablate] training {variant}: {' '.join(cmd)}", flush=True)
    subprocess.run(cmd, check=True)
    new = sorted(set(list_runs(str(exp_dir))) - before)
    mine = [r for r in new if r.endswith(f"_{run_name}")]
    if not mine:
        raise RuntimeError(f"training {run_name} finished but no new run folder ending in _{run_name} is in {exp_dir}")
    return exp_dir / mine[-1]


def main(argv: list[str] | None = None) -> dict:
    args = parse_args(argv)
    # Before any variant is trained or evaluated: the task, the lanes and the output folder.
    task_registry.get_cfgs(args.task)
    if not args.seat_heights:
        check_lanes_exist(args.task, args.lanes, args.overrides)
    out = Path(args.out) if args.out else Path(args.logdir or DEFAULT_LOG_ROOT) / "ablation"
    require_writable_folder(out, "--out")
    runs = {v: list(paths) for v, paths in args.run_paths.items()}
    for v in args.variants:
        if v not in runs:
            runs[v] = [str(train_variant(v, args, s)) for s in (args.train_seeds or [None])]
    _, train_cfg = task_registry.get_cfgs(args.task)
    resets = args.resets or default_resets(args.device)
    seed = args.seed if args.seed is not None else int(train_cfg.seed)
    results: dict[str, list[dict]] = {}
    rows = {}
    for v in args.variants:
        label, removed = VARIANTS[v]
        name = label if v == "full" else f"{label} (no {removed})"
        ckpts = [checkpoint_of(path) for path in runs[v]]
        seeds = [training_seed(c) for c in ckpts]
        for k, (path, ckpt, train_seed) in enumerate(zip(runs[v], ckpts, seeds)):
            print(f"[ablate] evaluating {v} (training seed {train_seed}): {ckpt}", flush=True)
            res = evaluate_as_asked(ckpt, args, seed, resets)
            entry = {"run": str(path), "training_seed": train_seed, "removed_component": removed}
            results.setdefault(v, []).append({**entry, **res.to_json(label)})
            # a row a run: named by its training seed where that tells the variant's runs apart
            unique = train_seed is not None and seeds.count(train_seed) == 1
            rows[name if len(ckpts) == 1 else f"{name}, {f'seed {train_seed}' if unique else f'run {k + 1}'}"] = (
                res.overall
            )
    paired = paired_against_full(results)
    table = metrics.markdown_table(rows)
    report = table + ("\n\n" + paired_markdown(paired) if paired else "")
    out.mkdir(parents=True, exist_ok=True)
    data = {"schema": "sts_gym.ablation/2", "variants": results, "paired": paired, "table_markdown": report}
    write_texts_atomically(
        {out / "ablation.json": json.dumps(data, indent=2, allow_nan=False), out / "ablation.md": report + "\n"}
    )
    print(report)
    print(f"[ablate] wrote {out / 'ablation.json'} and {out / 'ablation.md'}")
    return data


def paired_against_full(results: dict[str, list[dict]]) -> list[dict]:
    """Each ablation run against the full method's run of the same training seed (the first full run where none
    matches), trial by trial: every run met the same starting poses."""
    fulls = [paired_view(f, f["run"]) for f in results.get("full", [])]
    if not fulls:
        return []
    out = []
    for v, evaluations in results.items():
        if v == "full":
            continue
        for e in evaluations:
            full = next((f for f in fulls if f["training_seed"] == e["training_seed"]), fulls[0])
            c = compare(full, paired_view(e, e["run"]))
            out.append(
                {
                    "variant": v,
                    "run": e["run"],
                    "training_seed": e["training_seed"],
                    "full_run": full["run"],
                    "full_training_seed": full["training_seed"],
                    "trials": c.num_trials,
                    "success_pct": c.success_pct[1],
                    "full_success_pct": c.success_pct[0],
                    "only_full": c.only_a,
                    "only_variant": c.only_b,
                    "mcnemar_p": c.mcnemar_p,
                }
            )
    return out


def paired_markdown(paired: list[dict]) -> str:
    lines = [
        "| ablation | seed | full's seed | trials | success (%) | full (%) | stand only with full | stand only without "
        "it | McNemar p |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in paired:
        lines.append(
            f"| {VARIANTS[r['variant']][0]} | {r['training_seed']} | {r['full_training_seed']} | {r['trials']} | "
            f"{r['success_pct']:.2f} | {r['full_success_pct']:.2f} | {r['only_full']} | {r['only_variant']} | "
            f"{r['mcnemar_p']:.3g} |"
        )
    return "\n".join(lines)


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    with exit_on_user_error():
        main()
