"""Roll out a trained policy of any task: exports it (TorchScript + ONNX) and shows the rollout in MuJoCo's viewer
(real time; Space pauses, Right arrow steps while paused, closing the window ends it) where there is a display, or
writes an MP4 of it with --headless or without a display.

    python sts_gym/scripts/play.py --task=g1_sts                    # the shipped policy (resources/policies/...)
    python sts_gym/scripts/play.py --task=g1_sts --load_run -1      # the latest run under logs/<experiment>/
    python sts_gym/scripts/play.py --task=g1_sts --load_run <run> --checkpoint 500 --lane 7 --seconds 8
    python sts_gym/scripts/play.py --task=g1_stand --load_run -1 --push_force 100

Deterministic (g1_sts plays E[clip(a)], the mean of its clipped action; docs/method.md) in the task's evaluation
mode (`Humanoid.set_evaluation_mode`: no observation noise; g1_sts: no assist force, beta_max from the checkpoint's
curriculum state; g1_stand: no pushes unless --push_force). A task flag of another task (--lane for g1_stand) is an
error.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from sts_gym.utils.render import require_offscreen_gl, select_gl_backend

select_gl_backend()  # must precede the first `import mujoco`

import torch  # noqa: E402

import sts_gym.tasks  # noqa: E402,F401  (registers the tasks)
from sts_gym.envs.base.rollout_checks import NonFiniteWatch, UnsupportedEvaluationOption  # noqa: E402
from sts_gym.utils.cli import add_common_args, exit_on_user_error  # noqa: E402
from sts_gym.utils.policy_io import export_policy, resolve_checkpoint, shipped_checkpoint  # noqa: E402
from sts_gym.utils.run_folders import require_writable_folder  # noqa: E402
from sts_gym.utils.task_registry import task_registry  # noqa: E402
from sts_gym.utils.trained_config import warn_if_trained_differently  # noqa: E402
from sts_gym.utils.viewer import RolloutViewer, display_available  # noqa: E402


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_common_args(p)
    g = p.add_argument_group("play")
    g.add_argument("--seconds", type=float, default=8.0, help="rollout length (s)")
    for flag in task_registry.play_flags.values():  # the tasks' own flags, each setting an evaluation option
        flag.add_to(g)
    g.add_argument("--no-video", action="store_true", help="skip the MP4")
    g.add_argument(
        "--out",
        type=str,
        default=None,
        help="folder for video and exports (default: <run>/exported/<checkpoint>, e.g. "
        "<run>/exported/model_500; logs/play/<task>_shipped_policy for the shipped policy)",
    )
    args = p.parse_args(argv)
    if args.seconds <= 0:
        p.error(f"--seconds must be > 0, got {args.seconds}")
    for flag in task_registry.play_flags.values():
        value = getattr(args, flag.dest)
        message = None if value is None or flag.check_value is None else flag.check_value(value)
        if message:
            p.error(message)
    return args


def given_flags(args: argparse.Namespace) -> list:
    """The registered task flags (`PlayFlag`) given on the command line."""
    return [f for f in task_registry.play_flags.values() if getattr(args, f.dest) is not None]


def check_task_flags(args: argparse.Namespace, task_class: type) -> None:
    """A task flag the task's env does not take is one clear error, before anything is built."""
    takes = getattr(task_class, "evaluation_options", ())
    for flag in given_flags(args):
        if flag.option not in takes:
            users = [
                t
                for t in task_registry.task_names
                if flag.option in getattr(task_registry.get_task_class(t), "evaluation_options", ())
            ]
            raise UnsupportedEvaluationOption(
                f"--{flag.dest} does not apply to --task={args.task} (it applies to: "
                f"{', '.join(users) or 'no registered task'})"
            )


def check_flag_values(args: argparse.Namespace, env_cfg) -> None:
    """Before anything is built: each task flag's value fits the task's config (with --set), e.g. --lane a lane
    of the pose library."""
    for flag in given_flags(args):
        if flag.check_config is not None:
            flag.check_config(getattr(args, flag.dest), env_cfg, args.overrides)


def evaluation_options(args: argparse.Namespace, env) -> dict:
    """The `set_evaluation_mode` keyword options of the task flags given."""
    return {flag.option: flag.to_option(getattr(args, flag.dest), env) for flag in given_flags(args)}


def output_folder(args: argparse.Namespace, ckpt: Path) -> Path:
    """--out, else one folder per checkpoint (a run's model_500.pt: <run>/exported/model_500), so that playing
    another checkpoint of the run never replaces these exports; the shipped policy's stays as released."""
    if args.out:
        return Path(args.out)
    if ckpt == shipped_checkpoint(args.task):
        return Path(args.logdir) / "play" / f"{args.task}_shipped_policy"
    return ckpt.parent / "exported" / ckpt.stem


def video_name(args: argparse.Namespace) -> str:
    """rollout.mp4, its name carrying the flags that change what it shows (rollout_lane7_seed3.mp4)."""
    name = "rollout" + "".join(flag.video_suffix.format(getattr(args, flag.dest)) for flag in given_flags(args))
    if args.seed is not None:
        name += f"_seed{args.seed}"
    return f"{name}.mp4"


def play(args: argparse.Namespace) -> dict:
    use_viewer = not args.headless and display_available()
    if not args.no_video and not use_viewer:
        require_offscreen_gl(instead="pass --no-video")  # before the rollout it would render
    env_cfg, train_cfg = task_registry.get_cfgs(args.task)
    check_task_flags(args, task_registry.get_task_class(args.task))
    check_flag_values(args, env_cfg)
    ckpt = resolve_checkpoint(args, train_cfg)
    print(f"[play] checkpoint: {ckpt}")
    require_writable_folder(output_folder(args, ckpt), "--out")
    env_cfg.env.num_envs = args.num_envs or 1
    env_cfg.noise.add_noise = False
    env, env_cfg = task_registry.make_env(args.task, args=args, env_cfg=env_cfg)
    warn_if_trained_differently(ckpt, env_cfg, "play")
    options = evaluation_options(args, env)
    runner, _ = task_registry.make_alg_runner(env, args=args, train_cfg=train_cfg, log_root=None)
    runner.load(str(ckpt), map_location=env.device)
    env.set_evaluation_mode(**options)

    out = output_folder(args, ckpt)
    out.mkdir(parents=True, exist_ok=True)
    exported = export_policy(runner, out)
    print(f"[play] exported {', '.join(str(p) for p in exported)}")

    policy = runner.get_inference_policy(env.device)
    obs = env.reset()
    watch = NonFiniteWatch(env)
    steps = int(round(args.seconds / env.dt))
    qpos, head = [], []
    viewer = RolloutViewer(env) if use_viewer else None
    with torch.inference_mode():
        for _ in range(steps):
            if viewer is not None and not viewer.wait_for_step():
                break  # the window was closed
            obs, _, dones, _ = env.step(policy(obs))
            watch.record(env)
            watch.check()  # the loop syncs every step anyway
            qpos.append(env.sim.qpos[0].cpu().numpy().copy())
            head.append(float(env.head_height[0]))
            if viewer is not None:
                viewer.show()
            if bool(dones[0]):
                break
    if viewer is not None:
        viewer.close()
    # A task whose scene has a seat per world (G1Sts) says where a video of world 0 places it; others have none.
    video_seat = getattr(env, "video_seat", None)
    label, seat = env.evaluation_label(0), (None if video_seat is None else video_seat(0))
    if head:  # none when the viewer was closed before the first step
        print(
            f"[play] {label + ': ' if label else ''}head {head[0]:.3f} -> {head[-1]:.3f} m over "
            f"{len(head) * env.dt:.2f} s"
        )
    result = {"checkpoint": str(ckpt), "exported": [str(p) for p in exported], "head_height": head}
    if not args.no_video and viewer is None:
        from sts_gym.utils.render import RolloutRenderer, write_video

        r = RolloutRenderer(env.mj_model, None if seat is None else seat[0])
        frames = [r.frame(q, None if seat is None else seat[1]) for q in qpos]
        r.close()
        video = out / video_name(args)
        write_video(str(video), frames, fps=int(round(1 / env.dt)))
        print(f"[play] video: {video}")
        result["video"] = str(video)
    return result


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    with exit_on_user_error():
        play(parse_args())
