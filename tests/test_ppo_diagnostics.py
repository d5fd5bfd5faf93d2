"""DiagnosedPPO: rsl-rl's PPO, whose update also reports the policy's KL divergence and PPO's clip fraction."""

from __future__ import annotations

import torch
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
from test_utils import DummyEnv, EnvCfg, TrainCfg

from sts_gym.utils.cli import get_args
from sts_gym.utils.ppo import DiagnosedPPO
from sts_gym.utils.task_registry import TaskRegistry


class DiagnosedTrainCfg(TrainCfg):
    runner_class_name = "sts_gym.utils.runner:StsRunner"

    class algorithm(TrainCfg.algorithm):
        class_name = "sts_gym.utils.ppo:DiagnosedPPO"


def _runner(tmp_path):
    reg = TaskRegistry()
    reg.register("dummy", DummyEnv, EnvCfg(), DiagnosedTrainCfg())
    args = get_args(["--device", "cpu", "--logdir", str(tmp_path)])
    env, _ = reg.make_env("dummy", args)
    runner, _ = reg.make_alg_runner(env, "dummy", args)
    return runner


def _collect(runner) -> None:
    """One rollout into the algorithm's storage, as rsl-rl's learn loop gathers it."""
    obs = runner.env.get_observations()
    with torch.inference_mode():
        for _ in range(runner.cfg["num_steps_per_env"]):
            actions = runner.alg.act(obs)
            obs, rewards, dones, extras = runner.env.step(actions)
            runner.alg.process_env_step(obs, rewards, dones, extras)
        runner.alg.compute_returns(obs)


def test_an_unchanged_policy_has_no_kl_and_nothing_clipped(tmp_path):
    runner = _runner(tmp_path)
    assert isinstance(runner.alg, DiagnosedPPO)
    _collect(runner)
    change = runner.alg.policy_change()
    assert abs(change["kl"]) < 1e-6 and change["clip_fraction"] == 0.0


def test_the_update_reports_how_far_it_moved_the_policy(tmp_path):
    runner = _runner(tmp_path)
    _collect(runner)
    losses = runner.alg.update()
    assert losses["kl"] > 0.0 and 0.0 <= losses["clip_fraction"] <= 1.0
    with torch.no_grad():  # a much larger step: a larger divergence, and more samples past the clip
        for p in runner.alg.actor.parameters():
            p.add_(torch.randn_like(p))
    moved = runner.alg.policy_change()
    assert moved["kl"] > losses["kl"] and moved["clip_fraction"] > losses["clip_fraction"]
    assert {"value", "surrogate", "entropy"} <= set(losses)


def test_the_learn_loop_logs_both_to_tensorboard(tmp_path):
    runner = _runner(tmp_path)
    runner.learn(3)
    acc = EventAccumulator(runner.logger.log_dir)
    acc.Reload()
    tags = acc.Tags()["scalars"]
    assert {"Loss/kl", "Loss/clip_fraction"} <= set(tags)
    # On the disk as soon as learn() returns, the last iteration included: the writer is closed (torch's close()
    # drops its file writers), not left to its own thread, which a busy CPU can leave behind the read.
    assert runner.logger.writer.all_writers is None
    assert {tag: acc.Scalars(tag)[-1].step for tag in tags} == dict.fromkeys(tags, 2)
