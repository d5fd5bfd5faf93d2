"""Tests for sts_gym.utils: configs, seeding, command line, devices, overrides, task registry (quaternion math:
test_math.py; run folders: test_run_folders.py)."""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import random
import subprocess
import sys
import warnings

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from sts_gym.envs.base.base_config import BaseConfig
from sts_gym.utils.cli import add_common_args, get_args
from sts_gym.utils.configs import class_to_dict, train_cfg_to_rsl_rl, update_class_from_dict
from sts_gym.utils.devices import CPU_DEFAULT_NUM_ENVS, resolve_device
from sts_gym.utils.overrides import update_cfg_from_args
from sts_gym.utils.run_folders import DEFAULT_LOG_ROOT, STS_GYM_ROOT_DIR
from sts_gym.utils.seeding import set_seed
from sts_gym.utils.task_registry import TaskRegistry, make_log_dir, resolve_runner_class

# --------------------------------------------------------------------------------------
# Configs used throughout
# --------------------------------------------------------------------------------------


class EnvCfg(BaseConfig):
    seed = 1

    class env:
        num_envs = 8
        num_observations = 5
        num_privileged_obs = 7
        num_actions = 3
        episode_length = 20

    class rewards:
        class scales:
            upright = 1.0
            torque = -1e-4

        tags = ["a", "b"]


class TrainCfg(BaseConfig):
    seed = 1
    runner_class_name = "rsl_rl.runners:OnPolicyRunner"
    obs_groups = {"actor": ["policy"], "critic": ["critic"]}

    class runner:
        num_steps_per_env = 4
        max_iterations = 2
        save_interval = 1
        experiment_name = "dummy"
        run_name = ""
        resume = False
        load_run = -1
        checkpoint = -1
        logger = "tensorboard"
        check_for_nan = True

    class algorithm:
        class_name = "PPO"
        num_learning_epochs = 1
        num_mini_batches = 2
        learning_rate = 1e-3
        schedule = "adaptive"
        gamma = 0.99
        lam = 0.95
        entropy_coef = 0.01
        desired_kl = 0.01
        max_grad_norm = 1.0

    class actor:
        class_name = "MLPModel"
        hidden_dims = [16, 16]
        activation = "elu"
        obs_normalization = False

        class distribution_cfg:
            class_name = "GaussianDistribution"
            init_std = 1.0

    class critic:
        class_name = "MLPModel"
        hidden_dims = [16, 16]
        activation = "elu"
        obs_normalization = False


class DummyEnv:
    """Minimal rsl-rl VecEnv: random observations, reward = -|action|^2."""

    def __init__(self, cfg, device: str = "cpu", headless: bool = True) -> None:
        self.cfg = cfg
        self.device = device
        self.headless = headless
        self.num_envs = cfg.env.num_envs
        self.num_actions = cfg.env.num_actions
        self.max_episode_length = cfg.env.episode_length
        self.episode_length_buf = torch.zeros(self.num_envs, dtype=torch.long, device=device)

    def get_observations(self) -> TensorDict:
        n = self.num_envs
        return TensorDict(
            {
                "policy": torch.randn(n, self.cfg.env.num_observations, device=self.device),
                "critic": torch.randn(n, self.cfg.env.num_privileged_obs, device=self.device),
            },
            batch_size=[n],
        )

    def step(self, actions: torch.Tensor):
        self.episode_length_buf += 1
        time_outs = self.episode_length_buf >= self.max_episode_length
        self.episode_length_buf[time_outs] = 0
        rewards = -(actions**2).sum(dim=-1)
        return self.get_observations(), rewards, time_outs.long(), {"time_outs": time_outs, "log": {}}


class RecordingRunner:
    """Stand-in runner used to check runner-class resolution."""

    def __init__(self, env, train_cfg: dict, log_dir: str | None = None, device: str = "cpu") -> None:
        self.env, self.cfg, self.log_dir, self.device = env, train_cfg, log_dir, device


# --------------------------------------------------------------------------------------
# BaseConfig / class_to_dict / update_class_from_dict
# --------------------------------------------------------------------------------------


def test_base_config_instantiates_nested_classes_and_subclass_overrides_compose():
    class Derived(EnvCfg):
        class env(EnvCfg.env):
            num_envs = 2

        class rewards(EnvCfg.rewards):
            class scales(EnvCfg.rewards.scales):
                torque = -1.0

    cfg = Derived()
    assert not isinstance(cfg.env, type) and not isinstance(cfg.rewards.scales, type)
    assert cfg.env.num_envs == 2 and cfg.env.num_actions == 3  # inherited field kept
    assert cfg.rewards.scales.torque == -1.0 and cfg.rewards.scales.upright == 1.0
    assert EnvCfg().env.num_envs == 8  # parent untouched


def test_base_config_instances_do_not_share_mutables():
    a, b = EnvCfg(), EnvCfg()
    a.env.num_envs = 99
    a.rewards.tags.append("c")
    assert b.env.num_envs == 8 and b.rewards.tags == ["a", "b"]
    assert EnvCfg.rewards.tags == ["a", "b"]


def test_base_config_instances_own_their_dataclass_values_and_set_reaches_dict_keys():
    @dataclasses.dataclass
    class Spec:
        weight: float
        params: dict = dataclasses.field(default_factory=dict)

    class Cfg(BaseConfig):
        class terms:
            a = Spec(1.0, {"k": 2.0})

    x, y = Cfg(), Cfg()
    update_cfg_from_args(x, None, get_args(["--set", "terms.a.weight=0", "--set", "terms.a.params.k=3"]))
    assert x.terms.a == Spec(0, {"k": 3}) and y.terms.a == Spec(1.0, {"k": 2.0}) and Cfg.terms.a.weight == 1.0
    with pytest.raises(ValueError, match=r"terms\.a\.params has no field 'j'; known fields: k"):
        update_cfg_from_args(x, None, get_args(["--set", "terms.a.params.j=3"]))


def test_class_to_dict_roundtrip_and_skips_private_and_methods():
    class Cfg(BaseConfig):
        _private = 1
        items = [1, (2, 3)]

        class sub:
            x = 1.5

            def method(self):
                return 0

        class listed:
            pass

    cfg = Cfg()
    cfg.objs = [cfg.sub]
    d = cfg.to_dict()
    assert d == {"items": [1, [2, 3]], "sub": {"x": 1.5}, "listed": {}, "objs": [{"x": 1.5}]}
    assert class_to_dict(Cfg)["sub"] == {"x": 1.5}  # works on the class too
    json.dumps(class_to_dict(TrainCfg()))  # JSON-able

    update_class_from_dict(cfg, {"sub": {"x": 3.0}, "items": [9], "new_field": 2})
    assert cfg.sub.x == 3.0 and cfg.items == [9] and cfg.new_field == 2
    with pytest.raises(AttributeError, match="no attribute 'typo'"):
        update_class_from_dict(cfg, {"sub": {"typo": 1}}, strict=True)


def test_update_class_from_dict_replaces_plain_dicts():
    cfg = TrainCfg()
    update_class_from_dict(cfg, {"obs_groups": {"actor": ["policy"]}, "runner": {"max_iterations": 7}})
    assert cfg.obs_groups == {"actor": ["policy"]}
    assert cfg.runner.max_iterations == 7 and cfg.runner.save_interval == 1


# --------------------------------------------------------------------------------------
# set_seed
# --------------------------------------------------------------------------------------


def test_set_seed_reproducible_and_random():
    assert set_seed(123) == 123
    a = (random.random(), np.random.rand(), torch.rand(1).item())
    set_seed(123)
    assert a == (random.random(), np.random.rand(), torch.rand(1).item())
    s = set_seed(-1)
    assert isinstance(s, int) and 0 <= s < 2**32
    for bad in (-2, 2**32, 1.5):
        with pytest.raises(ValueError, match="Seed must be"):
            set_seed(bad)


# --------------------------------------------------------------------------------------
# get_args / add_common_args
# --------------------------------------------------------------------------------------


def test_get_args_defaults():
    args = get_args([])
    assert args.task == "g1_sts" and args.logdir == DEFAULT_LOG_ROOT
    assert DEFAULT_LOG_ROOT == os.path.join(STS_GYM_ROOT_DIR, "logs")
    assert os.path.isdir(os.path.join(STS_GYM_ROOT_DIR, "sts_gym"))
    for name in ("resume", "headless", "distributed"):
        assert getattr(args, name) is False
    for name in (
        "experiment_name",
        "run_name",
        "load_run",
        "checkpoint",
        "num_envs",
        "seed",
        "max_iterations",
        "device",
        "ablation",
    ):
        assert getattr(args, name) is None


def test_get_args_parses_flags():
    args = get_args(
        "--task t --resume --experiment_name e --run_name r --load_run -1 --checkpoint 50 --headless "
        "--num_envs 16 --seed 3 --max_iterations 10 --device CUDA:1 --distributed --ablation no_curriculum "
        "--logdir /tmp/x".split()
    )
    assert (args.task, args.resume, args.experiment_name, args.run_name) == ("t", True, "e", "r")
    assert (args.load_run, args.checkpoint, args.headless, args.num_envs) == ("-1", 50, True, 16)
    assert (args.seed, args.max_iterations, args.device, args.distributed) == (3, 10, "cuda:1", True)
    assert (args.ablation, args.logdir) == ("no_curriculum", "/tmp/x")


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--num_envs", "0"], "--num_envs: must be a positive integer, got 0"),
        (["--num_envs", "-4"], "--num_envs: must be a positive integer"),
        (["--num_envs", "many"], "--num_envs: must be a positive integer, got 'many'"),
        (["--max_iterations", "0"], "--max_iterations: must be a positive integer"),
        (["--device", "tpu"], "--device: must be 'cpu', 'cuda' or 'cuda:N'"),
        (["--seed", "-5"], "--seed: must be -1"),
        (["--checkpoint", "-3"], "--checkpoint: must be >= 0"),
    ],
)
def test_get_args_rejects_bad_values(argv, message, capsys):
    with pytest.raises(SystemExit):
        get_args(argv)
    assert message in capsys.readouterr().err


def test_add_common_args_extends_custom_parser():
    parser = argparse.ArgumentParser()
    parser.add_argument("--episodes", type=int, default=5)
    assert add_common_args(parser) is parser
    args = parser.parse_args(["--episodes", "2", "--num_envs", "4"])
    assert args.episodes == 2 and args.num_envs == 4 and args.task == "g1_sts"


# --------------------------------------------------------------------------------------
# resolve_device
# --------------------------------------------------------------------------------------


def test_resolve_device():
    with pytest.warns(UserWarning, match="CPU, which is slow"):
        assert resolve_device(None, device_count=0) == "cpu"
    assert resolve_device(None, device_count=2) == "cuda:0"
    assert resolve_device("cpu", device_count=0) == "cpu"
    assert resolve_device("cuda", device_count=1) == "cuda:0"
    assert resolve_device("cuda:1", device_count=2) == "cuda:1"
    with pytest.raises(ValueError, match="CUDA is not available"):
        resolve_device("cuda", device_count=0)
    with pytest.raises(ValueError, match=r"2 CUDA device\(s\) visible \(cuda:0, cuda:1\)"):
        resolve_device("cuda:2", device_count=2)
    with pytest.raises(ValueError, match="Unknown device 'gpu0'"):
        resolve_device("gpu0", device_count=2)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert resolve_device(None) in ("cpu", "cuda:0")  # real torch query


# --------------------------------------------------------------------------------------
# update_cfg_from_args / train_cfg_to_rsl_rl
# --------------------------------------------------------------------------------------


def test_update_cfg_from_args_overrides_only_given_values():
    env_cfg, train_cfg = EnvCfg(), TrainCfg()
    update_cfg_from_args(env_cfg, train_cfg, get_args([]))
    assert env_cfg.env.num_envs == 8 and train_cfg.runner.max_iterations == 2 and train_cfg.runner.resume is False

    args = get_args(
        "--num_envs 3 --seed 7 --max_iterations 9 --resume --experiment_name e --run_name r "
        "--load_run myrun --checkpoint 4".split()
    )
    out = update_cfg_from_args(env_cfg, train_cfg, args)
    assert out == (env_cfg, train_cfg)
    assert env_cfg.env.num_envs == 3 and env_cfg.seed == 7 and train_cfg.seed == 7
    r = train_cfg.runner
    assert (r.max_iterations, r.resume, r.experiment_name, r.run_name, r.load_run, r.checkpoint) == (
        9,
        True,
        "e",
        "r",
        "myrun",
        4,
    )
    assert update_cfg_from_args(None, None, args) == (None, None)
    assert update_cfg_from_args(env_cfg, None, argparse.Namespace()) == (env_cfg, None)  # missing attrs ok


def test_train_cfg_to_rsl_rl_flattens():
    flat = train_cfg_to_rsl_rl(TrainCfg())
    assert flat["num_steps_per_env"] == 4 and flat["save_interval"] == 1 and flat["max_iterations"] == 2
    assert flat["algorithm"]["class_name"] == "PPO" and flat["algorithm"]["num_mini_batches"] == 2
    assert flat["actor"]["distribution_cfg"] == {"class_name": "GaussianDistribution", "init_std": 1.0}
    assert flat["critic"]["hidden_dims"] == [16, 16]
    assert flat["obs_groups"] == {"actor": ["policy"], "critic": ["critic"]}
    assert flat["seed"] == 1
    assert "runner" not in flat and "runner_class_name" not in flat
    json.dumps(flat)


def test_train_cfg_to_rsl_rl_errors():
    class NoClassName(TrainCfg):
        class critic:
            hidden_dims = [8]

    with pytest.raises(ValueError, match="train_cfg.critic must be a config section with a 'class_name'"):
        train_cfg_to_rsl_rl(NoClassName())

    class Clash(TrainCfg):
        save_interval = 3

    with pytest.raises(ValueError, match="keep only one"):
        train_cfg_to_rsl_rl(Clash())

    class NoSteps(TrainCfg):
        class runner:
            save_interval = 1

    with pytest.raises(ValueError, match="num_steps_per_env is required"):
        train_cfg_to_rsl_rl(NoSteps())

    class NoGroups(BaseConfig):
        runner = TrainCfg.runner
        algorithm = TrainCfg.algorithm
        actor = TrainCfg.actor
        critic = TrainCfg.critic

    assert train_cfg_to_rsl_rl(NoGroups())["obs_groups"] == {}  # rsl-rl's fallback resolution


# --------------------------------------------------------------------------------------
# Task registry
# --------------------------------------------------------------------------------------


@pytest.fixture
def registry() -> TaskRegistry:
    reg = TaskRegistry()
    reg.register("dummy", DummyEnv, EnvCfg(), TrainCfg())
    return reg


def test_registry_import_is_light():
    code = (
        "import sys, sts_gym.utils, sts_gym.utils.task_registry;"
        "bad=[m for m in ('mujoco','mujoco_warp','warp','rsl_rl') if m in sys.modules];"
        "assert not bad, bad"
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=STS_GYM_ROOT_DIR)


def test_registry_unknown_task_lists_registered(registry):
    for call in (
        registry.get_task_class,
        registry.get_cfgs,
        registry.make_env,
        lambda name: registry.build_env(name, EnvCfg(), "cpu"),
    ):
        with pytest.raises(ValueError, match=r"^unknown --task 'nope'; registered tasks: dummy \("):
            call("nope")


def test_registry_get_cfgs_are_deep_copies(registry):
    env_cfg, train_cfg = registry.get_cfgs("dummy")
    env_cfg.env.num_envs = 1000
    env_cfg.rewards.tags.append("x")
    train_cfg.runner.max_iterations = 1000
    env_cfg2, train_cfg2 = registry.get_cfgs("dummy")
    assert env_cfg2.env.num_envs == 8 and env_cfg2.rewards.tags == ["a", "b"]
    assert train_cfg2.runner.max_iterations == 2
    assert registry.get_task_class("dummy") is DummyEnv


def test_registry_register_duplicate_and_classes(registry):
    registry.register("dummy", DummyEnv, EnvCfg, TrainCfg)  # same class again: fine; classes instantiated
    assert isinstance(registry.get_cfgs("dummy")[0], EnvCfg)
    with pytest.raises(ValueError, match="already registered"):
        registry.register("dummy", RecordingRunner, EnvCfg(), TrainCfg())
    registry.register("dummy", RecordingRunner, EnvCfg(), TrainCfg(), overwrite=True)


def test_make_env_applies_args_and_seed(registry):
    args = get_args(["--num_envs", "5", "--seed", "11", "--device", "cpu", "--headless"])
    env, env_cfg = registry.make_env("dummy", args)
    assert isinstance(env, DummyEnv) and env.cfg is env_cfg
    assert env.num_envs == 5 and env.device == "cpu" and env.headless is True and env_cfg.seed == 11
    assert registry.get_cfgs("dummy")[0].env.num_envs == 8  # defaults untouched

    given = EnvCfg()
    env2, cfg2 = registry.make_env("dummy", get_args(["--device", "cpu"]), env_cfg=given)
    assert cfg2 is given and env2.num_envs == 8


def test_make_env_caps_num_envs_on_cpu(registry):
    class Big(EnvCfg):
        class env(EnvCfg.env):
            num_envs = 4096

    class BigWithCpuDefault(EnvCfg):
        class env(EnvCfg.env):
            num_envs = 4096
            num_envs_cpu = 4

    cpu = get_args(["--device", "cpu"])
    assert registry.make_env("dummy", cpu, env_cfg=Big())[0].num_envs == CPU_DEFAULT_NUM_ENVS
    assert registry.make_env("dummy", cpu, env_cfg=BigWithCpuDefault())[0].num_envs == 4
    env, _ = registry.make_env("dummy", get_args(["--device", "cpu", "--num_envs", "100"]), env_cfg=Big())
    assert env.num_envs == 100


def test_build_env_and_runner_take_explicit_arguments(registry, tmp_path, monkeypatch):
    """No command line: the env gets the config's num_envs (no CPU cap), the device given and the config's seed; the
    runner is on the env's device, takes the env's seed, makes no run folder and loads nothing."""
    monkeypatch.chdir(tmp_path)
    env_cfg, train_cfg = registry.get_cfgs("dummy")
    env_cfg.env.num_envs, env_cfg.seed = 4 * CPU_DEFAULT_NUM_ENVS, 21
    train_cfg.runner.resume = True  # build_runner never resumes
    env = registry.build_env("dummy", env_cfg, "cpu")
    assert env.cfg is env_cfg and env.num_envs == 4 * CPU_DEFAULT_NUM_ENVS and env.device == "cpu" and env.headless
    assert torch.initial_seed() == 21 and env_cfg.seed == 21
    runner = registry.build_runner(env, train_cfg)
    from rsl_rl.runners import OnPolicyRunner

    assert type(runner) is OnPolicyRunner and runner.logger.log_dir is None and train_cfg.seed == 21
    assert runner.current_learning_iteration == 0 and os.listdir(tmp_path) == []

    class Custom(TrainCfg):
        runner_class_name = f"{__name__}:RecordingRunner"

    recorded = registry.build_runner(env, Custom())
    assert isinstance(recorded, RecordingRunner) and recorded.device == "cpu" and recorded.log_dir is None

    env_cfg.seed = -1  # a random seed, written back
    registry.build_env("dummy", env_cfg, "cpu")
    assert 0 <= env_cfg.seed == torch.initial_seed()


def test_make_alg_runner_trains_saves_and_resumes(registry, tmp_path):
    args = get_args(["--device", "cpu", "--seed", "5", "--logdir", str(tmp_path), "--run_name", "first"])
    env, _ = registry.make_env("dummy", args)
    runner, train_cfg = registry.make_alg_runner(env, "dummy", args)
    from rsl_rl.runners import OnPolicyRunner

    assert type(runner) is OnPolicyRunner and train_cfg.seed == 5
    log_dir = runner.logger.log_dir
    assert os.path.dirname(log_dir) == str(tmp_path / "dummy") and log_dir.endswith("_first")
    for name in ("env_cfg", "train_cfg", "rsl_rl_cfg", "args"):
        assert os.path.isfile(os.path.join(log_dir, f"{name}.json"))
    with open(os.path.join(log_dir, "train_cfg.json")) as f:
        assert json.load(f)["runner"]["run_name"] == "first"
    with open(os.path.join(log_dir, "rsl_rl_cfg.json")) as f:
        assert json.load(f)["obs_groups"] == {"actor": ["policy"], "critic": ["critic"]}

    runner.learn(2)
    assert sorted(f for f in os.listdir(log_dir) if f.endswith(".pt")) == ["model_0.pt", "model_1.pt"]

    # Resume: loads the latest checkpoint of the experiment, logs into a new run folder.
    args2 = get_args(["--device", "cpu", "--logdir", str(tmp_path), "--resume", "--run_name", "second"])
    runner2, train_cfg2 = registry.make_alg_runner(env, "dummy", args2)
    assert train_cfg2.runner.resume is True
    assert runner2.current_learning_iteration == 1
    assert runner2.logger.log_dir != log_dir
    for p1, p2 in zip(runner.alg.actor.parameters(), runner2.alg.actor.parameters()):
        torch.testing.assert_close(p1, p2)


def test_make_alg_runner_without_logging_and_custom_runner(registry, tmp_path):
    env, _ = registry.make_env("dummy", get_args(["--device", "cpu"]))
    runner, _ = registry.make_alg_runner(env, "dummy", get_args(["--device", "cpu"]), log_root=None)
    assert runner.logger.log_dir is None
    runner.learn(1)  # no files written anywhere

    class Custom(TrainCfg):
        runner_class_name = f"{__name__}:RecordingRunner"

    runner, _ = registry.make_alg_runner(
        env, args=get_args(["--device", "cpu"]), train_cfg=Custom(), log_root=str(tmp_path)
    )
    assert isinstance(runner, RecordingRunner) and runner.device == "cpu"
    assert runner.cfg["num_steps_per_env"] == 4 and runner.log_dir.startswith(str(tmp_path / "dummy"))
    with pytest.raises(ValueError, match="needs either a task name or a train_cfg"):
        registry.make_alg_runner(env)


def test_make_alg_runner_resume_without_checkpoint_fails_clearly(registry, tmp_path):
    env, _ = registry.make_env("dummy", get_args(["--device", "cpu"]))
    args = get_args(["--device", "cpu", "--logdir", str(tmp_path), "--resume"])
    with pytest.raises(FileNotFoundError, match="does not exist"):
        registry.make_alg_runner(env, "dummy", args)
    assert not (tmp_path / "dummy").exists()  # nothing written on failure


def test_resolve_runner_class():
    from rsl_rl.runners import DistillationRunner, OnPolicyRunner

    assert resolve_runner_class(None) is OnPolicyRunner
    assert resolve_runner_class("OnPolicyRunner") is OnPolicyRunner
    assert resolve_runner_class("rsl_rl.runners.DistillationRunner") is DistillationRunner
    assert resolve_runner_class("rsl_rl.runners:OnPolicyRunner") is OnPolicyRunner
    assert resolve_runner_class(f"{__name__}:RecordingRunner") is RecordingRunner
    with pytest.raises(ImportError, match="Cannot import module 'no_such_pkg'"):
        resolve_runner_class("no_such_pkg:Runner")
    with pytest.raises(ValueError, match="has no attribute 'Nope'"):
        resolve_runner_class("rsl_rl.runners:Nope")
    with pytest.raises(TypeError, match="not a class"):
        resolve_runner_class("os.path:join")


def test_make_log_dir(tmp_path):
    from datetime import datetime

    now = datetime(2026, 3, 4, 5, 6, 7)
    root = str(tmp_path)
    assert make_log_dir(root, "exp", "run", now) == os.path.join(root, "exp", "2026-03-04_05-06-07_run")
    assert make_log_dir(root, "exp", "", now) == os.path.join(root, "exp", "2026-03-04_05-06-07")
    assert os.path.isdir(os.path.join(root, "exp", "2026-03-04_05-06-07_run"))  # created, i.e. claimed
    with pytest.raises(ValueError, match="experiment_name is empty"):
        make_log_dir(root, "", "run")
