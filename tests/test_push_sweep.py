"""The push sweep's pieces without a simulator: the per-trial bookkeeping on a scripted env, the per-force summary,
max_force_survived, the request's checks, and evaluate.py's clear errors for flags and tasks it cannot sweep."""

from __future__ import annotations

import math
from types import SimpleNamespace

import pytest
import torch

import sts_gym.tasks  # noqa: F401
from sts_gym.envs.base.humanoid import Humanoid
from sts_gym.scripts.evaluate import main as evaluate_main
from sts_gym.tasks.g1_stand.push_sweep import (
    DEFAULT_FORCES,
    PushSweepError,
    PushSweepRequest,
    PushSweepResult,
    PushTrials,
    check_forces,
    max_force_survived,
    summarise,
)
from sts_gym.utils.task_registry import task_registry


def _scripted_env(n: int, dt: float = 0.02) -> SimpleNamespace:
    return SimpleNamespace(num_envs=n, device="cpu", dt=dt)


def _step(env, trials, acting, tilt, terminated, reset):
    env.push_acting = torch.tensor(acting)
    env.trunk_tilt = torch.tensor(tilt)
    env.terminated_buf = torch.tensor(terminated)
    env.reset_buf = torch.tensor(reset)
    trials.record(env)


def test_push_trials_keep_each_trials_own_steps_pushes_tilt_and_fall():
    """Env 0 survives two pushes; env 1 falls in step 2 during its push (what follows is the next episode's);
    env 2 is never pushed and times out at the end."""
    env = _scripted_env(3)
    trials = PushTrials(env)
    F, T = False, True
    script = [  # acting, tilt, terminated, reset (per env)
        ([F, F, F], [0.1, 0.1, 0.0], [F, F, F], [F, F, F]),
        ([T, T, F], [0.2, 0.5, 0.0], [F, F, F], [F, F, F]),
        ([T, T, F], [0.3, 0.9, 0.0], [F, T, F], [F, T, F]),  # env 1 falls
        ([F, T, F], [0.1, 1.5, 0.0], [F, F, F], [F, F, F]),  # env 1: the next episode (ignored)
        ([T, F, F], [0.2, 0.0, 0.1], [F, T, F], [F, T, F]),
        ([F, T, F], [0.1, 0.0, 0.2], [F, F, F], [T, F, T]),  # time-out of envs 0 and 2
    ]
    for i, row in enumerate(script):
        _step(env, trials, *row)
        assert bool(trials.all_finished) == (i == len(script) - 1)
    assert trials.t == 6
    assert trials.fell.tolist() == [F, T, F]
    assert trials.steps.tolist() == [6, 3, 6]
    assert trials.pushes.tolist() == [2, 1, 0]  # a push is counted once, at its first acting step
    torch.testing.assert_close(trials.max_tilt, torch.tensor([0.3, 0.9, 0.2]))
    fall = trials.fall_time_s()
    assert math.isnan(fall[0]) and math.isnan(fall[2]) and fall[1].item() == pytest.approx(0.06)


@pytest.mark.parametrize(
    "rates, q90, q50",
    [
        ([100.0, 95.0, 80.0, 92.0], 50.0, 150.0),  # a later force above 90% does not count past a gap
        ([90.0, 90.0, 50.0, 49.9], 50.0, 100.0),  # the threshold itself passes
        ([85.0, 100.0, 100.0, 100.0], None, 150.0),  # the smallest force already falls short of 90%
        ([100.0, math.nan, 100.0, 100.0], 0.0, 0.0),  # a force without a rate (no trials) ends the run
        ([0.0, 0.0, 0.0, 0.0], None, None),
    ],
)
def test_max_force_survived_is_the_top_of_the_run_that_meets_the_threshold(rates, q90, q50):
    forces = [0.0, 50.0, 100.0, 150.0]
    assert max_force_survived(forces, rates, 90) == q90
    assert max_force_survived(forces, rates, 50) == q50


def test_max_force_survived_checks_its_input():
    with pytest.raises(ValueError, match="strictly increasing"):
        max_force_survived([50.0, 0.0], [100.0, 100.0], 90)
    with pytest.raises(ValueError, match="2 forces and 1 survival rates"):
        max_force_survived([0.0, 50.0], [100.0], 90)


def test_summarise_groups_trials_by_force():
    forces = [0.0, 100.0, 200.0]
    index = torch.tensor([0, 0, 1, 1, 2, 2])
    survived = torch.tensor([True, True, True, False, False, False])
    fall = torch.tensor([math.nan, math.nan, math.nan, 4.0, 2.0, 3.0])
    pushes = torch.tensor([0, 0, 3, 2, 1, 2])
    s = summarise(forces, index, survived, fall, pushes)
    rows = s["forces"]
    assert [r["force_N"] for r in rows] == forces and [r["trials"] for r in rows] == [2, 2, 2]
    assert [r["survived"] for r in rows] == [2, 1, 0] and [r["survival_pct"] for r in rows] == [100.0, 50.0, 0.0]
    assert math.isnan(rows[0]["mean_fall_time_s"]) and rows[1]["mean_fall_time_s"] == 4.0
    assert rows[2]["mean_fall_time_s"] == 2.5 and [r["mean_pushes"] for r in rows] == [0.0, 2.5, 1.5]
    assert s["overall"] == {
        "trials": 6,
        "survival_pct": 50.0,
        "max_force_survived_90": 0.0,
        "max_force_survived_50": 100.0,
    }
    md = PushSweepResult(summary=s, trials={}).markdown().splitlines()
    assert md[0] == "| Force (N) | Trials | Survived (%) | Mean fall time (s) |"
    assert md[2:5] == ["| 0 | 2 | 100.0 | no falls |", "| 100 | 2 | 50.0 | 4.00 |", "| 200 | 2 | 0.0 | 2.50 |"]
    assert md[-2].endswith("(and every smaller force): 0 N.") and md[-1].endswith(": 100 N.")


def test_the_request_checks_forces_and_seconds(tmp_path):
    ckpt = tmp_path / "model_0.pt"
    ckpt.write_bytes(b"")
    request = PushSweepRequest(checkpoint=ckpt, device="cpu", forces=[0, 10])
    assert request.forces == [0.0, 10.0] and request.task == "g1_stand" and request.seconds is None
    assert list(PushSweepRequest(checkpoint=ckpt, device="cpu").forces) == list(DEFAULT_FORCES)
    assert DEFAULT_FORCES[:3] == (0.0, 25.0, 50.0) and DEFAULT_FORCES[-1] == 300.0 and len(DEFAULT_FORCES) == 13
    for bad, message in [
        ({"forces": []}, "at least one force"),
        ({"forces": [0, -25]}, r"finite and >= 0 N, got \[-25.0\]"),
        ({"forces": [0, math.inf]}, "finite"),
        ({"forces": [50, 25]}, "strictly increasing"),
        ({"forces": [25, 25]}, "strictly increasing"),
        ({"seconds": 0.0}, "seconds"),
        ({"resets": 0}, "resets must be >= 1"),
        ({"checkpoint": tmp_path / "missing.pt"}, "checkpoint not found"),
    ]:
        with pytest.raises((ValueError, FileNotFoundError), match=message):
            PushSweepRequest(**{"checkpoint": ckpt, "device": "cpu", **bad})
    assert check_forces((0, 1.5)) == [0.0, 1.5]


@pytest.mark.parametrize(
    "argv, message",
    [
        (
            ["--task=g1_stand", "--forces", "0", "-50"],
            "error: push forces (--forces) must be finite and >= 0 N, got [-50.0]",
        ),
        (["--task=g1_stand", "--forces", "100", "50"], "error: push forces (--forces) must be strictly increasing"),
        (["--task=g1_stand", "--forces"], "error: the push sweep needs at least one force"),
        (["--task=g1_stand", "--seconds", "-1"], "error: seconds (--seconds) must be a finite duration > 0"),
        (["--task=g1_stand", "--steps", "100"], "error: --steps does not apply to --task=g1_stand"),
        (["--task=g1_stand", "--seat-heights", "0.4"], "error: --seat-heights does not apply to --task=g1_stand"),
        (["--task=g1_stand", "--name", "x", "--no-video"], "error: --no-video, --name do not apply to --task=g1_stand"),
        (["--task=g1_stand", "--beta-max", "0.7"], "error: --beta-max does not apply to --task=g1_stand"),
        (
            ["--task=g1_sts", "--forces", "0", "50"],
            "error: --forces does not apply to --task=g1_sts, whose evaluation is "
            "the sit-to-stand protocol: it is the push sweep's",
        ),
        (["--task=g1_sts", "--seconds", "5"], "error: --seconds does not apply to --task=g1_sts"),
    ],
)
def test_evaluate_names_a_bad_flag_in_one_line_before_loading_anything(tmp_path, capsys, argv, message):
    with pytest.raises(SystemExit) as e:
        evaluate_main([*argv, "--device", "cpu", "--logdir", str(tmp_path), "--load_run", "-1"])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith(message)


class _Plain(Humanoid):
    """A task with neither chairs nor pushes (its class is all evaluate.py looks at)."""


def test_evaluate_rejects_a_task_with_neither_chairs_nor_pushes(tmp_path, capsys):
    cfg, train = task_registry.get_cfgs("g1_stand")
    task_registry.register("plain_test_task", _Plain, cfg, train)
    try:
        with pytest.raises(SystemExit) as e:
            evaluate_main(["--task=plain_test_task", "--device", "cpu", "--logdir", str(tmp_path)])
    finally:
        for table in (task_registry.task_classes, task_registry.env_cfgs, task_registry.train_cfgs):
            table.pop("plain_test_task")
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err == (
        "error: evaluate.py has no protocol for task 'plain_test_task' (_Plain): it runs the sit-to-stand "
        "protocol (chair lanes) or the push sweep (fixed-force pushes); roll it out with play.py "
        "--task=plain_test_task instead"
    )


def test_the_push_sweep_api_rejects_a_task_without_pushes(tmp_path):
    from sts_gym.tasks.g1_stand.push_sweep import push_sweep

    ckpt = tmp_path / "model_0.pt"
    ckpt.write_bytes(b"")
    with pytest.raises(PushSweepError, match=r"task 'g1_sts' \(G1Sts\) has none"):
        push_sweep(ckpt, task="g1_sts", device="cpu")
