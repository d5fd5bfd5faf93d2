"""Train several variants at once on one GPU, or measure how well concurrent trainings share it.

The env step is bound by kernel launches, not arithmetic, so a few trainings at 4096 envs fill one card better
than one. Each variant is its own `train.py` process (its own run folder, TensorBoard events, checkpoints).

    # variants side by side: NAME or NAME:KEY=VALUE[,KEY=VALUE...] (keys as for train.py --set)
    python sts_gym/scripts/side_by_side.py --num_envs 4096 --max_iterations 600 \\
        --variant default --variant no_friction:control.joint_frictionloss=0 \\
        --variant global_gate:curriculum.mode='global'
    # the next chunk of a shipped checkpoint, two ways side by side (each a copy of its optimiser and curriculum)
    python sts_gym/scripts/side_by_side.py --resume_from resources/policies/g1_sts/model.pt \\
        --variant ent0:train.algorithm.entropy_coef=0.0 --variant ent005 -- --max_minutes 15
    # aggregate env-steps/s of 1, 2 and 4 concurrent trainings of one config
    python sts_gym/scripts/side_by_side.py --concurrency 1 2 4 --num_envs 4096 --max_iterations 40

Arguments after `--` go to every train.py (e.g. `-- --max_minutes 15`). Writes <logdir>/side_by_side/<stamp>/:
each process's console log, summary.json and summary.md (per variant: iterations, env steps, median env-steps/s,
the final curriculum state), and each run's per-iteration curves as <variant>_curves.csv.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from datetime import datetime
from pathlib import Path

from sts_gym.utils.cli import DEFAULT_TASK
from sts_gym.utils.curves import median_between, read_scalars, write_curves_csv
from sts_gym.utils.overrides import parse_override
from sts_gym.utils.run_folders import DEFAULT_LOG_ROOT, RUN_TIMESTAMP_FORMAT

TRAIN_SCRIPT = Path(__file__).resolve().parent / "train.py"
FINAL_TAGS = (
    "Curriculum/level_mean",
    "Curriculum/top_level_fraction",
    "Curriculum/gate_success_rate",
    "Curriculum/f_max",
    "Curriculum/beta_max",
    "Task/head_height",
    "Task/standing_fraction",
    "Train/mean_reward",
    "Train/mean_episode_length",
)


def _split_top_level(text: str) -> list[str]:
    """`text` split at the commas outside brackets and quotes (a list or dict value keeps its own commas)."""
    parts, depth, quote, start = [], 0, "", 0
    for i, ch in enumerate(text):
        if quote:
            quote = "" if ch == quote else quote
        elif ch in "'\"":
            quote = ch
        elif ch in "([{":
            depth += 1
        elif ch in ")]}":
            depth -= 1
        elif ch == "," and depth == 0:
            parts.append(text[start:i])
            start = i + 1
    return [p for p in (*parts, text[start:]) if p]


def parse_variant(spec: str) -> tuple[str, list[str]]:
    """``"name:a.b=1,c=2"`` -> ("name", ["a.b=1", "c=2"]); each override is checked for KEY=VALUE form. A value's
    own commas (a list, a dict) stay in it: ``"w:x={'a': 1, 'b': 2},y=[1, 2]"`` gives two overrides."""
    name, _, rest = spec.partition(":")
    if not name or not all(ch.isalnum() or ch in "_-" for ch in name):
        raise ValueError(f"--variant {spec!r}: the name must be letters, digits, '_' or '-'")
    overrides = _split_top_level(rest) if rest else []
    for o in overrides:
        parse_override(o)
    return name, overrides


def launch(
    name: str, overrides: list[str], args: argparse.Namespace, out_dir: Path, run_name: str, extra: list[str]
) -> tuple[subprocess.Popen, Path]:
    cmd = [
        sys.executable,
        str(TRAIN_SCRIPT),
        "--task",
        args.task,
        "--headless",
        "--run_name",
        run_name,
        "--logdir",
        args.logdir,
    ]
    if args.num_envs:
        cmd += ["--num_envs", str(args.num_envs)]
    if args.max_iterations:
        cmd += ["--max_iterations", str(args.max_iterations)]
    if args.device:
        cmd += ["--device", args.device]
    for o in overrides:
        cmd += ["--set", o]
    cmd += extra
    log_path = out_dir / f"{name}.log"
    log = open(log_path, "w")
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env, start_new_session=True), log_path


def stage_checkpoint(checkpoint: Path, out_dir: Path) -> Path:
    """Copy ``checkpoint`` (any file name) as ``<out_dir>/init/model_<its iteration>.pt``, where ``--resume
    --load_run`` finds it; returns that run folder. Raises ValueError if it is not an rsl-rl checkpoint."""
    from sts_gym.utils.checkpoints import CheckpointError, read_checkpoint

    if not checkpoint.is_file():
        raise ValueError(f"--resume_from {checkpoint}: no such file")
    try:
        state = read_checkpoint(str(checkpoint), map_location="cpu")  # also a GPU-saved one on a CPU machine
    except CheckpointError as e:
        raise ValueError(f"--resume_from: {e}") from e
    if not isinstance(state, dict) or not isinstance(state.get("iter"), int):
        raise ValueError(f"--resume_from {checkpoint}: not an rsl-rl checkpoint (no integer 'iter')")
    run = out_dir / "init"
    run.mkdir()
    shutil.copyfile(checkpoint, run / f"model_{state['iter']}.pt")
    return run


def run_dir_of(logdir: str, experiment: str, run_name: str) -> Path | None:
    found = sorted((Path(logdir) / experiment).glob(f"*_{run_name}"))
    return found[-1] if found else None


def summarise(name: str, run_dir: Path | None, out_dir: Path, returncode: int, warmup: int) -> dict:
    row: dict = {"variant": name, "returncode": returncode, "run_dir": str(run_dir) if run_dir else None}
    if run_dir is None or not any(run_dir.glob("events.out.tfevents.*")):
        return row
    scalars = read_scalars(run_dir)
    fps = scalars.get("Perf/total_fps", {})
    last = max(fps) if fps else -1
    row["iterations"] = last + 1
    row["median_env_steps_per_s"] = median_between(fps, warmup, last)
    for tag in FINAL_TAGS:
        values = scalars.get(tag)
        if values:
            row[tag] = values[max(values)]
    write_curves_csv(run_dir, out_dir / f"{name}_curves.csv")
    return row


def markdown(rows: list[dict]) -> str:
    cols = ["variant", "iterations", "median_env_steps_per_s", *FINAL_TAGS]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        cells = [r.get(c) for c in cols]
        lines.append(
            "| "
            + " | ".join("" if v is None else (f"{v:.4g}" if isinstance(v, float) else str(v)) for v in cells)
            + " |"
        )
    return "\n".join(lines) + "\n"


def run_group(
    specs: list[tuple[str, list[str]]], args: argparse.Namespace, out_dir: Path, extra: list[str], tag: str
) -> list[dict]:
    """Start every spec at once, wait for all, summarise each."""
    procs = []
    for name, overrides in specs:
        run_name = f"{tag}_{name}"
        p, log = launch(name, overrides, args, out_dir, run_name, extra)
        procs.append((name, run_name, p, log))
        print(f"[side_by_side] started {name} (pid {p.pid}) -> {log}")
    rows = []
    try:
        for name, run_name, p, log in procs:
            code = p.wait()
            if code != 0:
                print(f"[side_by_side] {name} exited with {code}; see {log}")
            rows.append(
                summarise(
                    name, run_dir_of(args.logdir, args.experiment, run_name), out_dir, code, args.warmup_iterations
                )
            )
    except KeyboardInterrupt:
        for _, _, p, _ in procs:
            if p.poll() is None:
                os.killpg(p.pid, 2)  # SIGINT: each training saves a checkpoint and exits
        raise
    return rows


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    extra = argv[argv.index("--") + 1 :] if "--" in argv else []
    own = argv[: argv.index("--")] if "--" in argv else argv
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", default=DEFAULT_TASK)
    parser.add_argument("--experiment", default=None, help="experiment folder (default: the task's experiment_name)")
    parser.add_argument("--variant", action="append", default=[], help="NAME or NAME:KEY=VALUE[,KEY=VALUE...]")
    parser.add_argument(
        "--concurrency",
        type=int,
        nargs="+",
        default=None,
        help="measure K concurrent copies of the default config, for each K given",
    )
    parser.add_argument("--num_envs", type=int, default=4096)
    parser.add_argument("--max_iterations", type=int, default=None)
    parser.add_argument("--device", default=None)
    parser.add_argument("--warmup_iterations", type=int, default=5, help="iterations left out of the median")
    parser.add_argument("--logdir", default=DEFAULT_LOG_ROOT)
    parser.add_argument(
        "--resume_from",
        type=Path,
        default=None,
        help="start every variant from this checkpoint (e.g. resources/policies/g1_sts/model.pt)",
    )
    args = parser.parse_args(own)
    if not args.variant and not args.concurrency:
        parser.error("give --variant (one or more) or --concurrency K [K ...]")
    if args.concurrency and any(k < 1 for k in args.concurrency):
        parser.error("--concurrency values must be >= 1")
    try:
        specs = [parse_variant(v) for v in args.variant]
    except ValueError as e:
        parser.error(str(e))
    if len({n for n, _ in specs}) != len(specs):
        parser.error("variant names must be distinct")
    if args.experiment is None:
        import sts_gym.tasks  # noqa: F401  (registers the tasks)
        from sts_gym.utils.task_registry import task_registry

        args.experiment = task_registry.get_cfgs(args.task)[1].runner.experiment_name

    stamp = datetime.now().strftime(RUN_TIMESTAMP_FORMAT)
    out_dir = Path(args.logdir) / "side_by_side" / stamp
    out_dir.mkdir(parents=True, exist_ok=False)
    if args.resume_from is not None:
        try:
            init = stage_checkpoint(args.resume_from, out_dir)
        except ValueError as e:
            shutil.rmtree(out_dir)
            parser.error(str(e))
        extra = ["--resume", "--load_run", str(init.resolve()), *extra]
    report: dict = {
        "task": args.task,
        "num_envs": args.num_envs,
        "extra_train_args": extra,
        "resume_from": None if args.resume_from is None else str(args.resume_from),
    }
    t0 = time.perf_counter()
    if specs:
        report["variants"] = run_group(specs, args, out_dir, extra, f"sbs{stamp[-8:].replace('-', '')}")
        (out_dir / "summary.md").write_text(markdown(report["variants"]))
        print(markdown(report["variants"]))
    if args.concurrency:
        report["concurrency"] = []
        for k in args.concurrency:
            rows = run_group([(f"copy{i}", []) for i in range(k)], args, out_dir, extra, f"conc{k}")
            fps = [r.get("median_env_steps_per_s") for r in rows]
            total = sum(f for f in fps if f) if all(fps) else None
            report["concurrency"].append({"processes": k, "per_process": fps, "aggregate_env_steps_per_s": total})
            print(f"[side_by_side] {k} concurrent: per process {fps}, aggregate {total}")
    report["wall_s"] = round(time.perf_counter() - t0, 1)
    (out_dir / "summary.json").write_text(json.dumps(report, indent=2))
    print(f"[side_by_side] wrote {out_dir}")
    return 0 if all(r.get("returncode") == 0 for r in report.get("variants", [])) else 1


if __name__ == "__main__":
    sys.exit(main())
