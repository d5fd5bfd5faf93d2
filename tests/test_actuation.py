"""The paper's actuation as trained: explicit gains and damping, joint armature, and enough steady torque to stand."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

import sts_gym.tasks  # noqa: F401
from sts_gym.envs.base.humanoid import Humanoid
from sts_gym.envs.base.terms import TaskConfigError
from sts_gym.robots.g1 import PAPER_KV
from sts_gym.utils.actuation import action_scales, holding_torques, steady_authority
from sts_gym.utils.cli import get_args
from sts_gym.utils.task_registry import task_registry

LEG_JOINTS = slice(0, 12)
MARGIN = 1.5


@pytest.fixture(scope="module")
def env():
    env, _ = task_registry.make_env("g1_sts", args=get_args(["--num_envs", "1", "--device", "cpu"]))
    return env


@pytest.fixture(scope="module")
def holding_need(env) -> np.ndarray:
    """(nu,) median over two standing references per chair lane of the torque that holding them takes."""
    lanes = env.poses.lane.cpu().numpy()
    picks = [int(i) for lane in range(env.num_lanes) for i in np.flatnonzero(lanes == lane)[:2]]
    refs = env.poses.standing_qpos[picks].cpu().numpy()
    return np.median(holding_torques(env.mj_model, refs), axis=0)


def _authority(task: str) -> np.ndarray:
    cfg, _ = task_registry.get_cfgs(task)
    scales = action_scales(cfg.control.action_scale, cfg.control.action_scale_by_joint, cfg.asset.joint_names)
    return steady_authority(cfg.control.kp, scales, cfg.curriculum.beta_min)


def test_the_model_gets_the_configured_gains_damping_and_armature(env):
    m = env.mj_model
    np.testing.assert_allclose(m.actuator_gainprm[:, 0], 200.0)
    np.testing.assert_allclose(m.actuator_biasprm[:, 1], -200.0)
    np.testing.assert_allclose(m.actuator_biasprm[:, 2], -np.asarray(PAPER_KV))  # explicit kv, not dampratio
    dofs = m.jnt_dofadr[m.actuator_trnid[:, 0]]
    np.testing.assert_allclose(m.dof_armature[dofs], 0.01)
    assert (m.actuator_forcelimited == 1).all() and m.actuator_forcerange[0, 1] == 88.0  # the G1's real limits


def test_joint_friction_is_the_released_models_and_can_be_switched_off(env):
    dofs = env.mj_model.jnt_dofadr[env.mj_model.actuator_trnid[:, 0]]
    np.testing.assert_allclose(env.mj_model.dof_frictionloss[dofs], 0.3)
    cfg, _ = task_registry.get_cfgs("g1_sts")
    cfg.control.joint_frictionloss = None  # keep the model file's (none)
    mjm = _ModelOnly(cfg).load_model()
    assert (mjm.dof_frictionloss == 0).all()
    cfg.control.joint_frictionloss = -1.0
    with pytest.raises(ValueError, match="joint_frictionloss must be >= 0"):
        _ModelOnly(cfg).load_model()


def test_constraint_scaling_is_that_of_the_simulated_armature():
    """The armature set on the compiled model (cfg.control.joint_armature) is also the one MuJoCo scales the
    constraints with (dof_invweight0, body_invweight0) and the solver's tolerance by (stat.meaninertia): as if
    the model file had been compiled with it."""
    cfg, _ = task_registry.get_cfgs("g1_sts")
    loader = _ModelOnly(cfg)
    mjm = loader.load_model()
    spec = mujoco.MjSpec.from_file(str(loader.scene_path()))
    for name in cfg.asset.joint_names:
        spec.joint(name).armature = cfg.control.joint_armature
    compiled = spec.compile()
    as_file = mujoco.MjModel.from_xml_path(str(loader.scene_path()))
    assert np.abs(as_file.dof_invweight0 - compiled.dof_invweight0).max() > 0.1 * compiled.dof_invweight0.max()
    for field in ("dof_invweight0", "body_invweight0", "dof_M0", "actuator_acc0"):
        np.testing.assert_allclose(getattr(mjm, field), getattr(compiled, field), rtol=1e-9, atol=1e-12, err_msg=field)
    assert mjm.stat.meaninertia == pytest.approx(compiled.stat.meaninertia, rel=1e-12)


def test_the_papers_gains_hold_every_leg_joint_at_the_beta_floor(env, holding_need):
    auth = _authority("g1_sts")
    short = {
        env.joint_names[j]: (round(auth[j], 2), round(holding_need[j], 2))
        for j in range(12)
        if auth[j] < MARGIN * holding_need[j]
    }
    assert not short, f"kp*s*beta_min below {MARGIN}x the holding torque (authority, need): {short}"


def test_unitree_gains_cannot_hold_the_ankles(env, holding_need):
    """The same check on Unitree's deployment gains fails: the ankle pitch can hold less than standing needs."""
    auth = _authority("g1_sts_unitree")[LEG_JOINTS]
    short = [env.joint_names[j] for j in range(12) if auth[j] < holding_need[j]]
    assert {"left_ankle_pitch_joint", "right_ankle_pitch_joint"} <= set(short)


def test_action_scale_by_joint_replaces_only_the_named_joints():
    args = get_args(
        [
            "--num_envs",
            "1",
            "--device",
            "cpu",
            "--set",
            "control.action_scale_by_joint={'waist_pitch_joint': 0.06, 'left_knee_joint': 0.3}",
        ]
    )
    env, _ = task_registry.make_env("g1_sts", args=args)
    cfg, _ = task_registry.get_cfgs("g1_sts")
    expected = list(cfg.control.action_scale)
    expected[env.joint_names.index("waist_pitch_joint")] = 0.06
    expected[env.joint_names.index("left_knee_joint")] = 0.3
    np.testing.assert_allclose(env.action_scale.numpy(), expected, rtol=1e-6)


@pytest.mark.parametrize(
    "by_joint, match",
    [
        ({"waist_pich_joint": 0.06}, r"names no actuated joint: 'waist_pich_joint'; known: left_hip_pitch_joint"),
        ({"waist_pitch_joint": 0.0}, r"gives waist_pitch_joint 0.0: an action scale must be a positive number"),
        ({"waist_pitch_joint": "big"}, r"gives waist_pitch_joint 'big'"),
        (0.06, r"must be a dict \{joint name: rad per unit action\}, got 0.06"),
    ],
)
def test_action_scale_by_joint_refuses_what_it_cannot_apply(by_joint, match):
    with pytest.raises(ValueError, match=match):
        action_scales([0.1] * 29, by_joint, task_registry.get_cfgs("g1_sts")[0].asset.joint_names)


def test_a_misspelt_joint_fails_the_env_before_it_is_built():
    args = get_args(["--num_envs", "1", "--device", "cpu", "--set", "control.action_scale_by_joint={'waist': 0.06}"])
    with pytest.raises(TaskConfigError, match=r"cfg.control.action_scale_by_joint names no actuated joint: 'waist'"):
        task_registry.make_env("g1_sts", args=args)


def test_holding_torque_scales_with_gravity(env):
    """Twice the gravity, twice the torque a static pose needs: the measurement sees the load, not the servo."""
    ref = env.poses.standing_qpos[:1].cpu().numpy()
    normal = holding_torques(env.mj_model, ref, hold_s=0.4)[0]
    heavy_model = env.mj_model.__copy__()
    heavy_model.opt.gravity[:] = 2.0 * env.mj_model.opt.gravity
    heavy = holding_torques(heavy_model, ref, hold_s=0.4)[0]
    for name in ("left_knee_joint", "right_knee_joint", "left_ankle_pitch_joint", "right_ankle_pitch_joint"):
        j = env.joint_names.index(name)
        assert 1.7 < heavy[j] / normal[j] < 2.3, (name, normal[j], heavy[j])


def test_holding_torque_is_measured_at_its_own_step_whatever_the_task_steps(env):
    """A task that steps its physics at 4 ms gets the load measured at 2 ms, and keeps its own step."""
    ref = env.poses.standing_qpos[:1].cpu().numpy()
    fine = holding_torques(env.mj_model, ref, hold_s=0.4)[0]
    coarse_model = env.mj_model.__copy__()
    coarse_model.opt.timestep = 0.004
    np.testing.assert_allclose(holding_torques(coarse_model, ref, hold_s=0.4)[0], fine)
    assert coarse_model.opt.timestep == 0.004


class _ModelOnly(Humanoid):
    """A task's model loading (load_model, compile_scene, configure_model) without building a simulator."""

    def __init__(self, cfg):
        self.cfg = cfg
