"""Evaluate a policy with its task's protocol: the paper's sit-to-stand protocol (Sec. 3, Table 3) for a task with
chair lanes (g1_sts and its variants), the push sweep for a task with fixed-force pushes (g1_stand).

    python sts_gym/scripts/evaluate.py --task=g1_sts                               # shipped policy, else latest run
    python sts_gym/scripts/evaluate.py --load_run <run> --checkpoint 3000 --figures
    python sts_gym/scripts/evaluate.py --load_run -1 --seat-heights 0.31 0.42      # unseen chairs (IK generator)
    python sts_gym/scripts/evaluate.py --load_run -1 --backend mujoco              # MuJoCo's C simulator
    python sts_gym/scripts/evaluate.py --task=g1_sts --beta-max 0.7 --resets 10    # off the protocol: another bound
    python sts_gym/scripts/evaluate.py --task=g1_stand --load_run -1               # the push sweep
    python sts_gym/scripts/evaluate.py --task=g1_stand --load_run -1 --forces 0 50 100 150 --resets 20

Sit-to-stand: 8 lanes x 50 resets (2 per lane on CPU) as one batch, 2000 steps, the policy's deterministic
action (g1_sts: E[clip(a)], the mean of the clipped action it trained with; docs/method.md), no assist force, no
observation noise, beta_max from the checkpoint. Writes <out>/evaluation.json (per-lane and overall figures, every
trial, timings) and <out>/evaluation.md; --figures adds pitch_joints.png, cop_locus.png,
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
import os

from sts_gym.utils.render import select_gl_backend

select_gl_backend()  # must precede the first `import mujoco`

import sts_gym.tasks  # noqa: E402,F401  (registers the tasks, their protocols included)
from sts_gym.eval.protocol import EvaluationProtocol  # noqa: E402
from sts_gym.eval.rollout import add_rollout_args, check_rollout_args  # noqa: E402
from sts_gym.utils.cli import add_common_args, exit_on_user_error  # noqa: E402
from sts_gym.utils.errors import UserError  # noqa: E402
from sts_gym.utils.seeding import random_seed  # noqa: E402
from sts_gym.utils.task_registry import task_registry  # noqa: E402


def build_parser() -> argparse.ArgumentParser:
    """add_common_args, the flags every protocol takes, then each registered protocol's own."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_common_args(p)
    add_rollout_args(p)
    for protocol in task_registry.evaluations:
        protocol.add_args(p)
    return p


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = build_parser()
    args = p.parse_args(argv)
    check_rollout_args(p, args)
    for protocol in task_registry.evaluations:
        if protocol.check_args is not None:
            protocol.check_args(p, args)
    if args.num_envs is not None:
        p.error(
            "--num_envs is not used here: the batch is --lanes x --resets (one env per trial; --forces x --resets "
            "for a push sweep)"
        )
    return args


class EvaluationProtocolError(UserError, ValueError):
    """A task evaluate.py has no protocol for, or a flag of the other protocol."""


def evaluation_protocol(task: str) -> EvaluationProtocol:
    """The registered protocol that applies to the task (`task_registry.evaluation_for`); a task none applies to is
    one clear error."""
    protocol = task_registry.evaluation_for(task)
    if protocol is None:
        ways = " or ".join(f"the {p.name} ({p.needs})" for p in task_registry.evaluations) or "no protocol"
        raise EvaluationProtocolError(
            f"evaluate.py has no protocol for task {task!r} ({task_registry.get_task_class(task).__name__}): it runs "
            f"{ways}; roll it out with play.py --task={task} instead"
        )
    return protocol


def check_protocol_flags(args: argparse.Namespace, protocol: EvaluationProtocol) -> None:
    """A flag of another protocol is one clear error, before anything is loaded or built."""
    for other in task_registry.evaluations:
        given = [flag for dest, flag in other.flags.items() if getattr(args, dest) not in (None, False)]
        if other is not protocol and given:
            raise EvaluationProtocolError(
                f"{', '.join(given)} {'does' if len(given) == 1 else 'do'} not apply to --task={args.task}, whose "
                f"evaluation is the {protocol.name}: {'it is' if len(given) == 1 else 'they are'} the {other.name}'s"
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
        return protocol.run(args, train_cfg, seed)


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    main()
