"""--set overrides, side_by_side.py (concurrent variants on one device) and the per-iteration curves CSV."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch

import sts_gym.envs  # noqa: F401
from sts_gym.scripts import side_by_side
from sts_gym.utils.cli import get_args
from sts_gym.utils.overrides import ConfigOverrideError, update_cfg_from_args
from sts_gym.utils.run_folders import STS_GYM_ROOT_DIR
from sts_gym.utils.task_registry import task_registry


def test_set_overrides_reach_the_env_and_train_configs():
    env_cfg, train_cfg = task_registry.get_cfgs("g1_sts")
    args = get_args(["--set", "control.joint_frictionloss=0.1", "--set", "curriculum.mode='global'",
                     "--set", "termination.seated_timeout_s=None", "--set", "train.algorithm.entropy_coef=0.01",
                     "--set", "curriculum.lane_table=[(-1e9, [0, 1])]"])
    update_cfg_from_args(env_cfg, train_cfg, args)
    assert env_cfg.control.joint_frictionloss == 0.1 and env_cfg.curriculum.mode == "global"
    assert env_cfg.termination.seated_timeout_s is None and train_cfg.algorithm.entropy_coef == 0.01
    assert env_cfg.curriculum.lane_table == [(-1e9, [0, 1])]
    assert task_registry.get_cfgs("g1_sts")[0].control.joint_frictionloss == 0.3  # the registered default is kept


@pytest.mark.parametrize("text, message", [
    ("control.joint_fricionloss=0.3", "control has no field 'joint_fricionloss'; known fields: .*joint_frictionloss"),
    ("control=3", "control is a config section"),
    ("control.kp", "expected KEY=VALUE"),
])
def test_a_bad_override_says_what_is_wrong(text, message):
    env_cfg, _ = task_registry.get_cfgs("g1_sts")
    with pytest.raises(ConfigOverrideError, match=message):
        update_cfg_from_args(env_cfg, None, get_args(["--set", text]))


def test_train_py_reports_a_bad_override_in_one_line(tmp_path):
    r = subprocess.run([sys.executable, "sts_gym/scripts/train.py", "--device", "cpu", "--num_envs", "2",
                        "--logdir", str(tmp_path), "--set", "rewards.terms.nope.weight=1"],
                       cwd=STS_GYM_ROOT_DIR, capture_output=True, text=True, timeout=300)
    assert r.returncode == 2
    assert r.stderr.strip().splitlines()[-1].startswith(
        "error: --set 'rewards.terms.nope.weight=1': rewards.terms has no field 'nope'")
    assert not (tmp_path / "g1_sts").exists()


def test_variant_specs():
    assert side_by_side.parse_variant("base") == ("base", [])
    assert side_by_side.parse_variant("g:curriculum.mode='global',env.num_envs=8") == (
        "g", ["curriculum.mode='global'", "env.num_envs=8"])
    assert side_by_side.parse_variant("w:control.action_scale_by_joint={'a': 0.06, 'b': 0.1},x.y=[1, 2],z='p,q'") == (
        "w", ["control.action_scale_by_joint={'a': 0.06, 'b': 0.1}", "x.y=[1, 2]", "z='p,q'"])
    with pytest.raises(ValueError, match="the name must be"):
        side_by_side.parse_variant("a b:x=1")
    with pytest.raises(ValueError, match="expected KEY=VALUE"):
        side_by_side.parse_variant("a:novalue")


def test_two_variants_train_side_by_side_and_are_summarised(tmp_path):
    code = side_by_side.main(["--num_envs", "2", "--max_iterations", "2", "--device", "cpu", "--logdir", str(tmp_path),
                              "--warmup_iterations", "0", "--variant", "base",
                              "--variant", "global:curriculum.mode='global'"])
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
    env_cfgs = {p.name.split("_")[-1]: json.loads((p / "env_cfg.json").read_text())
                for p in (tmp_path / "g1_sts").iterdir()}
    assert env_cfgs["global"]["curriculum"]["mode"] == "global" and env_cfgs["base"]["curriculum"]["mode"] == "per_env"
    assert "| base |" in (out / "summary.md").read_text()


def test_variants_resume_side_by_side_from_a_shipped_checkpoint(tmp_path):
    shipped = Path(STS_GYM_ROOT_DIR) / "resources" / "policies" / "g1_sts" / "model.pt"
    code = side_by_side.main(["--num_envs", "2", "--max_iterations", "1", "--device", "cpu", "--logdir", str(tmp_path),
                              "--warmup_iterations", "0", "--resume_from", str(shipped), "--variant", "ent0:"
                              "train.algorithm.entropy_coef=0.0"])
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
