"""A rollout warns when the robot it builds is not the one the checkpoint was trained on (env_cfg.json beside it)."""

from __future__ import annotations

import json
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
    assert [d for d in trained_config_differences(SHIPPED / task / "model.pt", cfg) if "equivalent" not in d] == []


def _g1_stand_run(tmp_path: Path, **saved_asset) -> Path:
    """A run folder holding the shipped g1_stand checkpoint and its saved env config with `saved_asset`'s fields
    set (None: left out)."""
    run = tmp_path / "run"
    run.mkdir()
    shutil.copy(SHIPPED / "g1_stand" / "model.pt", run / "model_95.pt")
    saved = json.loads((SHIPPED / "g1_stand" / "env_cfg.json").read_text())
    for key, value in saved_asset.items():
        if value is None:
            saved["asset"].pop(key, None)
        else:
            saved["asset"][key] = value
    (run / "env_cfg.json").write_text(json.dumps(saved))
    return run / "model_95.pt"


def test_a_trained_scene_the_task_rolls_out_the_same_way_is_a_note_not_a_warning(tmp_path, capsys):
    cfg, _ = task_registry.get_cfgs("g1_stand")
    ckpt = _g1_stand_run(tmp_path, scene_xml="{STS_GYM_ROOT}/resources/robots/g1/scene_sts.xml", seat_geom="seat")
    (found,) = warn_if_trained_differently(ckpt, cfg, "evaluate")
    assert found["key"] == "asset.scene_xml" and "non-colliding and 5 m below the floor" in found["equivalent"]
    err = capsys.readouterr().err
    assert "[evaluate] note:" in err and "scene_sts.xml" in err and "WARNING" not in err and "--set" not in err


def test_the_same_scene_without_the_seat_switched_off_is_another_robot(tmp_path, capsys):
    cfg, _ = task_registry.get_cfgs("g1_stand")
    ckpt = _g1_stand_run(tmp_path, scene_xml="{STS_GYM_ROOT}/resources/robots/g1/scene_sts.xml", seat_geom=None)
    (found,) = warn_if_trained_differently(ckpt, cfg, "evaluate")
    assert found["key"] == "asset.scene_xml" and "equivalent" not in found
    err = capsys.readouterr().err
    assert "[evaluate] WARNING" in err and "note:" not in err
    assert err.rstrip().endswith("--set 'asset.scene_xml={STS_GYM_ROOT}/resources/robots/g1/scene_sts.xml'")


def test_other_feet_friction_and_time_step_are_each_reported(tmp_path):
    ckpt = _run_folder(
        tmp_path, asset__foot_contacts="released_spheres", control__joint_frictionloss=None, sim__substeps=3
    )
    cfg, _ = task_registry.get_cfgs("g1_sts")
    cfg.env.episode_length_s = 5.0  # the protocol's to set: not compared
    found = {d["key"]: (d["trained"], d["now"]) for d in trained_config_differences(ckpt, cfg)}
    assert found == {
        "asset.foot_contacts": ("released_spheres", "model"),
        "control.joint_frictionloss": (None, 0.3),
        "sim.substeps": (3, 5),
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
    by_joint = dict(cfg.control.action_scale_by_joint)
    cfg.control.action_scale_by_joint = {**by_joint, "waist_pitch_joint": now[waist]}
    warn_if_trained_differently(ckpt, cfg, "play")
    err = capsys.readouterr().err.rstrip()
    assert "--set 'control.action_scale=[" in err and err.endswith("--set 'control.action_scale_by_joint={}'")
    cfg.control.action_scale_by_joint = {**by_joint, "waist_pitch_joint": doubled[waist]}  # the same, by name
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
