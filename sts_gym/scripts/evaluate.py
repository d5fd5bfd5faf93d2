"""Evaluate a policy with its task's protocol: the paper's sit-to-stand protocol (Sec. 3, Table 3) for a task with
chair lanes (g1_sts and its variants), the push sweep for a task with fixed-force pushes (g1_stand).

    python sts_gym/scripts/evaluate.py --task=g1_sts                               # shipped policy, else latest run
    python sts_gym/scripts/evaluate.py --load_run <run> --checkpoint 3000 --figures
    python sts_gym/scripts/evaluate.py --load_run -1 --seat-heights 0.31 0.42      # unseen chairs (IK generator)
    python sts_gym/scripts/evaluate.py --load_run -1 --backend mujoco              # MuJoCo's C simulator
    python sts_gym/scripts/evaluate.py --task=g1_sts --beta-max 0.7 --resets 10    # off the protocol: another bound
    python sts_gym/scripts/evaluate.py --task=g1_stand --load_run -1               # the push sweep
    python sts_gym/scripts/evaluate.py --task=g1_stand --load_run -1 --forces 0 50 100 150 --resets 20

Sit-to-stand: 8 lanes x 50 resets (2 per lane on CPU) as one batch, 2000 steps, the policy's mean action, no
assist force, no observation noise, beta_max from the checkpoint. Writes <out>/evaluation.json (per-lane and
overall figures, every trial, timings) and <out>/evaluation.md; --figures adds pitch_joints.png, cop_locus.png,
stop_motion.png and rollout.mp4 of a representative trial. --beta-max runs the same trials at another action bound
(off the protocol: the files say so and get a _beta_<value> suffix, so the protocol's are never overwritten).

Push sweep (sts_gym.tasks.g1_stand.push_sweep): the forces of --forces (default 0, 25, ..., 300 N) x --resets trials
(50 per force on CUDA, 4 on CPU) as one batch, each env pushed with its own fixed force at the task's push intervals,
the policy's mean action, no observation noise, --seconds (default: the task's 10 s episode). Writes
<out>/evaluation_push.json (per force: trials, survival %, mean time to fall; max_force_survived_90 and _50; every
trial: force, survived, fall time, pushes, max tilt) and <out>/evaluation_push.md (the table).

Either protocol's own flags given to the other's task (--lanes, --steps, --seat-heights, --figures, --no-video,
--name, --beta-max; --forces, --seconds) are one line `error: ...`; a task with neither chairs nor pushes too.

The files' names carry what sets their trials apart, so that evaluations of a run never replace each other: the
checkpoint (`_model_500` for model_500.pt; nothing for a release's model.pt), `_mujoco` for --backend mujoco, then
the seat heights, the beta_max, a seed other than the config's (`_seed2`), and --lanes, --resets other than the
protocol's 50, --steps other than its 2000 (push sweep: --forces, --seconds), e.g. evaluation_model_500_mujoco_seed2.
A file of that name from another checkpoint or other --set overrides (two runs evaluated into one --out) is kept: the
evaluation stops before any work, saying so.
"""

from __future__ import annotations

import argparse
import json
import math
import os
from pathlib import Path

from sts_gym.utils.render import require_offscreen_gl, select_gl_backend

select_gl_backend()  # must precede the first `import mujoco`

import sts_gym.tasks  # noqa: E402,F401  (registers the tasks)
from sts_gym.eval.rollout import recorded_path  # noqa: E402
from sts_gym.tasks.g1_stand.push_sweep import (  # noqa: E402
    DEFAULT_CPU_RESETS,
    DEFAULT_FORCES,
    PUSH_OPTION,
    check_forces,
    check_seconds,
    push_sweep,
)
from sts_gym.tasks.g1_sts.eval.evaluator import (  # noqa: E402
    add_protocol_args,
    check_lanes_exist,
    check_protocol_args,
    default_resets,
    evaluate,
    protocol_from_args,
)
from sts_gym.tasks.g1_sts.eval.result import write_report, write_result  # noqa: E402
from sts_gym.tasks.g1_sts.eval.trials import Protocol  # noqa: E402
from sts_gym.utils.checkpoints import file_sha256  # noqa: E402
from sts_gym.utils.cli import add_common_args, exit_on_user_error  # noqa: E402
from sts_gym.utils.errors import UserError  # noqa: E402
from sts_gym.utils.policy_io import resolve_checkpoint  # noqa: E402
from sts_gym.utils.run_folders import require_writable_folder  # noqa: E402
from sts_gym.utils.seeding import random_seed  # noqa: E402
from sts_gym.utils.task_registry import task_registry  # noqa: E402


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_common_args(p)
    add_protocol_args(p)
    g = p.add_argument_group("outputs")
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
    g = p.add_argument_group("push sweep (a task with fixed-force pushes: g1_stand)")
    g.add_argument(
        "--forces",
        type=float,
        nargs="*",
        default=None,
        metavar="N",
        help="push forces to sweep, increasing, in N (default: 0 25 ... 300)",
    )
    g.add_argument("--seconds", type=float, default=None, help="rollout length (s; default: the task's episode)")
    return p


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = build_parser()
    args = p.parse_args(argv)
    check_protocol_args(p, args)
    if args.beta_max is not None and not (math.isfinite(args.beta_max) and args.beta_max > 0):
        p.error(
            f"--beta-max must be a positive number (the delta law's action bound, 0.7 for the shipped policy), "
            f"got {args.beta_max}"
        )
    if args.num_envs is not None:
        p.error(
            "--num_envs is not used here: the batch is --lanes x --resets (one env per trial; --forces x --resets "
            "for a push sweep)"
        )
    return args


SIT_TO_STAND, PUSH_SWEEP = "sit-to-stand protocol", "push sweep"
# The flags only one protocol takes (argparse dest -> spelling).
PROTOCOL_FLAGS = {
    SIT_TO_STAND: {
        "lanes": "--lanes",
        "steps": "--steps",
        "seat_heights": "--seat-heights",
        "figures": "--figures",
        "no_video": "--no-video",
        "name": "--name",
        "beta_max": "--beta-max",
    },
    PUSH_SWEEP: {"forces": "--forces", "seconds": "--seconds"},
}


class EvaluationProtocolError(UserError, ValueError):
    """A task evaluate.py has no protocol for, or a flag of the other protocol."""


def evaluation_protocol(task: str) -> str:
    """SIT_TO_STAND for a task with chair lanes (the `lanes` and `poses` evaluation options), PUSH_SWEEP for one with
    fixed-force pushes (`push_force`); any other task is one clear error."""
    task_class = task_registry.get_task_class(task)
    options = set(getattr(task_class, "evaluation_options", ()))
    if {"lanes", "poses"} <= options:
        return SIT_TO_STAND
    if PUSH_OPTION in options:
        return PUSH_SWEEP
    raise EvaluationProtocolError(
        f"evaluate.py has no protocol for task {task!r} ({task_class.__name__}): it runs the sit-to-stand protocol "
        f"(chair lanes) or the push sweep (fixed-force pushes); roll it out with play.py --task={task} instead"
    )


def check_protocol_flags(args: argparse.Namespace, protocol: str) -> None:
    """A flag of the other protocol is one clear error, before anything is loaded or built."""
    for other, flags in PROTOCOL_FLAGS.items():
        given = [flag for dest, flag in flags.items() if getattr(args, dest) not in (None, False)]
        if other != protocol and given:
            raise EvaluationProtocolError(
                f"{', '.join(given)} {'does' if len(given) == 1 else 'do'} not apply to --task={args.task}, whose "
                f"evaluation is the {protocol}: {'it is' if len(given) == 1 else 'they are'} the {other}'s"
            )


PROTOCOL_RESETS = 50  # trials per lane (per force) of the paper's protocol; a file's name says when it ran fewer


def output_stem(
    args: argparse.Namespace, checkpoint: Path, seed: int, default_seed: int, resets: int, stem: str = "evaluation"
) -> str:
    """The name (without .json / .md) of an evaluation's files: `stem` plus whatever sets its trials apart from the
    protocol's run of a release's model.pt (see the module docstring)."""
    if checkpoint.stem != "model":
        stem += f"_{checkpoint.stem}"
    if args.backend != "warp":
        stem += f"_{args.backend}"
    if args.seat_heights:
        stem += "_seats_" + "_".join(f"{h:.3f}" for h in args.seat_heights)
    if args.beta_max is not None:
        stem += f"_beta_{args.beta_max:.2f}"
    if seed != default_seed:
        stem += f"_seed{seed}"
    if args.lanes is not None and not args.seat_heights:
        stem += f"_lanes{args.lanes}"
    if resets != PROTOCOL_RESETS:
        stem += f"_resets{resets}"
    if args.steps is not None and args.steps != Protocol.steps:
        stem += f"_steps{args.steps}"
    if args.forces is not None and tuple(args.forces) != DEFAULT_FORCES:
        stem += "_forces_" + "_".join(f"{f:g}" for f in args.forces)
    if args.seconds is not None:
        stem += f"_seconds{args.seconds:g}"
    return stem


class EvaluationWouldReplaceError(UserError, FileExistsError):
    """The evaluation's file name already holds the evaluation of another checkpoint or other overrides."""


def check_not_replacing(out: Path, stem: str, checkpoint: Path, overrides: list[str]) -> None:
    """Before any work: `<out>/<stem>.json` may be replaced only by the same evaluation again (same checkpoint,
    by content, and the same --set overrides: the name says the rest); else EvaluationWouldReplaceError, which
    says how to keep both. A file that is not an evaluation's JSON (torn, empty) holds nothing to keep."""
    path = out / f"{stem}.json"
    try:
        previous = json.loads(path.read_text())
    except (OSError, ValueError):
        return
    if not isinstance(previous, dict):
        return
    differs = []
    sha = previous.get("checkpoint_sha256")
    if sha is not None and sha != file_sha256(checkpoint):
        differs.append(f"checkpoint {previous.get('checkpoint')}")
    elif sha is None and previous.get("checkpoint") not in (None, recorded_path(checkpoint)):
        differs.append(f"checkpoint {previous.get('checkpoint')}")
    before = (previous.get("protocol") or {}).get("config_overrides", [])
    if sorted(before) != sorted(overrides):
        differs.append(f"--set {' '.join(before) or '(none)'}")
    if differs:
        raise EvaluationWouldReplaceError(
            f"{path} holds another evaluation ({', '.join(differs)}) and is kept: pass --out <another folder> to "
            f"write this one beside it, or remove that file to replace it"
        )


def main(argv: list[str] | None = None) -> dict:
    """Run the task's evaluation; returns the JSON written plus the output paths under "files"."""
    args = parse_args(argv)
    with exit_on_user_error():
        _, train_cfg = task_registry.get_cfgs(args.task)
        seed = args.seed if args.seed is not None else int(train_cfg.seed)
        if seed == -1:
            seed = random_seed()  # drawn here, so that the files' names can say which
        protocol = evaluation_protocol(args.task)
        check_protocol_flags(args, protocol)
        if protocol == PUSH_SWEEP:
            return sweep_pushes(args, train_cfg, seed)
        return sit_to_stand(args, train_cfg, seed)


def output_place(
    args: argparse.Namespace, ckpt: Path, train_cfg, seed: int, resets: int, stem: str = "evaluation"
) -> tuple[Path, str]:
    """The folder and the file name of the evaluation's files, checked before any work."""
    out = Path(args.out) if args.out else ckpt.parent / "evaluation"
    stem = output_stem(args, ckpt, seed, int(train_cfg.seed), resets, stem)
    require_writable_folder(out, "--out")
    check_not_replacing(out, stem, ckpt, args.overrides)
    return out, stem


def sit_to_stand(args: argparse.Namespace, train_cfg, seed: int) -> dict:
    """The paper's protocol: evaluation.json/.md (+ figures)."""
    name = args.name or ("Full" if args.beta_max is None else f"Full at beta_max {args.beta_max:.2f}")
    resets = args.resets or default_resets(args.device)
    if args.figures:
        require_offscreen_gl(instead="drop --figures")  # before the rollout it would render
    if not args.seat_heights:
        check_lanes_exist(args.task, args.lanes, args.overrides)
    ckpt = resolve_checkpoint(args, train_cfg)
    print(f"[evaluate] checkpoint: {ckpt}")
    out, stem = output_place(args, ckpt, train_cfg, seed, resets)
    result = evaluate(
        ckpt,
        task=args.task,
        lanes=args.lanes,
        resets=resets,
        seat_heights=args.seat_heights,
        protocol=protocol_from_args(args),
        backend=args.backend,
        device=args.device,
        seed=seed,
        trace="lanes" if args.figures else "none",
        overrides=args.overrides,
        progress=False if args.no_progress else None,
        beta_max=args.beta_max,
    )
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
    return _written(js, md, files)


def sweep_pushes(args: argparse.Namespace, train_cfg, seed: int) -> dict:
    """The push sweep: evaluation_push.json/.md."""
    forces = DEFAULT_FORCES if args.forces is None else check_forces(args.forces)
    check_seconds(args.seconds)
    resets = args.resets or default_resets(args.device, cpu=DEFAULT_CPU_RESETS)
    ckpt = resolve_checkpoint(args, train_cfg)
    print(f"[evaluate] checkpoint: {ckpt}")
    out, stem = output_place(args, ckpt, train_cfg, seed, resets, "evaluation_push")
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
    return _written(js, md, {"json": str(js), "markdown": str(md)})


def _written(js: Path, md: Path, files: dict) -> dict:
    print(f"[evaluate] wrote {js} and {md}")
    data = json.loads(js.read_text())
    data["files"] = files
    return data


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    main()
