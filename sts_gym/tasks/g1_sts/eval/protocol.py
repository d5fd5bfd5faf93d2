"""The sit-to-stand protocol as evaluate.py runs it (registered by `sts_gym.tasks.g1_sts`): its flags, their
checks, the files' names and the run (`evaluate`, then evaluation.json/.md and, with --figures, the figures).

The evaluator (and through it the IK generator) is imported when the protocol runs, not when the task registers
it, so that importing any part of the task stays light."""

from __future__ import annotations

import argparse
import math

from sts_gym.eval.output import checkpoint_and_files, written
from sts_gym.eval.protocol import EvaluationProtocol
from sts_gym.eval.rollout import add_rollout_args, check_rollout_args, default_resets
from sts_gym.tasks.g1_sts.constants import FEASIBLE_SEAT_RANGE
from sts_gym.tasks.g1_sts.eval.trials import Protocol
from sts_gym.utils.render import require_offscreen_gl


def add_sit_to_stand_args(group: argparse._ArgumentGroup) -> None:
    """The sit-to-stand protocol's own trial flags."""
    group.add_argument(
        "--lanes", type=int, default=None, help="evaluate lanes 0..N-1 of the pose library (default: all 8)"
    )
    group.add_argument(
        "--steps", type=int, default=None, help=f"episode length in control steps (default {Protocol.steps})"
    )
    group.add_argument(
        "--seat-heights",
        dest="seat_heights",
        type=float,
        nargs="+",
        default=None,
        help="evaluate these seat tops (m), one lane each, seated starts drawn by the IK generator",
    )


def check_sit_to_stand_args(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """parser.error for values of the trial flags the protocol cannot use."""
    if args.lanes is not None and args.lanes < 1:
        parser.error(f"--lanes must be >= 1, got {args.lanes}")
    if args.steps is not None and args.steps < 1:
        parser.error(f"--steps must be >= 1, got {args.steps}")
    if args.seat_heights is not None:
        if args.lanes is not None and args.lanes != len(args.seat_heights):
            parser.error(f"--lanes {args.lanes} conflicts with {len(args.seat_heights)} --seat-heights (one lane each)")
        bad = [h for h in args.seat_heights if not (math.isfinite(h) and h > 0)]
        if bad:
            parser.error(f"--seat-heights must be positive seat tops in metres, got {bad}")
        lo, hi = FEASIBLE_SEAT_RANGE
        bad = [h for h in args.seat_heights if not lo <= h <= hi]
        if bad:
            parser.error(
                f"--seat-heights must be seat tops the robot can sit on, {lo:.2f}-{hi:.2f} m for this model, got {bad}"
            )


def add_protocol_args(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """All the evaluation flags of the protocol in one group (on top of cli.add_common_args), as ablate.py takes
    them."""
    add_sit_to_stand_args(add_rollout_args(parser))
    return parser


def check_protocol_args(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """parser.error for values the protocol cannot use."""
    check_rollout_args(parser, args)
    check_sit_to_stand_args(parser, args)


def protocol_from_args(args: argparse.Namespace) -> Protocol:
    """The protocol of the flags: `--steps` (default: the paper's)."""
    return Protocol() if args.steps is None else Protocol(steps=args.steps)


def add_args(parser: argparse.ArgumentParser) -> None:
    add_sit_to_stand_args(parser.add_argument_group("sit-to-stand protocol (a task with chair lanes: g1_sts)"))
    g = parser.add_argument_group("outputs")
    g.add_argument("--figures", action="store_true", help="also write the paper's figures of one rollout")
    g.add_argument("--no-video", dest="no_video", action="store_true", help="with --figures: skip the MP4")
    g.add_argument("--name", type=str, default=None, help="row name in the table (default: Full)")
    g.add_argument(
        "--beta-max",
        dest="beta_max",
        type=float,
        default=None,
        help="off the protocol: run at this action bound instead of the checkpoint's (files get a "
        "_beta_<value> suffix)",
    )


def check_args(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    check_sit_to_stand_args(parser, args)
    if args.beta_max is not None and not (math.isfinite(args.beta_max) and args.beta_max > 0):
        parser.error(
            f"--beta-max must be a positive number (the delta law's action bound, 0.7 for the shipped policy), "
            f"got {args.beta_max}"
        )


def evaluate_as_asked(ckpt, args: argparse.Namespace, seed: int, resets: int, trace: str = "none"):
    """`evaluator.evaluate` of `ckpt` with the protocol, lanes, backend, device and `--set` overrides of the parsed
    evaluation flags (`add_protocol_args` and the common ones) and their `--beta-max` where the script has one, at
    `seed` and `resets`."""
    from sts_gym.tasks.g1_sts.eval.evaluator import evaluate

    return evaluate(
        ckpt,
        task=args.task,
        lanes=args.lanes,
        resets=resets,
        seat_heights=args.seat_heights,
        protocol=protocol_from_args(args),
        backend=args.backend,
        device=args.device,
        seed=seed,
        trace=trace,
        overrides=args.overrides,
        progress=False if args.no_progress else None,
        beta_max=getattr(args, "beta_max", None),
    )


def run(args: argparse.Namespace, train_cfg, seed: int) -> dict:
    """The paper's protocol: evaluation.json/.md (+ figures)."""
    from sts_gym.tasks.g1_sts.eval.evaluator import check_lanes_exist
    from sts_gym.tasks.g1_sts.eval.result import write_result

    name = args.name or ("Full" if args.beta_max is None else f"Full at beta_max {args.beta_max:.2f}")
    resets = args.resets or default_resets(args.device)
    if args.figures:
        require_offscreen_gl(instead="drop --figures")  # before the rollout it would render
    if not args.seat_heights:
        check_lanes_exist(args.task, args.lanes, args.overrides)
    ckpt, out, stem = checkpoint_and_files(
        args,
        train_cfg,
        seed,
        resets,
        before_seed=[
            "_seats_" + "_".join(f"{h:.3f}" for h in args.seat_heights) if args.seat_heights else "",
            f"_beta_{args.beta_max:.2f}" if args.beta_max is not None else "",
        ],
        before_resets=[f"_lanes{args.lanes}" if args.lanes is not None and not args.seat_heights else ""],
        after_resets=[f"_steps{args.steps}" if args.steps is not None and args.steps != Protocol.steps else ""],
    )
    result = evaluate_as_asked(ckpt, args, seed, resets, trace="lanes" if args.figures else "none")
    files: dict = {}
    if args.figures:
        from sts_gym.tasks.g1_sts.eval.figures import make_figures

        figs = make_figures(result, out / f"{stem}_figures", video=not args.no_video)
        result.meta["figures"] = figs
        files["figures"] = figs
    js, md = write_result(result, out, name=name, stem=stem)
    files.update(json=str(js), markdown=str(md))
    print(result.markdown(name))
    w = result.meta["wall_time_s"]
    print(
        f"[evaluate] {result.meta['protocol']['num_trials']} trials x {result.meta['steps_run']} steps on "
        f"{result.meta['device']} ({args.backend}, {result.meta['env_step']} step): rollout {w['rollout']:.1f} s, "
        f"total {w['total']:.1f} s"
    )
    return written(js, md, files)


SIT_TO_STAND = EvaluationProtocol(
    name="sit-to-stand protocol",
    needs="chair lanes",
    options=frozenset({"lanes", "poses"}),
    flags={
        "lanes": "--lanes",
        "steps": "--steps",
        "seat_heights": "--seat-heights",
        "figures": "--figures",
        "no_video": "--no-video",
        "name": "--name",
        "beta_max": "--beta-max",
    },
    add_args=add_args,
    check_args=check_args,
    run=run,
)
