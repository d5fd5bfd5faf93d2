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
import copy
from pathlib import Path
from typing import Any

import sts_gym.tasks  # noqa: F401  (registers the tasks)
from sts_gym.utils.checkpoints import read_checkpoint
from sts_gym.utils.cli import add_common_args, add_training_args, exit_on_user_error
from sts_gym.utils.distributed import is_main_process
from sts_gym.utils.errors import UserError
from sts_gym.utils.overrides import update_cfg_from_args
from sts_gym.utils.run_folders import DEFAULT_LOG_ROOT, get_load_path, require_writable_folder
from sts_gym.utils.runner import ENV_STATE_KEY
from sts_gym.utils.task_registry import task_registry


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_common_args(p)
    add_training_args(p)
    args = p.parse_args(argv)
    if not args.resume and (args.load_run is not None or args.checkpoint is not None):
        p.error(
            "--load_run/--checkpoint pick the checkpoint to resume from: add --resume "
            "(without it training starts from scratch)"
        )
    if args.action_std_max is not None and not args.resume:
        p.error(
            "--action_std_max caps a resumed policy's action std: add --resume (a new policy starts at the "
            "config's train.actor.distribution_cfg.init_std)"
        )
    return args


def check_before_training(args: argparse.Namespace, env_cfg: Any, train_cfg: Any) -> None:
    """What can be checked before anything is built, each a one-line UserError: the ablation, the --set values,
    that the log folder takes files, and with --resume the checkpoint (readable, and of this curriculum mode)."""
    ablations = tuple(getattr(env_cfg, "ablations", ()))
    if args.ablation is not None and args.ablation not in ablations:
        choose = f"choose one of {', '.join(ablations)}" if ablations else "it defines none"
        raise UserError(f"--ablation {args.ablation!r} is not an ablation of task {args.task}: {choose}")
    env_cfg, train_cfg = copy.deepcopy(env_cfg), copy.deepcopy(train_cfg)
    update_cfg_from_args(env_cfg, train_cfg, args)
    experiment_dir = Path(args.logdir or DEFAULT_LOG_ROOT) / train_cfg.runner.experiment_name
    if is_main_process():
        require_writable_folder(experiment_dir, "--logdir")
    if train_cfg.runner.resume:
        path = get_load_path(str(experiment_dir), train_cfg.runner.load_run, train_cfg.runner.checkpoint)
        saved = ((read_checkpoint(path, "cpu").get("infos") or {}).get(ENV_STATE_KEY) or {}).get("curriculum") or {}
        mode = getattr(getattr(env_cfg, "curriculum", None), "mode", None)
        if saved.get("mode") not in (None, mode):
            raise UserError(
                f"--resume: {path} was trained with curriculum.mode {saved['mode']!r}, this config's is "
                f"{mode!r}, and a run keeps its mode: resume with --set curriculum.mode='{saved['mode']}', "
                "or train the other mode from scratch (without --resume)"
            )


def train(args: argparse.Namespace) -> Any:
    """Train as ``args`` say; returns the runner (its ``stop_signal`` is set if a signal stopped it)."""
    env_cfg, train_cfg = task_registry.get_cfgs(args.task)
    check_before_training(args, env_cfg, train_cfg)
    env_cfg.apply_ablation(args.ablation)
    if args.ablation and not args.run_name:
        train_cfg.runner.run_name = args.ablation
    env, env_cfg = task_registry.make_env(args.task, args=args, env_cfg=env_cfg, training=True)
    runner, train_cfg = task_registry.make_alg_runner(env, args=args, train_cfg=train_cfg)
    if getattr(args, "action_std_max", None) is not None:
        before = runner.cap_action_std(args.action_std_max)
        print(
            f"[sts_gym] action std capped at {args.action_std_max:g}: {sum(b > args.action_std_max for b in before)}"
            f" of {len(before)} joints were above it (max {max(before):.3f})"
        )
    runner.learn(num_learning_iterations=train_cfg.runner.max_iterations, init_at_random_ep_len=True)
    return runner


if __name__ == "__main__":
    with exit_on_user_error():
        stopped_by = getattr(train(parse_args()), "stop_signal", None)
    if stopped_by is not None:
        raise SystemExit(128 + stopped_by)
