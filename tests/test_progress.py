"""Progress bars of the evaluator's rollout, benchmark.py and the pose-library generator: on a terminal only,
off with --no-progress."""

from __future__ import annotations

import json
import subprocess

import pytest
import torch

import sts_gym.tasks  # noqa: F401
from sts_gym.scripts import benchmark
from sts_gym.scripts.evaluate import main as evaluate_main
from sts_gym.tasks.g1_sts.eval.trials import Protocol, run_trials
from sts_gym.utils import progress
from sts_gym.utils.cli import get_args
from sts_gym.utils.policy_io import shipped_checkpoint
from sts_gym.utils.progress import progress_bar
from sts_gym.utils.task_registry import task_registry


@pytest.fixture
def terminal(monkeypatch):
    """As if stdout were a terminal (pytest's capture is not one)."""
    monkeypatch.setattr(progress, "stdout_is_terminal", lambda: True)


def test_the_bar_shows_on_a_terminal_only_unless_told(monkeypatch):
    monkeypatch.setattr(progress, "stdout_is_terminal", lambda: False)
    assert progress_bar(3, "x", "step").disable and not progress_bar(3, "x", "step", show=True).disable
    monkeypatch.setattr(progress, "stdout_is_terminal", lambda: True)
    assert not progress_bar(3, "x", "step").disable and progress_bar(3, "x", "step", show=False).disable


@pytest.fixture(scope="module")
def eval_env():
    env, _ = task_registry.make_env("g1_sts", args=get_args(["--num_envs", "2", "--device", "cpu"]))
    env.set_evaluation_mode()
    return env


def _zero_policy(obs):
    return torch.zeros(obs["policy"].shape[0], 29)


def test_the_rollout_bar_counts_the_steps_of_the_protocol(eval_env, terminal, capsys):
    run_trials(eval_env, _zero_policy, Protocol(steps=5))
    err = capsys.readouterr().err
    assert "evaluation" in err and "5/5" in err


def test_no_rollout_bar_when_stdout_is_not_a_terminal(eval_env, monkeypatch, capsys):
    monkeypatch.setattr(progress, "stdout_is_terminal", lambda: False)
    run_trials(eval_env, _zero_policy, Protocol(steps=5))
    assert "evaluation" not in capsys.readouterr().err


@pytest.mark.parametrize("flag, shown", [([], True), (["--no-progress"], False)])
def test_evaluate_shows_the_bar_unless_no_progress(terminal, tmp_path, capsys, flag, shown):
    if not shipped_checkpoint("g1_sts").is_file():
        pytest.skip("no shipped policy to evaluate")
    evaluate_main(["--device", "cpu", "--lanes", "1", "--resets", "1", "--steps", "3", "--out", str(tmp_path), *flag])
    assert ("evaluation" in capsys.readouterr().err) == shown


def _fake_size_run(cmd, **kwargs) -> subprocess.CompletedProcess:
    """benchmark.py's child process for one size, answered at once."""
    n = int(cmd[cmd.index("--num-envs") + 1])
    row = {
        "num_envs": n,
        "bare_steps_per_s": 2.0 * n,
        "vecenv_steps_per_s": float(n),
        "vecenv_over_bare": 0.5,
        "vecenv_eager_steps_per_s": float(n),
        "train_eager_steps_per_s": 0.5 * n,
        "captured": False,
        "bare_ppo_steps_per_s": 1.0 * n,
        "train_steps_per_s": 0.5 * n,
        "train_over_bare_ppo": 0.5,
        "gpu_mem_total_mib": None,
        "stage_ms": {"sim.step": 1.0},
        "vecenv_over_own_physics": 0.75,
        "torch_ops_per_step": {"total": 3.0, **{stage: 1.0 for stage in benchmark.STAGES}},
        "capture_failure": "RuntimeError: a launch could not be recorded" if n == 4 else "",
    }
    return subprocess.CompletedProcess(cmd, 0, stdout=json.dumps(row) + "\n", stderr="")


@pytest.mark.parametrize("flag, shown", [([], True), (["--no-progress"], False)])
def test_benchmark_shows_a_bar_over_the_sizes_unless_no_progress(monkeypatch, terminal, tmp_path, capsys, flag, shown):
    monkeypatch.setattr(benchmark.subprocess, "run", _fake_size_run)
    benchmark.main(["--device", "cpu", "--num-envs", "4", "16", "--out", str(tmp_path / "bench.json"), *flag])
    out, err = capsys.readouterr()
    assert ("benchmark" in err and "2/2" in err) == shown
    assert "num_envs=4: 2 env-steps/s training" in out and "num_envs=16: 8 env-steps/s training" in out
    assert "num_envs=16 torch ops per step: 3 in all; pre_physics_step 1" in out
    assert (
        "num_envs=16 (b) against its own physics (sim.step 1.00 ms under random actions, against (a)'s 500.00 ms "
        "held): 0.75" in out
    )
    assert "num_envs=4 capturing the env step FAILED, every line is eager: RuntimeError: a launch" in out
    assert "num_envs=16 capturing" not in out
    assert json.loads((tmp_path / "bench.json").read_text())["best_num_envs"] == 16
