"""Evaluate a sit-to-stand policy with the paper's protocol (Sec. 3, Table 3) and print a Table-3 row per lane.

Sit-to-stand tasks only (g1_sts and its variants: chair lanes, seated starts); roll out another task (g1_stand)
with play.py.

    python sts_gym/scripts/evaluate.py --task=g1_sts                               # shipped policy, else latest run
    python sts_gym/scripts/evaluate.py --load_run <run> --checkpoint 3000 --figures
    python sts_gym/scripts/evaluate.py --load_run -1 --seat-heights 0.31 0.42      # unseen chairs (IK generator)
    python sts_gym/scripts/evaluate.py --load_run -1 --backend mujoco              # MuJoCo's C simulator

Default protocol: 8 lanes x 50 resets (2 per lane on CPU) as one batch, 2000 steps, the policy's mean action, no
assist force, no observation noise, beta_max from the checkpoint. Writes <out>/evaluation.json (per-lane and
overall figures, every trial, timings) and <out>/evaluation.md; --figures adds pitch_joints.png, cop_locus.png,
stop_motion.png and rollout.mp4 of a representative trial.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

from sts_gym.utils.render import require_offscreen_gl, select_gl_backend

select_gl_backend()  # must precede the first `import mujoco`

import sts_gym.envs  # noqa: E402,F401  (registers the tasks)
from sts_gym.eval.evaluator import (add_protocol_args, check_protocol_args, check_sit_to_stand_task,  # noqa: E402
                                    default_resets, evaluate)
from sts_gym.eval.result import write_result  # noqa: E402
from sts_gym.eval.trials import Protocol  # noqa: E402
from sts_gym.utils.cli import add_common_args, exit_on_user_error  # noqa: E402
from sts_gym.utils.policy_io import resolve_checkpoint  # noqa: E402
from sts_gym.utils.task_registry import task_registry  # noqa: E402


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_common_args(p)
    add_protocol_args(p)
    g = p.add_argument_group("outputs")
    g.add_argument("--figures", action="store_true", help="also write the paper's figures of one rollout")
    g.add_argument("--no-video", dest="no_video", action="store_true", help="with --figures: skip the MP4")
    g.add_argument("--name", type=str, default="Full", help="row name in the table (default: Full)")
    return p


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = build_parser()
    args = p.parse_args(argv)
    check_protocol_args(p, args)
    if args.num_envs is not None:
        p.error("--num_envs is not used here: the batch is --lanes x --resets (one env per trial)")
    return args


def output_stem(args: argparse.Namespace) -> str:
    stem = "evaluation"
    if args.backend != "warp":
        stem += f"_{args.backend}"
    if args.seat_heights:
        stem += "_seats_" + "_".join(f"{h:.3f}" for h in args.seat_heights)
    return stem


def main(argv: list[str] | None = None) -> dict:
    """Run the evaluation; returns the JSON written plus the output paths under "files"."""
    args = parse_args(argv)
    if args.task not in task_registry.task_names:
        raise SystemExit(f"error: unknown --task {args.task!r}; registered: {task_registry.task_names}")
    _, train_cfg = task_registry.get_cfgs(args.task)
    resets = args.resets or default_resets(args.device)
    seed = args.seed if args.seed is not None else int(train_cfg.seed)
    with exit_on_user_error():
        check_sit_to_stand_task(args.task)
        if args.figures:
            require_offscreen_gl(instead="drop --figures")  # before the rollout it would render
        ckpt = resolve_checkpoint(args, train_cfg)
        print(f"[evaluate] checkpoint: {ckpt}")
        result = evaluate(
            ckpt,
            task=args.task,
            lanes=args.lanes,
            resets=resets,
            seat_heights=args.seat_heights,
            protocol=Protocol(steps=args.steps),
            backend=args.backend,
            device=args.device,
            seed=seed,
            trace="lanes" if args.figures else "none",
            overrides=args.overrides,
            progress=False if args.no_progress else None,
        )
        out = Path(args.out) if args.out else ckpt.parent / "evaluation"
        stem = output_stem(args)
        files: dict = {}
        if args.figures:
            from sts_gym.eval.figures import make_figures

            figs = make_figures(result, out / f"{stem}_figures", video=not args.no_video)
            result.meta["figures"] = figs
            files["figures"] = figs
    js, md = write_result(result, out, name=args.name, stem=stem)
    files.update(json=str(js), markdown=str(md))
    print(result.markdown(args.name))
    w = result.meta["wall_time_s"]
    print(f"[evaluate] {result.meta['protocol']['num_trials']} trials x {result.meta['steps_run']} steps on "
          f"{result.meta['device']} ({args.backend}): rollout {w['rollout']:.1f} s, total {w['total']:.1f} s")
    print(f"[evaluate] wrote {js} and {md}")
    data = json.loads(js.read_text())
    data["files"] = files
    return data


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    main()
