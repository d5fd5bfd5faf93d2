"""Checkpoints on the dummy task: atomic writes, torn files skipped, one-line errors, resume, time limit."""

from __future__ import annotations

import errno
import json
import os
import subprocess
import sys
import time
from datetime import datetime

import pytest
import torch
from test_utils import DummyEnv, EnvCfg, TrainCfg

from sts_gym.utils.checkpoints import (
    CheckpointError,
    CheckpointUnreadableError,
    DiskFullError,
    atomic_write,
    read_checkpoint,
    remove_stale_temporaries,
)
from sts_gym.utils.cli import get_args
from sts_gym.utils.run_folders import STS_GYM_ROOT_DIR, get_load_path
from sts_gym.utils.runner import LEARNING_RATE_KEY, StsRunner, TimeBudget
from sts_gym.utils.task_registry import TaskRegistry, make_log_dir, write_run_configs


class StsTrainCfg(TrainCfg):
    runner_class_name = "sts_gym.utils.runner:StsRunner"


class WiderObsCfg(EnvCfg):
    class env(EnvCfg.env):
        num_observations = 6


@pytest.fixture
def registry() -> TaskRegistry:
    reg = TaskRegistry()
    reg.register("dummy", DummyEnv, EnvCfg(), StsTrainCfg())
    reg.register("dummy_wider", DummyEnv, WiderObsCfg(), StsTrainCfg())
    return reg


def _runner(registry: TaskRegistry, logdir, *flags: str, task: str = "dummy") -> StsRunner:
    args = get_args(["--device", "cpu", "--logdir", str(logdir), *flags])
    env, _ = registry.make_env(task, args)
    runner, _ = registry.make_alg_runner(env, task, args)
    return runner


def _runs(logdir) -> list[str]:
    return sorted(os.listdir(logdir / "dummy"))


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


# --------------------------------------------------------------------------------------
# Reading: torn files skipped, one-line errors
# --------------------------------------------------------------------------------------


def _torn_copies(run_dir) -> None:
    """model_10.pt truncated and model_12.pt empty, as a kill during a save would have left them."""
    good = open(os.path.join(run_dir, "model_2.pt"), "rb").read()
    with open(os.path.join(run_dir, "model_10.pt"), "wb") as f:
        f.write(good[: len(good) // 2])
    open(os.path.join(run_dir, "model_12.pt"), "wb").close()


def test_latest_checkpoint_skips_torn_ones_with_a_warning(trained, tmp_path):
    run_dir = trained.logger.log_dir
    _torn_copies(run_dir)
    with pytest.warns(UserWarning) as warned:
        assert get_load_path(str(tmp_path / "dummy")) == os.path.join(run_dir, "model_2.pt")
    messages = [str(w.message) for w in warned]
    assert any("model_12.pt is empty" in m for m in messages)
    assert any("model_10.pt is corrupt or truncated" in m for m in messages)


def test_latest_run_with_only_torn_checkpoints_is_an_error_naming_the_file_not_another_run(trained, registry, tmp_path):
    """Resuming used to warn and continue an older run (its model_2, not the newest run's model_500)."""
    crashed = tmp_path / "dummy" / "2999-01-01_00-00-00_crashed"
    crashed.mkdir()
    (crashed / "model_500.pt").write_bytes(b"")
    runs = _runs(tmp_path)
    for load in (lambda: get_load_path(str(tmp_path / "dummy")), lambda: _runner(registry, tmp_path, "--resume")):
        with pytest.raises(CheckpointError) as e:
            load()
        assert str(e.value) == (
            f"checkpoint {crashed / 'model_500.pt'} is empty (0 bytes); run {crashed} has no other readable "
            "checkpoint, and another run's is not taken in its place: pick the run to load with --load_run <run "
            f"folder> (the others: {os.path.basename(trained.logger.log_dir)})"
        )
    assert _runs(tmp_path) == runs
    assert get_load_path(str(tmp_path / "dummy"), load_run=os.path.basename(trained.logger.log_dir)) == os.path.join(
        trained.logger.log_dir, "model_2.pt"
    )


@pytest.mark.parametrize("it, fault", [(10, "is corrupt or truncated"), (12, r"is empty \(0 bytes\)")])
def test_a_torn_checkpoint_asked_for_is_a_one_line_error_naming_it(trained, tmp_path, it, fault):
    _torn_copies(trained.logger.log_dir)
    path = os.path.join(trained.logger.log_dir, f"model_{it}.pt")
    with pytest.raises(CheckpointError, match=rf"^checkpoint {path} {fault}") as e:
        get_load_path(str(tmp_path / "dummy"), checkpoint=it)
    assert "\n" not in str(e.value)
    with pytest.raises(CheckpointError, match=rf"^checkpoint {path} {fault}"):
        read_checkpoint(path)


def test_a_failed_resume_creates_no_run_folder(trained, registry, tmp_path):
    _torn_copies(trained.logger.log_dir)
    runs = _runs(tmp_path)
    with pytest.raises(CheckpointError, match="corrupt or truncated"):
        _runner(registry, tmp_path, "--resume", "--checkpoint", "10")
    with pytest.raises(CheckpointError, match=r"does not fit the task: actor observation size 5 vs the task's 6$"):
        _runner(registry, tmp_path, "--resume", "--checkpoint", "2", task="dummy_wider")
    assert _runs(tmp_path) == runs


def test_nan_weights_are_an_error_naming_the_file_and_tensor(trained):
    path = os.path.join(trained.logger.log_dir, "model_2.pt")
    state = torch.load(path, weights_only=False)
    state["actor_state_dict"]["mlp.0.weight"][0, 0] = float("nan")
    state["critic_state_dict"]["mlp.0.bias"][1] = float("inf")
    torch.save(state, path)
    with pytest.raises(
        CheckpointError,
        match=rf"^checkpoint {path} has NaN/inf weights \(actor mlp.0.weight, "
        r"critic mlp.0.bias\)",
    ):
        trained.load(path)


@pytest.mark.parametrize(
    "failure, fault",
    [(PermissionError(13, "Permission denied"), "Permission denied"), (MemoryError(), "out of memory")],
)
def test_a_checkpoint_that_cannot_be_read_for_want_of_permission_or_memory_is_not_skipped(
    trained, tmp_path, monkeypatch, failure, fault
):
    """Only a damaged file is skipped for the previous one; this one may be whole: it is an error naming it."""
    path = os.path.join(trained.logger.log_dir, "model_2.pt")
    load = torch.load

    def load_failing_for_model_2(f, *args, **kwargs):
        if os.fspath(f) == path:
            raise failure
        return load(f, *args, **kwargs)

    monkeypatch.setattr(torch, "load", load_failing_for_model_2)
    with pytest.raises(CheckpointUnreadableError, match=rf"^checkpoint {path} .*{fault}") as e:
        get_load_path(str(tmp_path / "dummy"))
    assert "corrupt" not in str(e.value)


KILLED_MID_SAVE = """
import sys, time
from sts_gym.utils.checkpoints import atomic_write
with atomic_write(sys.argv[1]) as f:
    f.write(b"half of a checkpoint")
    f.flush()
    print("writing", flush=True)
    time.sleep(600)
"""


def test_the_temporary_file_of_a_save_that_was_killed_is_removed(trained, tmp_path):
    """By the next save into the folder, and by get_load_path; one still being written, or old-style and recent,
    is kept."""
    run = trained.logger.log_dir
    proc = subprocess.Popen(
        [sys.executable, "-c", KILLED_MID_SAVE, os.path.join(run, "model_9.pt")],
        stdout=subprocess.PIPE,
        text=True,
        cwd=STS_GYM_ROOT_DIR,
        env={**os.environ, "PYTHONPATH": STS_GYM_ROOT_DIR},
    )
    try:
        assert proc.stdout.readline().strip() == "writing"
        proc.kill()
        proc.wait(timeout=60)
    finally:
        proc.kill()
    (left,) = [f for f in os.listdir(run) if f.endswith(".tmp")]
    assert left.startswith(".model_9.pt.")
    old_style = os.path.join(run, ".model_7.pt.0123abcd.tmp")  # a writer not named in it: removed when old
    open(old_style, "wb").close()
    with atomic_write(os.path.join(run, "notes.txt"), text=True) as f:
        f.write("a live writer's temporary file stays")
        live = [n for n in os.listdir(run) if n.startswith(".notes.txt.")]
        get_load_path(str(tmp_path / "dummy"))
        assert sorted(n for n in os.listdir(run) if n.endswith(".tmp")) == sorted([*live, ".model_7.pt.0123abcd.tmp"])
    os.utime(old_style, (time.time() - 7200, time.time() - 7200))
    assert remove_stale_temporaries(run) == [".model_7.pt.0123abcd.tmp"] and _no_temp_files(run)


def test_a_report_is_written_whole_or_not_at_all(tmp_path, monkeypatch):
    """A failure while writing the Markdown (a full disk) leaves the old JSON and Markdown, which agree."""
    from sts_gym.eval.output import write_report

    js, md = write_report({"run": 1}, "| run 1 |", tmp_path, "evaluation")
    fsync, calls = os.fsync, []

    def full_on_the_second_file(fd):
        calls.append(fd)
        if len(calls) == 2:
            raise OSError(errno.ENOSPC, "No space left on device")
        fsync(fd)

    monkeypatch.setattr(os, "fsync", full_on_the_second_file)
    with pytest.raises(DiskFullError, match="No space left on device"):
        write_report({"run": 2}, "| run 2 |", tmp_path, "evaluation")
    assert json.loads(js.read_text()) == {"run": 1} and md.read_text() == "| run 1 |\n" and _no_temp_files(tmp_path)


# --------------------------------------------------------------------------------------
# Resume: learning rate and iteration
# --------------------------------------------------------------------------------------


def test_resume_continues_the_learning_rate_and_the_iteration(trained, registry, tmp_path):
    lr = trained.alg.learning_rate
    assert lr != StsTrainCfg.algorithm.learning_rate  # the adaptive schedule moved it
    saved = torch.load(os.path.join(trained.logger.log_dir, "model_2.pt"), weights_only=False)
    assert saved[LEARNING_RATE_KEY] == lr and saved["iter"] == 2

    resumed = _runner(registry, tmp_path, "--resume", "--run_name", "second")
    assert resumed.alg.learning_rate == lr
    assert [g["lr"] for g in resumed.alg.optimizer.param_groups] == [lr]
    assert resumed.current_learning_iteration == 2
    resumed.learn(2)  # iterations 3 and 4, not 2 again
    assert sorted(f for f in os.listdir(resumed.logger.log_dir) if f.endswith(".pt")) == ["model_3.pt", "model_4.pt"]


def test_a_resumed_policys_action_std_can_be_capped(trained, registry, tmp_path):
    resumed = _runner(registry, tmp_path, "--resume", "--run_name", "second")
    std = resumed.alg.get_policy().distribution.std_param
    with torch.no_grad():
        std.copy_(torch.linspace(0.2, 1.6, std.numel()))
    before = resumed.cap_action_std(0.6)
    assert before == pytest.approx(torch.linspace(0.2, 1.6, std.numel()).tolist())
    assert torch.equal(std.detach(), torch.linspace(0.2, 1.6, std.numel()).clamp(max=0.6))
    resumed.learn(1)  # still a learned parameter
    assert std.requires_grad and float(std.detach().max()) <= 0.6 + 0.05
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="must be a positive number"):
            resumed.cap_action_std(bad)


def test_train_asks_for_resume_with_an_action_std_cap(capsys):
    from sts_gym.scripts import train as train_script

    with pytest.raises(SystemExit):
        train_script.parse_args(["--task=g1_sts", "--action_std_max", "0.6"])
    assert "--action_std_max caps a resumed policy's action std: add --resume" in capsys.readouterr().err
    assert train_script.parse_args(["--resume", "--action_std_max", "0.6"]).action_std_max == 0.6


# --------------------------------------------------------------------------------------
# Wall-clock limit
# --------------------------------------------------------------------------------------


class FakeClock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def test_time_budget_stops_when_the_next_iteration_would_not_fit():
    clock = FakeClock()
    budget = TimeBudget(35.0, clock)
    fits = []
    for _ in range(3):
        clock.now += 10.0  # iterations of 10 s: ends at 10, 20, 30; a fourth would end at 40 > 35
        fits.append(budget.next_iteration_fits())
    assert fits == [True, True, False]


def test_max_minutes_stops_training_and_saves_a_final_checkpoint(registry, tmp_path, capsys):
    class Limited(StsTrainCfg):
        class runner(StsTrainCfg.runner):
            save_interval = 100
            max_minutes = 1e-9  # less than any iteration: stop after the first

    registry.register("dummy", DummyEnv, EnvCfg(), Limited(), overwrite=True)
    runner = _runner(registry, tmp_path)
    runner.learn(50)
    assert runner.current_learning_iteration == 0 and runner.stop_signal is None
    assert sorted(f for f in os.listdir(runner.logger.log_dir) if f.endswith(".pt")) == ["model_0.pt"]
    out = capsys.readouterr().out
    assert "max_minutes=1e-09 reached (the next iteration would end past it): stopped after iteration 0" in out
