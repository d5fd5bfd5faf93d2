"""--set overrides, side_by_side.py (concurrent variants on one device) and the per-iteration curves CSV."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch

import sts_gym.tasks  # noqa: F401
from sts_gym.scripts import side_by_side
from sts_gym.utils.cli import get_args
from sts_gym.utils.overrides import ConfigOverrideError, update_cfg_from_args
from sts_gym.utils.run_folders import STS_GYM_ROOT_DIR
from sts_gym.utils.task_registry import task_registry


def test_set_overrides_reach_the_env_and_train_configs():
    env_cfg, train_cfg = task_registry.get_cfgs("g1_sts")
    args = get_args(
        [
            "--set",
            "control.joint_frictionloss=0.1",
            "--set",
            "curriculum.mode='global'",
            "--set",
            "termination.seated_timeout_s=None",
            "--set",
            "train.algorithm.entropy_coef=0.01",
            "--set",
            "curriculum.lane_table=[(-1e9, [0, 1])]",
        ]
    )
    update_cfg_from_args(env_cfg, train_cfg, args)
    assert env_cfg.control.joint_frictionloss == 0.1 and env_cfg.curriculum.mode == "global"
    assert env_cfg.termination.seated_timeout_s is None and train_cfg.algorithm.entropy_coef == 0.01
    assert env_cfg.curriculum.lane_table == [(-1e9, [0, 1])]
    assert task_registry.get_cfgs("g1_sts")[0].control.joint_frictionloss == 0.3  # the registered default is kept


@pytest.mark.parametrize(
    "text, message",
    [
        (
            "control.joint_fricionloss=0.3",
            "control has no field 'joint_fricionloss'; known fields: .*joint_frictionloss",
        ),
        ("control=3", "control is a config section"),
        ("control.kp", "expected KEY=VALUE"),
    ],
)
def test_a_bad_override_says_what_is_wrong(text, message):
    env_cfg, _ = task_registry.get_cfgs("g1_sts")
    with pytest.raises(ConfigOverrideError, match=message):
        update_cfg_from_args(env_cfg, None, get_args(["--set", text]))


@pytest.mark.parametrize(
    "text, message",
    [
        ("sim.dt=-0.01", r"sim\.dt must be a time step > 0 \(s\), got -0\.01$"),
        ("env.episode_length_s=-1", r"env\.episode_length_s must be a duration > 0 \(s\), got -1$"),
        ("env.num_envs=3.5", r"env\.num_envs takes an integer \(now 4096\), got 3\.5$"),
        ("env.num_envs=0", r"env\.num_envs must be a positive number of envs, got 0$"),
        ("env.num_envs=True", r"env\.num_envs takes an integer \(now 4096\), got True$"),
        (
            "train.algorithm.learning_rate='fast'",
            r"train\.algorithm\.learning_rate takes a number \(now 0\.001\), "
            r"got 'fast'$",
        ),
        (
            "train.algorithm.learning_rate=-1e-3",
            r"train\.algorithm\.learning_rate must be a positive number, "
            r"got -0\.001$",
        ),
        (
            "train.algorithm.learning_rate=1e999",
            r"train\.algorithm\.learning_rate takes a finite number, "
            r"got inf$",
        ),
        ("curriculum.mode=5", r"curriculum\.mode takes a quoted string \(now 'per_env'\), got 5$"),
        (
            "curriculum.mode='gobal'",
            r"curriculum\.mode must be one of the curriculum modes \(per_env, global\), "
            r"got 'gobal'$",
        ),
        (
            "curriculum.final_condition_share=1.5",
            r"curriculum\.final_condition_share must be a share in \[0, 1\] "
            r"of the episodes, got 1\.5$",
        ),
        ("sim.backend='foo'", r"sim\.backend must be one of the simulator backends \(warp, mujoco\), got 'foo'$"),
        ("sim.substeps=0", r"sim\.substeps must be an integer >= 1, got 0$"),
        ("sim.substeps=2.5", r"sim\.substeps takes an integer \(now 5\), got 2\.5$"),
        ("train.runner.save_interval=0", r"train\.runner\.save_interval must be an integer >= 1 .*, got 0$"),
        (
            "termination.seated_timeout_s='long'",
            r"termination\.seated_timeout_s takes a number or None "
            r"\(now 8\.0\), got 'long'$",
        ),
        ("rewards.terms.zmp.weight='high'", r"rewards\.terms\.zmp\.weight takes a number \(now 4\.0\), got 'high'$"),
        ("sim.capture_env_step=1", r"sim\.capture_env_step takes True or False \(now False\), got 1$"),
    ],
)
def test_a_set_value_that_does_not_fit_its_field_names_it_and_what_it_takes(text, message):
    env_cfg, train_cfg = task_registry.get_cfgs("g1_sts")
    with pytest.raises(ConfigOverrideError, match=rf"^--set .*: {message}"):
        update_cfg_from_args(env_cfg, train_cfg, get_args(["--set", text]))


def test_set_values_that_fit_are_taken_as_the_field_takes_them():
    env_cfg, train_cfg = task_registry.get_cfgs("g1_sts")
    update_cfg_from_args(
        env_cfg,
        train_cfg,
        get_args(
            [
                "--set",
                "sim.dt=1",
                "--set",
                "sim.train_backend_cpu=None",
                "--set",
                "control.joint_frictionloss=0",
                "--set",
                "train.runner.load_run='2026-01-01_00-00-00'",
                "--set",
                "rewards.terms.zmp.params.k=10",
                "--set",
                "rewards.terms.joint_limits.params.joints=['.*_elbow_joint']",
                "--set",
                "env.num_envs=8",
            ]
        ),
    )
    assert env_cfg.sim.dt == 1.0 and isinstance(env_cfg.sim.dt, float) and env_cfg.sim.train_backend_cpu is None
    assert env_cfg.control.joint_frictionloss == 0.0 and train_cfg.runner.load_run == "2026-01-01_00-00-00"
    assert env_cfg.rewards.terms.zmp.params["k"] == 10 and env_cfg.env.num_envs == 8
    assert env_cfg.rewards.terms.joint_limits.params["joints"] == [".*_elbow_joint"]  # a term's params: its own


@pytest.mark.parametrize("text", ["sim.dt=-0.01", "train.algorithm.learning_rate='fast'"])
def test_train_checks_set_values_before_building_anything(text, tmp_path, monkeypatch):
    from sts_gym.scripts import train as train_script

    monkeypatch.setattr(task_registry, "build_env", lambda *a, **k: pytest.fail("an env was built"))
    args = train_script.parse_args(["--device", "cpu", "--num_envs", "2", "--logdir", str(tmp_path), "--set", text])
    with pytest.raises(ConfigOverrideError, match=r"^--set "):
        train_script.train(args)
    assert not list(tmp_path.iterdir())


def test_train_py_reports_a_bad_override_in_one_line(tmp_path):
    r = subprocess.run(
        [
            sys.executable,
            "sts_gym/scripts/train.py",
            "--device",
            "cpu",
            "--num_envs",
            "2",
            "--logdir",
            str(tmp_path),
            "--set",
            "rewards.terms.nope.weight=1",
        ],
        cwd=STS_GYM_ROOT_DIR,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 2
    assert (
        r.stderr.strip()
        .splitlines()[-1]
        .startswith("error: --set 'rewards.terms.nope.weight=1': rewards.terms has no field 'nope'")
    )
    assert not (tmp_path / "g1_sts").exists()


def test_variant_specs():
    assert side_by_side.parse_variant("base") == ("base", [])
    assert side_by_side.parse_variant("g:curriculum.mode='global',env.num_envs=8") == (
        "g",
        ["curriculum.mode='global'", "env.num_envs=8"],
    )
    assert side_by_side.parse_variant("w:control.action_scale_by_joint={'a': 0.06, 'b': 0.1},x.y=[1, 2],z='p,q'") == (
        "w",
        ["control.action_scale_by_joint={'a': 0.06, 'b': 0.1}", "x.y=[1, 2]", "z='p,q'"],
    )
    with pytest.raises(ValueError, match="the name must be"):
        side_by_side.parse_variant("a b:x=1")
    with pytest.raises(ValueError, match="expected KEY=VALUE"):
        side_by_side.parse_variant("a:novalue")


def test_two_variants_train_side_by_side_and_are_summarised(tmp_path):
    code = side_by_side.main(
        [
            "--num_envs",
            "2",
            "--max_iterations",
            "2",
            "--device",
            "cpu",
            "--logdir",
            str(tmp_path),
            "--warmup_iterations",
            "0",
            "--variant",
            "base",
            "--variant",
            "global:curriculum.mode='global'",
        ]
    )
    assert code == 0
    (out,) = (tmp_path / "side_by_side").iterdir()
    report = json.loads((out / "summary.json").read_text())
    rows = {r["variant"]: r for r in report["variants"]}
    assert set(rows) == {"base", "global"}
    for name, row in rows.items():
        assert row["returncode"] == 0 and row["iterations"] == 2 and row["median_env_steps_per_s"] > 0
        with open(out / f"{name}_curves.csv") as f:
            table = list(csv.DictReader(f))
        assert [int(r["iteration"]) for r in table] == [0, 1]
        assert "Curriculum/level_mean" in table[0] and "Perf/total_fps" in table[0]
    with open(out / "global_curves.csv") as f:
        assert "Curriculum/window_fill" in next(csv.reader(f))  # only the global gate has a window
    env_cfgs = {
        p.name.split("_")[-1]: json.loads((p / "env_cfg.json").read_text()) for p in (tmp_path / "g1_sts").iterdir()
    }
    assert env_cfgs["global"]["curriculum"]["mode"] == "global" and env_cfgs["base"]["curriculum"]["mode"] == "per_env"
    assert "| base |" in (out / "summary.md").read_text()


def test_variants_resume_side_by_side_from_a_shipped_checkpoint(tmp_path):
    shipped = Path(STS_GYM_ROOT_DIR) / "resources" / "policies" / "g1_sts" / "model.pt"
    code = side_by_side.main(
        [
            "--num_envs",
            "2",
            "--max_iterations",
            "1",
            "--device",
            "cpu",
            "--logdir",
            str(tmp_path),
            "--warmup_iterations",
            "0",
            "--resume_from",
            str(shipped),
            "--variant",
            "ent0:train.algorithm.entropy_coef=0.0",
        ]
    )
    assert code == 0
    (out,) = (tmp_path / "side_by_side").iterdir()
    iteration = torch.load(shipped, map_location="cpu", weights_only=False)["iter"]  # saved on a GPU
    assert [p.name for p in (out / "init").iterdir()] == [f"model_{iteration}.pt"]
    report = json.loads((out / "summary.json").read_text())
    assert report["resume_from"] == str(shipped) and report["variants"][0]["returncode"] == 0
    with open(out / "ent0_curves.csv") as f:
        assert [int(r["iteration"]) for r in csv.DictReader(f)] == [iteration + 1]  # the iteration count goes on


def test_resuming_from_a_file_that_is_not_a_checkpoint_is_a_clear_error(tmp_path, capsys):
    bad = tmp_path / "notes.txt"
    bad.write_text("not a checkpoint")
    with pytest.raises(SystemExit) as e:
        side_by_side.main(["--logdir", str(tmp_path / "logs"), "--resume_from", str(bad), "--variant", "a"])
    assert e.value.code == 2 and "--resume_from" in capsys.readouterr().err
    assert not any((tmp_path / "logs" / "side_by_side").iterdir())
