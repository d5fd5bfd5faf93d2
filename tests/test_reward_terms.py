"""Reward terms as one spec each (sts_gym/envs/base/rewards.py): binding and its errors, config copies, `--set`,
g1_sts's terms against the config the shipped checkpoint was trained with, and the reward table of docs/method.md."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch

import sts_gym.tasks  # noqa: F401
from sts_gym.envs.base.humanoid import Humanoid
from sts_gym.envs.base.humanoid_config import HumanoidCfg
from sts_gym.envs.base.rewards import RewardTerm, RewardTermError, bind_reward_terms
from sts_gym.tasks.g1_sts.g1_sts import G1Sts
from sts_gym.tasks.g1_sts.g1_sts_config import G1StsCfg
from sts_gym.utils.cli import get_args
from sts_gym.utils.errors import UserError
from sts_gym.utils.overrides import ConfigOverrideError, update_cfg_from_args
from sts_gym.utils.run_folders import STS_GYM_ROOT_DIR
from sts_gym.utils.task_registry import task_registry

STAGES = ("common", "standing")


class FakeEnv:
    def _reward_upright(self, k):
        return torch.tensor([k])

    def _reward_alive(self):
        return torch.tensor([1.0])

    def _reward_loose(self, **kwargs):
        return torch.tensor([float(len(kwargs))])


def rewards(**terms) -> SimpleNamespace:
    return SimpleNamespace(terms=SimpleNamespace(**terms))


def test_terms_bind_to_their_functions_with_their_params():
    bound = bind_reward_terms(
        FakeEnv(),
        rewards(
            upright=RewardTerm(2.0, stage="standing", params={"k": 3.0}),
            alive=RewardTerm(0.0),
            loose=RewardTerm(1.0, params={"a": 1}),
        ),
        STAGES,
    )
    assert list(bound) == ["alive", "loose", "upright"]  # name order, zero weights included (checked too)
    assert float(bound["upright"].function()) == 3.0 and bound["upright"].spec.stage == "standing"
    assert float(bound["loose"].function()) == 1.0  # **kwargs takes any parameter


@pytest.mark.parametrize(
    "terms, message",
    [
        (
            {"uprite": RewardTerm(1.0)},
            r"cfg\.rewards\.terms\.uprite: FakeEnv has no method _reward_uprite; its reward "
            r"terms: alive, loose, upright",
        ),
        (
            {"alive": RewardTerm(0.0, stage="standng")},
            r"cfg\.rewards\.terms\.alive\.stage 'standng' is not a stage of "
            r"FakeEnv; its stages: common, standing",
        ),
        (
            {"upright": RewardTerm(1.0, params={"kk": 1.0})},
            r"terms\.upright\.params: unknown 'kk' and missing 'k' for "
            r"FakeEnv\._reward_upright\(k\)",
        ),
        ({"upright": RewardTerm(1.0)}, r"missing 'k'"),
        ({"alive": RewardTerm(1.0, params={"k": 1.0})}, r"unknown 'k' for FakeEnv\._reward_alive\(\)"),
        ({"alive": 1.0}, r"cfg\.rewards\.terms\.alive must be a RewardTerm"),
        ({"alive": RewardTerm("abc")}, r"alive\.weight must be a finite number, got 'abc'"),
        ({"alive": RewardTerm(float("nan"))}, r"alive\.weight must be a finite number"),
        ({"upright": RewardTerm(1.0, params=3)}, r"upright\.params must be a dict"),
    ],
)
def test_a_bad_term_is_an_error_that_names_it_and_what_is_known(terms, message):
    with pytest.raises(RewardTermError, match=message):
        bind_reward_terms(FakeEnv(), rewards(**terms), STAGES)


@pytest.mark.parametrize("section", ["scales", "stages", "coefficients"])
def test_the_old_reward_sections_are_an_error_not_ignored(section):
    cfg = rewards(alive=RewardTerm(1.0))
    setattr(cfg, section, SimpleNamespace(alive=1.0))
    with pytest.raises(RewardTermError, match=rf"cfg\.rewards\.{section}: reward terms are now one RewardTerm"):
        bind_reward_terms(FakeEnv(), cfg, STAGES)


def test_a_stage_typo_fails_before_the_model_is_compiled(monkeypatch):
    assert issubclass(RewardTermError, UserError)  # the scripts print it as one line "error: ..." (exit code 2)

    def no_model(self):
        raise AssertionError("the model was loaded before the reward terms were checked")

    monkeypatch.setattr(G1Sts, "load_model", no_model)
    cfg, _ = task_registry.get_cfgs("g1_sts")
    cfg.rewards.terms.pose.stage = "stnading"
    with pytest.raises(
        RewardTermError,
        match=r"terms\.pose\.stage 'stnading' is not a stage of G1Sts; its stages: "
        r"common, rising, rise_low, standing, risen",
    ):
        task_registry.make_env("g1_sts", args=get_args(["--num_envs", "2", "--device", "cpu"]), env_cfg=cfg)


def test_reward_gates_check_the_tasks_stage_columns():
    env = SimpleNamespace(
        reward_stages=("common", "up"), num_envs=2, stage_gates=torch.ones(2, 3), _stage_idx=torch.tensor([0, 1])
    )
    with pytest.raises(RuntimeError, match=r"stage_gates is \(2, 3\); it must be \(num_envs, 2\)"):
        Humanoid.reward_gates(env)
    env.stage_gates = torch.tensor([[1.0, 0.0], [1.0, 1.0]])
    torch.testing.assert_close(Humanoid.reward_gates(env), env.stage_gates)
    assert Humanoid.reward_gates(SimpleNamespace(reward_stages=("common",))) is None


def test_config_instances_own_their_terms():
    a, b = G1StsCfg(), G1StsCfg()
    a.rewards.terms.pose.weight = 0.0
    a.rewards.terms.pose.params["k"] = 1.0
    assert b.rewards.terms.pose == RewardTerm(4.0, stage="standing", params={"k": 10.0})
    assert G1StsCfg.rewards.terms.pose.weight == 4.0 and G1StsCfg().rewards.terms.pose.params == {"k": 10.0}
    assert HumanoidCfg().rewards.terms.__dict__ == {}


def test_set_reaches_a_terms_weight_stage_and_params():
    cfg, _ = task_registry.get_cfgs("g1_sts")
    update_cfg_from_args(
        cfg,
        None,
        get_args(
            [
                "--set",
                "rewards.terms.pose.weight=0",
                "--set",
                "rewards.terms.zmp.params.k=7.5",
                "--set",
                "rewards.terms.survival.stage=common",
            ]
        ),
    )
    t = cfg.rewards.terms
    assert t.pose.weight == 0 and t.zmp.params == {"k": 7.5} and t.survival.stage == "common"
    assert cfg.to_dict()["rewards"]["terms"]["zmp"] == {"weight": 4.0, "stage": "standing", "params": {"k": 7.5}}


@pytest.mark.parametrize(
    "text, message",
    [
        ("rewards.terms.zmp.params.kk=1", r"rewards\.terms\.zmp\.params has no field 'kk'; known fields: k$"),
        ("rewards.terms.zpm.weight=0", r"rewards\.terms has no field 'zpm'; known fields: .*zmp"),
        ("rewards.scales.zmp=0", r"rewards has no field 'scales'; known fields: .*terms"),
        ("rewards.terms.zmp=0", r"rewards\.terms\.zmp is a config section"),
    ],
)
def test_set_with_a_bad_term_key_lists_the_known_ones(text, message):
    cfg, _ = task_registry.get_cfgs("g1_sts")
    with pytest.raises(ConfigOverrideError, match=message):
        update_cfg_from_args(cfg, None, get_args(["--set", text]))


def test_g1_sts_weight_zero_drops_a_term_and_params_reach_its_function():
    cfg, _ = task_registry.get_cfgs("g1_sts")
    cfg.apply_ablation("cop_off")
    cfg.rewards.terms.pose.params["k"] = 0.0
    env, _ = task_registry.make_env("g1_sts", args=get_args(["--num_envs", "2", "--device", "cpu"]), env_cfg=cfg)
    weighted = {name for name, term in cfg.to_dict()["rewards"]["terms"].items() if term["weight"] != 0.0}
    assert "zmp" not in env.reward_names and "cop_centring" not in env.reward_names
    assert set(env.reward_names) == weighted and "joint_limits" not in weighted and "rise_time" not in weighted
    torch.testing.assert_close(env.reward_functions["pose"](), torch.ones(2))  # exp(-0 * x)
    assert env.reward_stage["pitch_rate"] == "rise_low" and env.reward_weights["head_height_rise"] == 6.0


def shipped_reward_cfg() -> dict:
    """The reward terms of the config the shipped checkpoint was trained with."""
    shipped = Path(STS_GYM_ROOT_DIR) / "resources/policies/g1_sts/env_cfg.json"
    return json.loads(shipped.read_text())["rewards"]["terms"]


def test_g1_sts_terms_are_the_shipped_checkpoints_scales_stages_and_coefficients():
    shipped = shipped_reward_cfg()
    terms = G1StsCfg().to_dict()["rewards"]["terms"]
    off_and_new = {k for k, t in terms.items() if t["weight"] == 0.0 and k not in shipped}  # not computed: same reward
    current = {k: t for k, t in terms.items() if k not in off_and_new}
    assert current.keys() == shipped.keys()
    for name, term in current.items():
        if term["weight"] == 0.0 == shipped[name]["weight"]:  # off in both: its parameters change nothing
            assert term["stage"] == shipped[name]["stage"], name
        else:
            assert term == shipped[name], name


def test_joint_limits_is_how_far_each_joint_is_past_its_range_shrunk_by_the_margin():
    args = get_args(["--num_envs", "2", "--device", "cpu", "--set", "rewards.terms.joint_limits.weight=-1.0"])
    env, _ = task_registry.make_env("g1_sts", args=args)
    q = ((env.q_low + env.q_high) / 2).repeat(2, 1)
    q[1, 0] = env.q_high[0] + 0.01  # past the range: 0.01 + the margin
    q[1, 3] = env.q_low[3] + 0.005  # inside the range, within the margin: 0.015
    env.sim.qpos[:, env.qpos_idx] = q
    torch.testing.assert_close(env.reward_functions["joint_limits"](), torch.tensor([0.0, 0.045]))
    assert env.reward_weights["joint_limits"] == -1.0


def test_joint_limits_counts_only_the_joints_its_patterns_name():
    arms = ".*_(shoulder|elbow|wrist)_.*"
    one = get_args(
        [
            "--num_envs",
            "1",
            "--device",
            "cpu",
            "--set",
            "rewards.terms.joint_limits.weight=-1.0",
            "--set",
            f"rewards.terms.joint_limits.params.joints={arms}",
        ]
    )  # not a literal: taken as a string
    both = get_args(
        [
            "--num_envs",
            "1",
            "--device",
            "cpu",
            "--set",
            "rewards.terms.joint_limits.weight=-1.0",
            "--set",
            f"rewards.terms.joint_limits.params.joints=['{arms}', 'waist_pitch_joint']",
        ]
    )
    for args, extra in ((one, []), (both, ["waist_pitch_joint"])):
        env, _ = task_registry.make_env("g1_sts", args=args)
        env.sim.qpos[:, env.qpos_idx] = (env.q_high + 0.01).unsqueeze(0)  # all past the range by 0.01 + margin
        counted = [n for n in env.joint_names if re.fullmatch(arms, n)] + extra
        assert len(counted) == 14 + len(extra) and "left_knee_joint" not in counted
        torch.testing.assert_close(env.reward_functions["joint_limits"](), torch.tensor([0.03 * len(counted)]))


def test_action_excess_is_the_squared_raw_action_past_the_clip_on_its_joints():
    args = get_args(
        [
            "--num_envs",
            "2",
            "--device",
            "cpu",
            "--set",
            "rewards.terms.action_excess.weight=-0.1",
            "--set",
            "rewards.terms.action_excess.params.joints=.*_elbow_joint",
        ]
    )
    env, _ = task_registry.make_env("g1_sts", args=args)
    left, right = (env.joint_names.index(f"{side}_elbow_joint") for side in ("left", "right"))
    raw = torch.zeros(2, env.num_actions)
    raw[0, left], raw[0, right] = 0.9, float("nan")  # inside the clip; non-finite counts as on it
    raw[1, left], raw[1, right] = 1.5, -3.0  # past it by 0.5 and 2.0
    raw[:, 0] = 2.0  # past it, but not an elbow
    env.pre_physics_step(raw)
    torch.testing.assert_close(env.reward_functions["action_excess"](), torch.tensor([0.0, 4.25]))
    assert env.actions.abs().max() <= env.cfg.control.clip_actions  # the physics still gets the clipped action
    raw[1, right] = float("inf")
    env.pre_physics_step(raw)
    torch.testing.assert_close(env.reward_functions["action_excess"](), torch.tensor([0.0, 0.25]))


def test_joint_pose_is_pose_over_its_joints_alone():
    args = get_args(["--num_envs", "2", "--device", "cpu", "--set", "rewards.terms.joint_pose.weight=1.0"])
    env, _ = task_registry.make_env("g1_sts", args=args)
    arms = torch.tensor([n.split("_")[1] in ("shoulder", "elbow", "wrist") for n in env.joint_names])
    q = env.q_ref.clone()
    q[0, ~arms] += 0.3  # legs and waist off their reference: not counted
    q[1, arms] += 0.1
    env.sim.qpos[:, env.qpos_idx] = q
    expected = torch.exp(-0.05 * torch.tensor([0.0, 0.01 * int(arms.sum())]))
    torch.testing.assert_close(env.reward_functions["joint_pose"](), expected)
    assert int(arms.sum()) == 14 and env.reward_stage["joint_pose"] == "standing"


@pytest.mark.parametrize(
    "joints, message",
    [
        (
            "['.*_sholder_.*']",
            r"joint_limits\.params\.joints: \['\.\*_sholder_\.\*'\] match none of the actuated "
            r"joints: left_hip_pitch_joint, ",
        ),
        ("['(']", r"joint_limits\.params\.joints: \['\('\] must be regular expressions over joint names"),
        ("[]", r"joint_limits\.params\.joints: \[\] match none"),
    ],
)
def test_joint_patterns_that_name_no_joint_fail_before_the_model_is_compiled(joints, message, monkeypatch):
    monkeypatch.setattr(G1Sts, "load_model", lambda self: pytest.fail("the model was loaded before the check"))
    args = get_args(
        ["--num_envs", "1", "--device", "cpu", "--set", f"rewards.terms.joint_limits.params.joints={joints}"]
    )
    with pytest.raises(UserError, match=message):
        task_registry.make_env("g1_sts", args=args)


def test_pelvis_pitch_reads_the_pelvis_not_the_torso():
    args = get_args(["--num_envs", "2", "--device", "cpu", "--set", "rewards.terms.pelvis_pitch.weight=1.0"])
    env, _ = task_registry.make_env("g1_sts", args=args)
    env.sim.qpos[:, 3:7] = torch.tensor([1.0, 0.0, 0.0, 0.0])
    env.sim.qpos[1, 3:7] = torch.tensor([math.cos(0.15), 0.0, math.sin(0.15), 0.0])  # pelvis pitched by 0.3 rad
    waist = env.joint_names.index("waist_pitch_joint")
    env.sim.qpos[:, env.qpos_idx[waist]] = torch.tensor([0.4, -0.3])  # the torso pitched otherwise in both
    env.sim.kinematics()
    torch.testing.assert_close(env.reward_functions["pelvis_pitch"](), torch.exp(-5.0 * torch.tensor([0.0, 0.09])))


def test_the_method_docs_reward_table_is_the_config():
    readme = (Path(STS_GYM_ROOT_DIR) / "docs" / "method.md").read_text()
    rows = dict(re.findall(r"^\| `(\w+)` \| ([^|]+\|[^|]+\|[^|]+)\|", readme, flags=re.M))
    for name, term in G1StsCfg().to_dict()["rewards"]["terms"].items():
        params = ", ".join(f"{k} {tuple(v) if isinstance(v, list) else v}" for k, v in term["params"].items())
        assert name in rows, f"docs/method.md's reward table has no row for {name}"
        cells = [c.strip() for c in rows[name].split("|")]
        assert (float(cells[0]), cells[1], cells[2]) == (term["weight"], term["stage"], params or "-"), name
    assert len(rows) == len(G1StsCfg().to_dict()["rewards"]["terms"])
