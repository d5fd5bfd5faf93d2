"""Roll out a trained policy: exports it (TorchScript + ONNX) and writes an MP4 of the rollout.

    python sts_gym/scripts/play.py --task=g1_sts                    # the shipped policy (resources/policies/...)
    python sts_gym/scripts/play.py --task=g1_sts --load_run -1      # the latest run under logs/<experiment>/
    python sts_gym/scripts/play.py --task=g1_sts --load_run <run> --checkpoint 500 --lane 7 --seconds 8

Force-free and deterministic (the policy's mean action), with beta_max from the checkpoint's curriculum state.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from sts_gym.utils.render import require_offscreen_gl, select_gl_backend

select_gl_backend()  # must precede the first `import mujoco`

import torch  # noqa: E402

import sts_gym.envs  # noqa: E402,F401  (registers the tasks)
from sts_gym.envs.base.humanoid import NonFiniteWatch  # noqa: E402
from sts_gym.utils.cli import add_common_args, exit_on_user_error  # noqa: E402
from sts_gym.utils.policy_io import export_policy, resolve_checkpoint, shipped_checkpoint  # noqa: E402
from sts_gym.utils.task_registry import task_registry  # noqa: E402


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_common_args(p)
    g = p.add_argument_group("play")
    g.add_argument("--seconds", type=float, default=8.0, help="rollout length (s)")
    g.add_argument("--lane", type=int, default=None, help="chair lane of env 0 (default: random)")
    g.add_argument("--no-video", action="store_true", help="skip the MP4")
    g.add_argument("--out", type=str, default=None,
                   help="folder for video and exports (default: <run>/exported; logs/play/<task>_shipped_policy for "
                        "the shipped policy)")
    args = p.parse_args(argv)
    if args.seconds <= 0:
        p.error(f"--seconds must be > 0, got {args.seconds}")
    return args


def play(args: argparse.Namespace) -> dict:
    if not args.no_video:
        require_offscreen_gl(instead="pass --no-video")  # before the rollout it would render
    env_cfg, train_cfg = task_registry.get_cfgs(args.task)
    ckpt = resolve_checkpoint(args, train_cfg)
    print(f"[play] checkpoint: {ckpt}")
    env_cfg.env.num_envs = args.num_envs or 1
    env_cfg.noise.add_noise = False
    env, env_cfg = task_registry.make_env(args.task, args=args, env_cfg=env_cfg)
    if args.lane is not None and not 0 <= args.lane < env.num_lanes:
        raise SystemExit(f"--lane must be in 0..{env.num_lanes - 1}, got {args.lane}")
    runner, _ = task_registry.make_alg_runner(env, args=args, train_cfg=train_cfg, log_root=None)
    runner.load(str(ckpt), map_location=env.device)
    env.set_evaluation_mode(lanes=None if args.lane is None else torch.full((env.num_envs,), args.lane))

    if args.out:
        out = Path(args.out)
    elif ckpt == shipped_checkpoint(args.task):  # keep the shipped folder as it was released
        out = Path(args.logdir) / "play" / f"{args.task}_shipped_policy"
    else:
        out = ckpt.parent / "exported"
    out.mkdir(parents=True, exist_ok=True)
    exported = export_policy(runner, out)
    print(f"[play] exported {', '.join(str(p) for p in exported)}")

    policy = runner.get_inference_policy(env.device)
    obs = env.reset()
    watch = NonFiniteWatch(env)
    steps = int(round(args.seconds / env.dt))
    qpos, head = [], []
    with torch.inference_mode():
        for _ in range(steps):
            obs, _, dones, _ = env.step(policy(obs))
            watch.record(env)
            watch.check()  # the loop syncs every step anyway
            qpos.append(env.sim.qpos[0].cpu().numpy().copy())
            head.append(float(env.head_height[0]))
            if bool(dones[0]):
                break
    seat = float(env.seat_height[0])
    print(f"[play] lane {int(env.lane[0])} (seat {seat:.3f} m): head {head[0]:.3f} -> {head[-1]:.3f} m "
          f"over {len(head) * env.dt:.2f} s")
    result = {"checkpoint": str(ckpt), "exported": [str(p) for p in exported], "head_height": head}
    if not args.no_video:
        from sts_gym.utils.render import RolloutRenderer, write_video

        r = RolloutRenderer(env.mj_model, env.seat_geom)
        frames = [r.frame(q, seat) for q in qpos]
        r.close()
        video = out / "rollout.mp4"
        write_video(str(video), frames, fps=int(round(1 / env.dt)))
        print(f"[play] video: {video}")
        result["video"] = str(video)
    return result


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    with exit_on_user_error():
        play(parse_args())
