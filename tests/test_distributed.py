"""Tests for sts_gym.utils.distributed (CPU only; no NCCL process group is started)."""

from __future__ import annotations

import json
import os

import pytest
import torch

from sts_gym.envs.base.base_config import BaseConfig
from sts_gym.utils import distributed as dist_mod
from sts_gym.utils.cli import get_args
from sts_gym.utils.distributed import (
    DistInfo,
    configure_distributed,
    dist_info_from_env,
    is_main_process,
    rank_seed,
)
from sts_gym.utils.task_registry import TaskRegistry, write_run_configs

TORCHRUN_VARS = ("WORLD_SIZE", "RANK", "LOCAL_RANK")


def torchrun_env(world_size: int, rank: int, local_rank: int | None = None) -> dict[str, str]:
    local_rank = rank if local_rank is None else local_rank
    return {"WORLD_SIZE": str(world_size), "RANK": str(rank), "LOCAL_RANK": str(local_rank)}


@pytest.fixture(autouse=True)
def clean_env(monkeypatch):
    for name in (*TORCHRUN_VARS, "NCCL_NVLS_ENABLE"):
        monkeypatch.delenv(name, raising=False)


# --------------------------------------------------------------------------------------
# dist_info_from_env
# --------------------------------------------------------------------------------------


def test_dist_info_defaults_to_single_process():
    info = dist_info_from_env({})
    assert info == DistInfo(world_size=1, rank=0, local_rank=0)
    assert not info.is_distributed and info.is_main
    assert dist_info_from_env() == info  # os.environ, cleaned by the fixture


def test_dist_info_parses_torchrun_vars(monkeypatch):
    info = dist_info_from_env(torchrun_env(4, 3, 1))
    assert (info.world_size, info.rank, info.local_rank) == (4, 3, 1)
    assert info.is_distributed and not info.is_main
    for k, v in torchrun_env(2, 0).items():
        monkeypatch.setenv(k, v)
    info = dist_info_from_env()
    assert info.is_distributed and info.is_main


@pytest.mark.parametrize(
    "env, message",
    [
        ({"WORLD_SIZE": "two"}, "WORLD_SIZE='two' is not an integer"),
        ({"WORLD_SIZE": "2", "RANK": "1.0", "LOCAL_RANK": "1"}, "RANK='1.0' is not an integer"),
        ({"WORLD_SIZE": "0"}, "WORLD_SIZE=0 must be >= 1"),
        ({"WORLD_SIZE": "2", "RANK": "2", "LOCAL_RANK": "0"}, r"RANK=2 must be in \[0, WORLD_SIZE=2\)"),
        ({"WORLD_SIZE": "2", "RANK": "1", "LOCAL_RANK": "2"}, r"LOCAL_RANK=2 must be in \[0, WORLD_SIZE=2\)"),
        ({"WORLD_SIZE": "2", "RANK": "-1", "LOCAL_RANK": "0"}, "RANK=-1 must be in"),
        ({"WORLD_SIZE": "2"}, "RANK and LOCAL_RANK not set; launch with: torchrun"),
        ({"WORLD_SIZE": "2", "RANK": "1"}, "LOCAL_RANK not set"),
    ],
)
def test_dist_info_rejects_bad_values(env, message):
    with pytest.raises(ValueError, match=message):
        dist_info_from_env(env)


def test_is_main_process(monkeypatch):
    assert is_main_process(DistInfo(2, 0, 0)) and not is_main_process(DistInfo(2, 1, 1))
    assert is_main_process()  # single process
    for k, v in torchrun_env(2, 1).items():
        monkeypatch.setenv(k, v)
    assert not is_main_process()


# --------------------------------------------------------------------------------------
# configure_distributed
# --------------------------------------------------------------------------------------


def test_configure_single_process():
    device, seed = configure_distributed(get_args(["--device", "cpu", "--seed", "3"]), DistInfo(), device_count=0)
    assert (device, seed) == ("cpu", 3)
    device, seed = configure_distributed(get_args([]), DistInfo(), base_seed=9, device_count=2)
    assert (device, seed) == ("cuda:0", 9)
    assert configure_distributed(get_args(["--device", "cuda:1"]), DistInfo(), device_count=2) == ("cuda:1", None)


def test_configure_distributed_devices_and_per_rank_seeds():
    args = get_args(["--distributed", "--seed", "10"])
    results = [configure_distributed(args, DistInfo(4, r, r), device_count=4) for r in range(4)]
    assert [d for d, _ in results] == ["cuda:0", "cuda:1", "cuda:2", "cuda:3"]
    seeds = [s for _, s in results]
    assert seeds == [10, 11, 12, 13] and len(set(seeds)) == 4

    # Two nodes x 2 GPUs: device follows LOCAL_RANK, seed follows global RANK.
    assert configure_distributed(args, DistInfo(4, 3, 1), device_count=2) == ("cuda:1", 13)
    # Seed from the config when --seed is absent; "--device cuda" is accepted.
    args = get_args(["--distributed", "--device", "cuda"])
    assert configure_distributed(args, DistInfo(2, 1, 1), base_seed=1, device_count=2) == ("cuda:1", 2)


def test_configure_distributed_random_seed_differs_per_rank():
    args = get_args(["--distributed", "--seed", "-1"])
    seeds = {configure_distributed(args, DistInfo(2, r % 2, r % 2), device_count=2)[1] for r in range(6)}
    assert len(seeds) > 1 and all(s >= 0 for s in seeds)
    assert rank_seed(5, 3) == 8 and rank_seed(-1, 0) >= 0


def test_configure_distributed_reads_os_environ(monkeypatch):
    for k, v in torchrun_env(2, 1).items():
        monkeypatch.setenv(k, v)
    assert configure_distributed(get_args(["--distributed", "--seed", "0"]), device_count=2) == ("cuda:1", 1)


def test_distributed_flag_without_torchrun():
    with pytest.raises(RuntimeError, match=r"WORLD_SIZE > 1 set by torchrun.*torchrun --nproc_per_node=N"):
        configure_distributed(get_args(["--distributed"]), DistInfo(), device_count=8)


def test_torchrun_without_distributed_flag():
    with pytest.raises(RuntimeError, match="WORLD_SIZE=2 .* --distributed was not passed; add --distributed"):
        configure_distributed(get_args([]), DistInfo(2, 0, 0), device_count=2)


def test_distributed_gpu_errors():
    args = get_args(["--distributed"])
    with pytest.raises(RuntimeError, match="needs CUDA GPUs"):
        configure_distributed(args, DistInfo(2, 0, 0), device_count=0)
    with pytest.raises(RuntimeError, match=r"LOCAL_RANK=2 needs cuda:2, but only 2 GPU\(s\).*--nproc_per_node <= 2"):
        configure_distributed(args, DistInfo(4, 2, 2), device_count=2)
    if not torch.cuda.is_available():  # real device query on this machine
        with pytest.raises(RuntimeError, match="needs CUDA GPUs"):
            configure_distributed(args, DistInfo(2, 0, 0))


@pytest.mark.parametrize("device", ["cpu", "cuda:1"])
def test_distributed_device_conflict(device):
    with pytest.raises(ValueError, match=f"--device '{device}' conflicts .* must use cuda:0"):
        configure_distributed(get_args(["--distributed", "--device", device]), DistInfo(2, 0, 0), device_count=2)


def test_nvls_disabled():
    assert "NCCL_NVLS_ENABLE" not in os.environ
    configure_distributed(get_args(["--distributed"]), DistInfo(2, 0, 0), device_count=2)
    assert os.environ["NCCL_NVLS_ENABLE"] == "0"


def test_nvls_disabled_single_process_too():
    configure_distributed(get_args(["--device", "cpu"]), DistInfo(), device_count=0)
    assert os.environ["NCCL_NVLS_ENABLE"] == "0"


def test_nvls_user_value_kept_with_warning(monkeypatch):
    monkeypatch.setenv("NCCL_NVLS_ENABLE", "1")
    with pytest.warns(UserWarning, match="NCCL_NVLS_ENABLE='1' enables NVLink multicast"):
        configure_distributed(get_args(["--distributed"]), DistInfo(2, 0, 0), device_count=2)
    assert os.environ["NCCL_NVLS_ENABLE"] == "1"


# --------------------------------------------------------------------------------------
# Only rank 0 writes
# --------------------------------------------------------------------------------------


class _Cfg(BaseConfig):
    seed = 1

    class env:
        num_envs = 2
        num_actions = 1


def test_write_run_configs_only_on_rank_zero(tmp_path):
    configs = {"env_cfg": _Cfg(), "extra": {"a": torch.tensor([1.0, 2.0])}, "args": get_args([])}
    assert write_run_configs(str(tmp_path / "r1"), configs, DistInfo(2, 1, 1)) == []
    assert not (tmp_path / "r1").exists()
    assert write_run_configs(None, configs, DistInfo()) == []

    paths = write_run_configs(str(tmp_path / "r0"), configs, DistInfo(2, 0, 0))
    assert sorted(os.path.basename(p) for p in paths) == ["args.json", "env_cfg.json", "extra.json"]
    with open(tmp_path / "r0" / "env_cfg.json") as f:
        assert json.load(f) == {"seed": 1, "env": {"num_envs": 2, "num_actions": 1}}
    with open(tmp_path / "r0" / "extra.json") as f:
        assert json.load(f) == {"a": [1.0, 2.0]}


class _TrainCfg(BaseConfig):
    seed = 1
    runner_class_name = f"{__name__}:FakeRunner"

    class runner:
        num_steps_per_env = 2
        save_interval = 1
        max_iterations = 1
        experiment_name = "exp"
        run_name = "r"
        resume = False
        load_run = -1
        checkpoint = -1

    class algorithm:
        class_name = "PPO"

    class actor:
        class_name = "MLPModel"

    class critic:
        class_name = "MLPModel"


class FakeRunner:
    """Records its arguments instead of starting NCCL."""

    def __init__(self, env, train_cfg: dict, log_dir: str | None = None, device: str = "cpu") -> None:
        self.env, self.cfg, self.log_dir, self.device = env, train_cfg, log_dir, device


class _FakeEnv:
    def __init__(self, cfg, device: str = "cpu", headless: bool = True) -> None:
        self.cfg, self.device, self.num_envs = cfg, device, cfg.env.num_envs


@pytest.mark.parametrize("rank", [0, 1])
def test_make_alg_runner_writes_only_on_rank_zero(rank, tmp_path, monkeypatch):
    for k, v in torchrun_env(2, rank).items():
        monkeypatch.setenv(k, v)
    # Pretend two GPUs exist; FakeRunner never touches them.
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 2)
    registry = TaskRegistry()
    registry.register("fake", _FakeEnv, _Cfg(), _TrainCfg())
    args = get_args(["--distributed", "--seed", "100", "--logdir", str(tmp_path)])

    env_cfg, _ = registry.get_cfgs("fake")
    env_cfg.seed = 100 + rank  # what make_env would have set on this rank
    env = _FakeEnv(env_cfg, device=f"cuda:{rank}")
    runner, train_cfg = registry.make_alg_runner(env, "fake", args)

    assert isinstance(runner, FakeRunner) and runner.device == f"cuda:{rank}"
    assert train_cfg.seed == 100 + rank and dist_mod.dist_info_from_env().rank == rank
    if rank == 0:
        assert runner.log_dir is not None and runner.log_dir.startswith(str(tmp_path / "exp"))
        assert sorted(os.listdir(runner.log_dir)) == ["args.json", "env_cfg.json", "rsl_rl_cfg.json", "train_cfg.json"]
    else:
        assert runner.log_dir is None
        assert not (tmp_path / "exp").exists()
