"""A rollout warns when the robot it builds is not the one the checkpoint was trained on (env_cfg.json beside it)."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

import sts_gym.tasks  # noqa: F401
from sts_gym import STS_GYM_ROOT
from sts_gym.tasks.g1_sts.eval.evaluator import Protocol, evaluate
from sts_gym.utils.actuation import action_scales
from sts_gym.utils.task_registry import task_registry, write_run_configs
from sts_gym.utils.trained_config import trained_config_differences, warn_if_trained_differently

SHIPPED = Path(STS_GYM_ROOT) / "resources" / "policies"


def _run_folder(tmp_path: Path, **asset_control) -> Path:
    """A run folder holding the shipped g1_sts checkpoint and the env config it was 'trained' with."""
    run = tmp_path / "run"
    run.mkdir()
    ckpt = run / "model_500.pt"
    shutil.copy(SHIPPED / "g1_sts" / "model.pt", ckpt)
    cfg, _ = task_registry.get_cfgs("g1_sts")
    for key, value in asset_control.items():
        section, name = key.split("__")
        setattr(getattr(cfg, section), name, value)
    write_run_configs(str(run), {"env_cfg": cfg})
    return ckpt


@pytest.mark.parametrize("task", ["g1_sts", "g1_stand"])
def test_the_shipped_policies_match_their_tasks(task):
    cfg, _ = task_registry.get_cfgs(task)
    assert trained_config_differences(SHIPPED / task / "model.pt", cfg) == []


def test_other_feet_friction_and_time_step_are_each_reported(tmp_path):
    ckpt = _run_folder(
        tmp_path, asset__foot_contacts="released_spheres", control__joint_frictionloss=None, sim__substeps=5
    )
    cfg, _ = task_registry.get_cfgs("g1_sts")
    cfg.env.episode_length_s = 5.0  # the protocol's to set: not compared
    found = {d["key"]: (d["trained"], d["now"]) for d in trained_config_differences(ckpt, cfg)}
    assert found == {
        "asset.foot_contacts": ("released_spheres", "model"),
        "control.joint_frictionloss": (None, 0.3),
        "sim.substeps": (5, 10),
    }


def test_action_scales_compare_by_value_whichever_way_they_were_given(tmp_path, capsys):
    cfg, _ = task_registry.get_cfgs("g1_sts")
    waist = cfg.asset.joint_names.index("waist_pitch_joint")
    now = action_scales(cfg.control.action_scale, cfg.control.action_scale_by_joint, cfg.asset.joint_names)
    doubled = list(now)
    doubled[waist] = 2 * now[waist]
    ckpt = _run_folder(tmp_path, control__action_scale=doubled, control__action_scale_by_joint={})
    (found,) = trained_config_differences(ckpt, cfg)
    assert found["key"] == "control.action_scale" and found["trained"] == doubled
    cfg.control.action_scale_by_joint = {"waist_pitch_joint": now[waist]}
    warn_if_trained_differently(ckpt, cfg, "play")
    err = capsys.readouterr().err.rstrip()
    assert "--set 'control.action_scale=[" in err and err.endswith("--set 'control.action_scale_by_joint={}'")
    cfg.control.action_scale_by_joint = {"waist_pitch_joint": doubled[waist]}  # the same scales, given by name
    assert trained_config_differences(ckpt, cfg) == []


def test_no_saved_config_or_an_unreadable_one_is_no_difference(tmp_path, capsys):
    ckpt = tmp_path / "model_1.pt"
    cfg, _ = task_registry.get_cfgs("g1_sts")
    assert trained_config_differences(ckpt, cfg) == []
    (tmp_path / "env_cfg.json").write_text("{not json")
    assert trained_config_differences(ckpt, cfg) == []
    assert "cannot be read" in capsys.readouterr().err


def test_the_warning_names_the_flags_that_match_the_training(tmp_path, capsys):
    ckpt = _run_folder(tmp_path, asset__foot_contacts="released_spheres")
    cfg, _ = task_registry.get_cfgs("g1_sts")
    warn_if_trained_differently(ckpt, cfg, "play")
    err = capsys.readouterr().err
    assert "[play] WARNING" in err and "asset.foot_contacts: trained with 'released_spheres'" in err
    assert err.rstrip().endswith("add: --set asset.foot_contacts=released_spheres")


def test_an_evaluation_warns_records_and_is_silent_once_matched(tmp_path, capsys):
    ckpt = _run_folder(tmp_path, asset__foot_contacts="released_spheres")
    kw = dict(lanes=1, resets=1, protocol=Protocol(steps=3), device="cpu")
    mismatched = evaluate(ckpt, **kw)
    assert "[evaluate] WARNING" in capsys.readouterr().err
    assert [d["key"] for d in mismatched.meta["trained_config_differences"]] == ["asset.foot_contacts"]
    matched = evaluate(ckpt, overrides=["asset.foot_contacts=released_spheres"], **kw)
    assert "WARNING" not in capsys.readouterr().err
    assert matched.meta["trained_config_differences"] == []
