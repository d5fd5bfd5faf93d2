"""A user's mistake in what train.py, play.py, evaluate.py, ablate.py or make_pose_library.py are asked is one line
`error: ...` and exit code 2, before any env is built or anything is trained, and nothing is written."""

from __future__ import annotations

import errno
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch

import sts_gym.tasks  # noqa: F401
from sts_gym.scripts import play as play_script
from sts_gym.scripts import train as train_script
from sts_gym.scripts.evaluate import main as evaluate_main
from sts_gym.tasks.g1_sts.scripts import make_pose_library
from sts_gym.tasks.g1_sts.scripts.ablate import main as ablate_main
from sts_gym.utils.cli import exit_on_user_error
from sts_gym.utils.policy_io import shipped_checkpoint
from sts_gym.utils.run_folders import STS_GYM_ROOT_DIR
from sts_gym.utils.task_registry import task_registry

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")


@pytest.fixture(autouse=True)
def nothing_is_built(monkeypatch):
    """Every case here must fail before an env exists."""
    monkeypatch.setattr(task_registry, "build_env", lambda *a, **k: pytest.fail("an env was built"))


def error_line(call, capsys) -> str:
    """The one line a script prints for the UserError `call` raises (exit code 2)."""
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:
        with exit_on_user_error():
            call()
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err and "Traceback" not in "\n".join(err)
    return err[-1]


def train(*argv: str):
    return lambda: train_script.train(train_script.parse_args(["--device", "cpu", "--num_envs", "2", *argv]))


def play(*argv: str):
    return lambda: play_script.play(play_script.parse_args(["--device", "cpu", "--no-video", *argv]))


def evaluate(*argv: str):
    return lambda: evaluate_main(["--device", "cpu", "--resets", "1", "--steps", "2", *argv])


@pytest.fixture
def shipped_run(tmp_path) -> Path:
    """The shipped g1_sts policy as the checkpoint of a run under tmp_path/logs (a per_env curriculum)."""
    shipped = shipped_checkpoint("g1_sts")
    if not shipped.is_file():
        pytest.skip("no shipped policy")
    run = tmp_path / "logs" / "g1_sts" / "2026-01-01_00-00-00_shipped"
    run.mkdir(parents=True)
    shutil.copy(shipped, run / "model_2655.pt")
    return tmp_path / "logs"


# ------------------------------------------------------------------------------------------ the task
@pytest.mark.parametrize("script", [train, play, evaluate])
def test_an_unknown_task_is_one_line_listing_the_registered_ones(script, capsys):
    line = error_line(script("--task", "nope"), capsys)
    assert line.startswith("error: unknown --task 'nope'; registered tasks: ") and "g1_sts" in line


def test_evaluate_py_exits_2_for_an_unknown_task():
    """It used to raise SystemExit(str): exit code 1."""
    r = subprocess.run(
        [sys.executable, "-m", "sts_gym.scripts.evaluate", "--task", "nope", "--device", "cpu"],
        capture_output=True,
        text=True,
        cwd=STS_GYM_ROOT_DIR,
        timeout=300,
        env={**os.environ, "PYTHONPATH": STS_GYM_ROOT_DIR},
    )
    assert r.returncode == 2 and r.stderr.strip().splitlines()[-1].startswith("error: unknown --task 'nope'")


# ------------------------------------------------------------------------------------------ flags
def test_seat_heights_the_robot_cannot_sit_on_are_refused_before_the_generator_runs(capsys):
    with pytest.raises(SystemExit) as e:
        evaluate_main(["--device", "cpu", "--seat-heights", "0.05", "0.31", "0.44", "0.9"])
    assert e.value.code == 2
    assert (
        "error: --seat-heights must be seat tops the robot can sit on, 0.12-0.43 m for this model, got "
        "[0.05, 0.44, 0.9]"
    ) in capsys.readouterr().err


def test_more_lanes_than_the_library_has_is_refused_before_the_checkpoint_is_looked_for(tmp_path, capsys):
    for call in (
        evaluate("--lanes", "99", "--logdir", str(tmp_path)),
        lambda: ablate_main(["--device", "cpu", "--lanes", "99", "--runs", "full=x", "--variants", "full"]),
    ):
        assert error_line(call, capsys) == "error: --lanes must be in 1..8 (the pose library's lanes), got 99"


@pytest.mark.parametrize("lane", ["99", "-1"])
def test_play_checks_lane_before_building_the_env(lane, capsys):
    assert error_line(play("--lane", lane), capsys) == (
        f"error: --lane must be a chair lane of the pose library, 0..7, got {lane}"
    )


@pytest.mark.parametrize("script", [train, play, evaluate])
def test_a_cuda_device_on_a_machine_without_one(script, tmp_path, capsys):
    if torch.cuda.is_available():
        pytest.skip("needs a machine without CUDA")
    call = script("--device", "cuda", "--logdir", str(tmp_path))  # the later --device wins
    assert error_line(call, capsys) == (
        "error: Device 'cuda' requested but CUDA is not available here; use --device cpu."
    )


def test_an_unknown_ablation_lists_the_task_s(tmp_path, capsys):
    assert error_line(train("--ablation", "nope", "--logdir", str(tmp_path)), capsys) == (
        "error: --ablation 'nope' is not an ablation of task g1_sts: choose one of rise_frac_off, cop_off, "
        "schedule_off, omega_off"
    )
    assert not list(tmp_path.iterdir())


def test_resuming_in_another_curriculum_mode_is_refused_before_anything_is_built(shipped_run, capsys):
    run = next((shipped_run / "g1_sts").iterdir())
    line = error_line(train("--resume", "--logdir", str(shipped_run), "--set", "curriculum.mode='global'"), capsys)
    assert line == (
        f"error: --resume: {run / 'model_2655.pt'} was trained with curriculum.mode 'per_env', this "
        "config's is 'global', and a run keeps its mode: resume with --set curriculum.mode='per_env', or "
        "train the other mode from scratch (without --resume)"
    )
    assert [p.name for p in (shipped_run / "g1_sts").iterdir()] == [run.name]  # no new run folder


# ------------------------------------------------------------------------------------------ output folders
def test_a_log_or_output_folder_that_cannot_be_written_is_refused_before_any_work(shipped_run, tmp_path, capsys):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    under = blocker / "logs"
    assert error_line(train("--logdir", str(under)), capsys) == (
        f"error: cannot write to {under / 'g1_sts'}: {blocker} is a file, not a folder; pick another --logdir"
    )
    for script in (play, evaluate):
        line = error_line(script("--logdir", str(shipped_run), "--load_run", "-1", "--out", str(under)), capsys)
        assert line == f"error: cannot write to {under}: {blocker} is a file, not a folder; pick another --out"


# ------------------------------------------------------------------------------------------ make_pose_library.py
def test_make_pose_library_exits_2_for_a_seat_it_cannot_sit_on(tmp_path, capsys):
    """It used to raise SystemExit(str): exit code 1."""
    with pytest.raises(SystemExit) as e:
        make_pose_library.main(
            ["--seat-heights", "0.9", "--out", str(tmp_path / "poses.npz"), "--workers", "1", "--no-progress"]
        )
    assert e.value.code == 2
    assert (
        capsys.readouterr()
        .err.strip()
        .splitlines()[-1]
        .startswith("error: seat height 0.9000 m: the robot cannot sit on it (outside the feasible range")
    )
    assert not list(tmp_path.iterdir())


# ------------------------------------------------------------------------------------------ a full disk
def test_a_disk_that_fills_during_a_save_is_one_line_and_keeps_the_previous_file(tmp_path, monkeypatch, capsys):
    from sts_gym.utils.checkpoints import atomic_write

    path = tmp_path / "model_5.pt"
    path.write_bytes(b"the previous checkpoint")

    def full_disk_save(obj, f, *args, **kwargs):  # what torch.save raises when a write fails half-way
        f.write(b"PK\x03\x04 half")
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(torch, "save", full_disk_save)

    def save():
        with atomic_write(path) as f:
            torch.save({"a": 1}, f)

    line = error_line(save, capsys)
    assert line.startswith(f"error: cannot write {path}: No space left on device (")
    assert line.endswith(
        "MiB free there); the file it would replace is kept as it was: free some space and run "
        "again (a training goes on from its last checkpoint with --resume)"
    )
    assert path.read_bytes() == b"the previous checkpoint" and [p.name for p in tmp_path.iterdir()] == [path.name]
