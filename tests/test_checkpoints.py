"""Checkpoints on the dummy task: atomic writes."""

from __future__ import annotations

import json
import os
from datetime import datetime

import pytest
import torch
from test_utils import DummyEnv, EnvCfg, TrainCfg

from sts_gym.utils.checkpoints import atomic_write
from sts_gym.utils.helpers import get_args
from sts_gym.utils.runner import StsRunner
from sts_gym.utils.task_registry import TaskRegistry, make_log_dir, write_run_configs


class StsTrainCfg(TrainCfg):
    runner_class_name = "sts_gym.utils.runner:StsRunner"


@pytest.fixture
def registry() -> TaskRegistry:
    reg = TaskRegistry()
    reg.register("dummy", DummyEnv, EnvCfg(), StsTrainCfg())
    return reg


def _runner(registry: TaskRegistry, logdir, *flags: str, task: str = "dummy") -> StsRunner:
    args = get_args(["--device", "cpu", "--logdir", str(logdir), *flags])
    env, _ = registry.make_env(task, args)
    runner, _ = registry.make_alg_runner(env, task, args)
    return runner


def _no_temp_files(folder) -> bool:
    return not [f for f in os.listdir(folder) if f.endswith(".tmp")]


@pytest.fixture
def trained(registry, tmp_path) -> StsRunner:
    """Three iterations on the dummy task, a checkpoint after each."""
    runner = _runner(registry, tmp_path, "--run_name", "first")
    runner.learn(3)
    return runner


# --------------------------------------------------------------------------------------
# Atomic writes
# --------------------------------------------------------------------------------------


def test_atomic_write_replaces_the_file_only_when_complete(tmp_path):
    path = tmp_path / "model_1.pt"
    path.write_bytes(b"old")
    with pytest.raises(RuntimeError):
        with atomic_write(path) as f:
            f.write(b"half of the new")
            raise RuntimeError("disk full")
    assert path.read_bytes() == b"old" and _no_temp_files(tmp_path)
    with atomic_write(path, text=True) as f:
        f.write("new")
    assert path.read_text() == "new" and _no_temp_files(tmp_path)


def test_a_save_that_fails_midway_leaves_the_previous_checkpoint(trained, monkeypatch):
    path = os.path.join(trained.logger.log_dir, "model_2.pt")
    before = open(path, "rb").read()

    def torn_save(obj, f, *args, **kwargs):
        f.write(b"PK\x03\x04 only the start")
        raise KeyboardInterrupt

    monkeypatch.setattr(torch, "save", torn_save)
    with pytest.raises(KeyboardInterrupt):
        trained.save(path)
    assert open(path, "rb").read() == before and _no_temp_files(trained.logger.log_dir)


def test_config_json_that_fails_midway_leaves_the_previous_one(tmp_path, monkeypatch):
    write_run_configs(str(tmp_path), {"args": {"seed": 1}})

    def torn_dump(obj, f, **kwargs):
        f.write('{"se')
        raise OSError("disk full")

    monkeypatch.setattr(json, "dump", torn_dump)
    with pytest.raises(OSError):
        write_run_configs(str(tmp_path), {"args": {"seed": 2}})
    assert json.loads((tmp_path / "args.json").read_text()) == {"seed": 1} and _no_temp_files(tmp_path)


def test_two_runs_started_in_the_same_second_get_their_own_folders(tmp_path):
    now = datetime(2026, 3, 4, 5, 6, 7)
    first = make_log_dir(str(tmp_path), "exp", "run", now)
    second = make_log_dir(str(tmp_path), "exp", "run", now)
    assert first != second and os.path.isdir(first) and os.path.isdir(second)
