"""Train a registered task with rsl-rl's PPO.

    python sts_gym/scripts/train.py --task=g1_sts [--num_envs 4096 --max_iterations 1500 --ablation cop_off ...]
    torchrun --nproc_per_node=N sts_gym/scripts/train.py --task=g1_sts --distributed
"""

from __future__ import annotations

import sts_gym.envs  # noqa: F401  (registers the tasks)
from sts_gym.utils.helpers import get_args
from sts_gym.utils.task_registry import task_registry


def train(args) -> None:
    env_cfg, train_cfg = task_registry.get_cfgs(args.task)
    env_cfg.apply_ablation(args.ablation)
    if args.ablation and not args.run_name:
        train_cfg.runner.run_name = args.ablation
    env, env_cfg = task_registry.make_env(args.task, args=args, env_cfg=env_cfg)
    runner, train_cfg = task_registry.make_alg_runner(env, args=args, train_cfg=train_cfg)
    runner.learn(num_learning_iterations=train_cfg.runner.max_iterations, init_at_random_ep_len=True)


if __name__ == "__main__":
    train(get_args(description=__doc__))
