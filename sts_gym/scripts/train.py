"""Train a registered task with rsl-rl's PPO.

    python sts_gym/scripts/train.py --task=g1_sts [--num_envs 4096 --max_iterations 1500 --ablation cop_off ...]
    python sts_gym/scripts/train.py --task=g1_sts --max_minutes 240 --save_interval 100
    python sts_gym/scripts/train.py --task=g1_sts --resume [--load_run <run> --checkpoint 500]
    python sts_gym/scripts/train.py --task=g1_sts --resume --load_run <run> --action_std_max 0.6
    torchrun --nproc_per_node=N sts_gym/scripts/train.py --task=g1_sts --distributed

SIGINT (Ctrl-C) or SIGTERM: training stops at the end of the current iteration, saving a checkpoint (with the
curriculum); a second signal aborts at once without saving. The exit code is then 128 + the signal number.
"""

from __future__ import annotations

import argparse
from typing import Any

import sts_gym.envs  # noqa: F401  (registers the tasks)
from sts_gym.utils.cli import add_common_args, add_training_args, exit_on_user_error
from sts_gym.utils.task_registry import task_registry


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_common_args(p)
    add_training_args(p)
    args = p.parse_args(argv)
    if not args.resume and (args.load_run is not None or args.checkpoint is not None):
        p.error("--load_run/--checkpoint pick the checkpoint to resume from: add --resume "
                "(without it training starts from scratch)")
    if args.action_std_max is not None and not args.resume:
        p.error("--action_std_max caps a resumed policy's action std: add --resume (a new policy starts at the "
                "config's train.actor.distribution_cfg.init_std)")
    return args


def train(args: argparse.Namespace) -> Any:
    """Train as ``args`` say; returns the runner (its ``stop_signal`` is set if a signal stopped it)."""
    env_cfg, train_cfg = task_registry.get_cfgs(args.task)
    env_cfg.apply_ablation(args.ablation)
    if args.ablation and not args.run_name:
        train_cfg.runner.run_name = args.ablation
    env, env_cfg = task_registry.make_env(args.task, args=args, env_cfg=env_cfg, training=True)
    runner, train_cfg = task_registry.make_alg_runner(env, args=args, train_cfg=train_cfg)
    if getattr(args, "action_std_max", None) is not None:
        before = runner.cap_action_std(args.action_std_max)
        print(f"[sts_gym] action std capped at {args.action_std_max:g}: {sum(b > args.action_std_max for b in before)}"
              f" of {len(before)} joints were above it (max {max(before):.3f})")
    runner.learn(num_learning_iterations=train_cfg.runner.max_iterations, init_at_random_ep_len=True)
    return runner


if __name__ == "__main__":
    with exit_on_user_error():
        stopped_by = getattr(train(parse_args()), "stop_signal", None)
    if stopped_by is not None:
        raise SystemExit(128 + stopped_by)
