"""The robot description apart from the task (sts_gym/robots), HumanoidCfg's unset robot fields and their errors,
and terminations and policy observations as declared terms (sts_gym/envs/base/terms.py)."""

from __future__ import annotations

import dataclasses

import pytest
import torch

import sts_gym.tasks  # noqa: F401
from sts_gym.envs.base.humanoid import Humanoid
from sts_gym.envs.base.humanoid_config import HumanoidCfg
from sts_gym.envs.base.rewards import RewardTerm
from sts_gym.envs.base.terms import REQUIRED_ROBOT_FIELDS, TaskConfigError, TerminationTerm
from sts_gym.robots import HumanoidRobot
from sts_gym.robots.g1 import G1, G1_UNITREE, PAPER_KV, UNITREE_KD, UNITREE_KP
from sts_gym.tasks.g1_sts.g1_sts_config import G1StsCfg, G1StsUnitreeCfg
from sts_gym.utils import math as qmath
from sts_gym.utils.cli import get_args
from sts_gym.utils.errors import UserError
from sts_gym.utils.overrides import ConfigOverrideError, update_cfg_from_args
from sts_gym.utils.task_registry import task_registry


class StandCfg(HumanoidCfg):
    """A minimal task straight on Humanoid: the G1, one reward term, the base's terminations and observations."""

    class env(HumanoidCfg.env):
        num_envs = 2
        num_actions = G1.num_actions

    class asset(G1.asset_cfg(), HumanoidCfg.asset):
        pass

    class control(G1.control_cfg(), HumanoidCfg.control):
        joint_armature = None  # the model file's
        joint_frictionloss = None

    class rewards(HumanoidCfg.rewards):
        class terms(HumanoidCfg.rewards.terms):
            survival = RewardTerm(1.0)


def test_humanoid_cfg_names_no_robot():
    cfg = HumanoidCfg()
    for section, name in (path.split(".") for path in REQUIRED_ROBOT_FIELDS):
        assert getattr(getattr(cfg, section), name) in (None, []), f"HumanoidCfg.{section}.{name}"


def test_g1_sts_takes_its_robot_from_robots_g1():
    cfg, unitree = G1StsCfg(), G1StsUnitreeCfg()
    assert cfg.asset.joint_names == list(G1.joint_names) and len(G1.joint_names) == cfg.env.num_actions == 29
    assert cfg.asset.scene_xml.endswith("resources/robots/g1/scene_sts.xml")
    assert (cfg.asset.root_body, cfg.asset.torso_body, cfg.asset.head_site) == ("pelvis", "torso_link", "head")
    assert cfg.control.kd == list(PAPER_KV) and cfg.control.kp == [200.0] * 29
    assert (cfg.control.joint_armature, cfg.control.joint_frictionloss) == (0.01, 0.3)
    assert (unitree.control.kp, unitree.control.kd) == (list(UNITREE_KP), list(UNITREE_KD))
    assert (unitree.control.joint_armature, unitree.control.joint_frictionloss) == (None, None)
    assert G1_UNITREE.joint_names == G1.joint_names and G1_UNITREE.action_scale == G1.action_scale
    legs = cfg.asset.mirror_pairs["legs"]
    assert [(p.left, p.sign) for p in legs[:4]] == [
        ("left_hip_pitch_joint", 1.0),
        ("left_hip_roll_joint", -1.0),
        ("left_hip_yaw_joint", -1.0),
        ("left_knee_joint", 1.0),
    ]


def test_a_robot_description_checks_its_lists():
    with pytest.raises(ValueError, match=r"robot 'g1': kd has 28 entries, joint_names has 29"):
        dataclasses.replace(G1, kd=G1.kd[:-1])
    with pytest.raises(ValueError, match=r"name joints not in joint_names: \['waist_yw_joint'\]"):
        dataclasses.replace(G1, yaw_joints=("waist_yw_joint",))
    assert isinstance(G1, HumanoidRobot)


@pytest.mark.parametrize("path", REQUIRED_ROBOT_FIELDS)
def test_an_unset_robot_field_is_named_at_env_build(path):
    section, name = path.split(".")
    cfg = StandCfg()
    setattr(getattr(cfg, section), name, [] if isinstance(getattr(getattr(cfg, section), name), list) else None)
    with pytest.raises(
        TaskConfigError,
        match=rf"cfg\.{section}\.{name} is not set .*set it in the task config's "
        rf"`class {section}`.*sts_gym/robots/",
    ):
        Humanoid(cfg, "cpu")
    assert issubclass(TaskConfigError, UserError)


def test_plain_humanoid_cfg_fails_on_its_first_unset_field():
    with pytest.raises(TaskConfigError, match=r"cfg\.env\.num_actions is not set"):
        Humanoid(HumanoidCfg(), "cpu")


@pytest.fixture(scope="module")
def stand():
    env = Humanoid(StandCfg(), "cpu")
    env.reset()
    return env


def test_a_task_on_humanoid_gets_the_base_observation_and_terminations(stand):
    assert stand.get_observations()["policy"].shape == (2, 3 + 3 + 3 + 29 * 3)  # no beta_max
    assert sorted(stand.termination_functions) == ["abs_pitch_above", "abs_roll_above", "com_height_below"]
    _, rew, _, _ = stand.step(torch.zeros(2, 29))
    assert torch.isfinite(rew).all()


def tilt(env, pitch: list[float]) -> None:
    q = env.sim.qpos.clone()
    q[:, 3:7] = qmath.quat_from_euler_xyz(torch.zeros(2), torch.tensor(pitch), torch.zeros(2))
    env.sim.qpos.copy_(q)
    env.sim.forward()
    env.compute_derived(contacts=False)
    env.check_termination()


def test_terminations_follow_the_declared_terms(stand):
    tilt(stand, [0.0, 1.2])
    assert stand.terminated_buf.tolist() == [False, True]
    cfg = StandCfg()
    cfg.termination.terms.abs_pitch_above = None  # dropped
    cfg.termination.terms.com_height_below = None
    env = Humanoid(cfg, "cpu")
    env.reset()
    assert sorted(env.termination_functions) == ["abs_roll_above"]
    tilt(env, [0.0, 1.2])
    assert env.terminated_buf.tolist() == [False, False]


@pytest.mark.parametrize(
    "change, message",
    [
        (
            lambda t: setattr(t.terms, "com_heigth_below", TerminationTerm(params={"z": 0.3})),
            r"cfg\.termination\.terms\.com_heigth_below: Humanoid has no method _terminate_com_heigth_below; its "
            r"terminations: abs_pitch_above, abs_roll_above, com_height_below",
        ),
        (
            lambda t: setattr(t.terms, "com_height_below", TerminationTerm(params={"h": 0.3})),
            r"cfg\.termination\.terms\.com_height_below\.params: unknown 'h' and missing 'z' for "
            r"Humanoid\._terminate_com_height_below\(z\)",
        ),
        (lambda t: setattr(t.terms, "abs_roll_above", 0.5), r"must be a TerminationTerm\(params=\{\.\.\.\}\) or None"),
        (
            lambda t: setattr(t, "com_z_below", 0.3),
            r"cfg\.termination\.com_z_below: terminations are now one "
            r"TerminationTerm",
        ),
        (lambda t: setattr(t, "terms", None), r"cfg\.termination\.terms is not set"),
    ],
)
def test_termination_term_errors(change, message):
    cfg = StandCfg()
    change(cfg.termination)
    with pytest.raises(TaskConfigError, match=message):
        Humanoid(cfg, "cpu")


@pytest.mark.parametrize(
    "policy, message",
    [
        (
            ["gravity", "gyroo"],
            r"cfg\.observations\.policy: Humanoid has no method _obs_gyroo; its observation terms: "
            r"acc, actions, beta_max, com_height, com_vel, dof_pos",
        ),
        (["gravity", "gravity"], r"'gravity' is listed twice"),
        ([], r"must be a non-empty list"),
    ],
)
def test_observation_term_errors(policy, message):
    cfg = StandCfg()
    cfg.observations.policy = policy
    with pytest.raises(TaskConfigError, match=message):
        Humanoid(cfg, "cpu")


def test_critic_extras_are_declared_observation_terms():
    cfg = StandCfg()
    cfg.observations.critic_extra = ["com_vel", "head_height"]
    env = Humanoid(cfg, "cpu")
    env.reset()
    policy, critic = env.obs["policy"], env.obs["critic"]
    assert critic.shape[1] == policy.shape[1] + 4
    assert torch.equal(critic[:, -4:-1], env.com_vel.clamp(-100, 100))
    assert torch.equal(critic[:, -1], env.head_height)
    cfg.observations.critic_extra = ["head_heigth"]
    with pytest.raises(
        TaskConfigError, match=r"cfg\.observations\.critic_extra: Humanoid has no method _obs_head_heigth"
    ):
        Humanoid(cfg, "cpu")


def test_a_noise_scale_must_name_an_observation_term():
    cfg = StandCfg()
    cfg.noise.scales.dof_poss = 0.01
    with pytest.raises(TaskConfigError, match=r"cfg\.noise\.scales\.dof_poss: Humanoid has no observation term"):
        Humanoid(cfg, "cpu")


def test_g1_sts_declares_the_papers_observation_and_the_noise_follows_its_terms():
    cfg, _ = task_registry.get_cfgs("g1_sts")
    assert cfg.observations.policy == ["gravity", "gyro", "acc", "dof_pos", "dof_vel", "actions", "beta_max"]
    cfg = StandCfg()
    cfg.observations.policy = ["gyro", "dof_pos", "beta_max"]
    env = Humanoid(cfg, "cpu")
    env.reset()
    assert env.obs_noise_scale.tolist() == pytest.approx([0.2] * 3 + [0.01] * 29 + [0.0])


def test_set_turns_a_termination_term_off_or_changes_its_params():
    cfg, _ = task_registry.get_cfgs("g1_sts")
    update_cfg_from_args(
        cfg,
        None,
        get_args(
            [
                "--set",
                "termination.terms.abs_pitch_above=None",
                "--set",
                "termination.terms.com_height_below.params.z=0.3",
            ]
        ),
    )
    assert cfg.termination.terms.abs_pitch_above is None
    assert cfg.termination.terms.com_height_below == TerminationTerm(params={"z": 0.3})
    with pytest.raises(ConfigOverrideError, match=r"termination\.terms\.abs_roll_above is a config section"):
        update_cfg_from_args(cfg, None, get_args(["--set", "termination.terms.abs_roll_above=0.4"]))


def test_an_old_proprioception_override_is_an_error():
    class Old(Humanoid):
        def proprioception(self):
            return self.dof_pos

    with pytest.raises(
        TaskConfigError,
        match=r"Old\.proprioception\(\): the policy observation is now "
        r"cfg\.observations\.policy",
    ):
        Old(StandCfg(), "cpu")
