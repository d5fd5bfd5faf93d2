"""The push sweep as evaluate.py runs it (registered by `sts_gym.tasks.g1_stand`): its flags, the files' names
and the run (`push_sweep`, then evaluation_push.json/.md)."""

from __future__ import annotations

import argparse

from sts_gym.eval.output import checkpoint_and_files, write_report, written
from sts_gym.eval.protocol import EvaluationProtocol
from sts_gym.eval.rollout import default_resets
from sts_gym.tasks.g1_stand.push_sweep import (
    DEFAULT_CPU_RESETS,
    DEFAULT_FORCES,
    PUSH_OPTION,
    check_forces,
    check_seconds,
    push_sweep,
)


def add_args(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("push sweep (a task with fixed-force pushes: g1_stand)")
    g.add_argument(
        "--forces",
        type=float,
        nargs="*",
        default=None,
        metavar="N",
        help="push forces to sweep, increasing, in N (default: 0 25 ... 300)",
    )
    g.add_argument("--seconds", type=float, default=None, help="rollout length (s; default: the task's episode)")


def run(args: argparse.Namespace, train_cfg, seed: int) -> dict:
    """The push sweep: evaluation_push.json/.md."""
    forces = DEFAULT_FORCES if args.forces is None else check_forces(args.forces)
    check_seconds(args.seconds)
    resets = args.resets or default_resets(args.device, cpu=DEFAULT_CPU_RESETS)
    ckpt, out, stem = checkpoint_and_files(
        args,
        train_cfg,
        seed,
        resets,
        "evaluation_push",
        after_resets=[
            "_forces_" + "_".join(f"{f:g}" for f in args.forces)
            if args.forces is not None and tuple(args.forces) != DEFAULT_FORCES
            else "",
            f"_seconds{args.seconds:g}" if args.seconds is not None else "",
        ],
    )
    result = push_sweep(
        ckpt,
        task=args.task,
        forces=forces,
        resets=resets,
        seconds=args.seconds,
        backend=args.backend,
        device=args.device,
        seed=seed,
        overrides=args.overrides,
        progress=False if args.no_progress else None,
    )
    js, md = write_report(result.to_json(), result.markdown(), out, stem)
    print(result.markdown())
    p, w = result.meta["protocol"], result.meta["wall_time_s"]
    print(
        f"[evaluate] {p['num_trials']} trials ({len(forces)} forces x {resets}) x {result.meta['steps_run']} "
        f"steps on {result.meta['device']} ({args.backend}, {result.meta['env_step']} step): rollout "
        f"{w['rollout']:.1f} s, total {w['total']:.1f} s"
    )
    return written(js, md, {"json": str(js), "markdown": str(md)})


PUSH_SWEEP = EvaluationProtocol(
    name="push sweep",
    needs="fixed-force pushes",
    options=frozenset({PUSH_OPTION}),
    flags={"forces": "--forces", "seconds": "--seconds"},
    add_args=add_args,
    run=run,  # checks --forces and --seconds as `push_sweep` does
)
