"""The g1_sts env on Warp's CPU device: observations, rewards on crafted states, stages, terminations, resets."""

from __future__ import annotations

import math

import pytest
import torch

import sts_gym.tasks  # noqa: F401
from sts_gym.sim.ids import sensor_slice
from sts_gym.tasks.g1_sts.g1_sts_config import G1StsCfg
from sts_gym.utils import math as qmath
from sts_gym.utils.cli import get_args
from sts_gym.utils.task_registry import task_registry

N = 4


def make_env(cfg: G1StsCfg | None = None, n: int = N):
    cfg = cfg or task_registry.get_cfgs("g1_sts")[0]
    cfg.rewards.normalize = False
    env, _ = task_registry.make_env("g1_sts", args=get_args(["--num_envs", str(n), "--device", "cpu"]), env_cfg=cfg)
    return env


@pytest.fixture(scope="module")
def env():
    return make_env()


def set_state(env, qpos: torch.Tensor, qvel: torch.Tensor | None = None) -> None:
    """Put every world into a crafted state and recompute everything the rewards read."""
    env.sim.qpos.copy_(qpos)
    env.sim.qvel.copy_(torch.zeros_like(env.sim.qvel) if qvel is None else qvel)
    env.sim.ctrl.copy_(qpos[:, env.qpos_idx])  # the servos hold the crafted pose
    env.sim.forward()
    env.compute_derived()


def standing_qpos(env) -> torch.Tensor:
    return env.poses.standing_qpos[env.pose_idx].clone()


def test_observation_is_the_papers_97_vector(env):
    obs = env.get_observations()
    assert obs["policy"].shape == (N, 97)
    assert obs["critic"].shape[0] == N and obs["critic"].shape[1] > 97
    p = obs["policy"]
    torch.testing.assert_close(p[:, 9:38], env.dof_pos)  # q after g_b, omega_b, a_b
    torch.testing.assert_close(p[:, -1], env.beta_max)
    assert torch.isfinite(obs["critic"]).all()


def test_reset_starts_from_library_poses(env):
    env.reset()
    torch.testing.assert_close(env.sim.qpos, env.poses.seated_qpos[env.pose_idx])
    torch.testing.assert_close(env.seat_height, env.poses.seat_height[env.pose_idx])
    seat_top = env.sim.geom_xpos[:, env.seat_geom, 2] + env.seat_half_height
    torch.testing.assert_close(seat_top, env.seat_height)
    assert (env.lane == 0).all(), "F_max = 200 N unlocks lane 0 only"
    torch.testing.assert_close(env.head_height, env.h0, atol=1e-4, rtol=0)
    assert env.rho.abs().max() < 1e-3


def test_step_runs_and_stays_finite(env):
    env.reset()
    env.cfg.env.log_interval = 1  # publish the logs every step
    for _ in range(3):
        obs, rew, _, extras = env.step(torch.zeros(N, 29))
    assert torch.isfinite(rew).all() and torch.isfinite(obs["policy"]).all()
    assert extras["time_outs"].dtype == torch.bool
    assert "Curriculum/f_max" in extras["log"]
    assert float(extras["log"]["Curriculum/f_max"]) == 200.0
    assert {f"Episode/rew_{k}" for k in env.reward_names} <= set(extras["log"])
    env.cfg.env.log_interval = 24


def test_seated_state_rewards(env):
    env.reset()
    env.sim.forward()  # contacts and touch sensors of the seated start, its servos holding the pose
    env.compute_derived()
    assert (env.stage_mask["rise_low"] == 1).all() and (env.stage_mask["standing"] == 0).all()
    # The seated robot touches the seat with non-foot bodies: the anti-brace term counts them.
    assert (env.reward_functions["anti_brace"]() >= 1).all()
    # The seat carries most of the weight, and the COP lies between the seat and the feet.
    weight = float(env.mj_model.body_subtreemass[env.root_body]) * 9.81
    seat, feet = env.touch_force[:, 8], env.touch_force[:, :8].sum(dim=1)
    assert (seat > 0.5 * (seat + feet)).all() and (seat + feet > 0.9 * weight).all()
    assert (env.cop[:, 0] < env.feet_mid[:, 0]).all() and (env.cop[:, 0] > env.seat_point[:, 0]).all()


def test_seat_load_counts_the_hip_links_a_pelvis_touch_sensor_misses():
    cfg = task_registry.get_cfgs("g1_sts")[0]
    cfg.assist.enabled = False
    env = make_env(cfg, n=16)
    env.set_evaluation_mode(lanes=torch.full((16,), 6))  # a tall chair: the hips share the load
    env.reset()
    env.sim.forward()
    env.compute_derived()
    pelvis_touch = env.sim.sensordata[:, sensor_slice(env.mj_model, env.cfg.asset.pelvis_touch_sensor).start]
    assert (env.touch_force[:, 8] >= pelvis_touch - 1e-3).all()
    assert (env.touch_force[:, 8] > pelvis_touch + 20.0).any()


def test_standing_state_rewards(env):
    env.reset()
    set_state(env, standing_qpos(env))
    env.q_ref = env.dof_pos.clone()
    assert (env.stage_mask["standing"] == 1).all()
    torch.testing.assert_close(env.reward_functions["pose"](), torch.ones(N))
    h = env.head_height
    torch.testing.assert_close(env.reward_functions["head_height_stand"](), torch.exp(-30 * (h - 1.3236) ** 2))
    assert (env.reward_functions["head_height_stand"]() > 0.95).all()
    torch.testing.assert_close(env.reward_functions["survival"](), torch.ones(N))


def test_roll_and_pitch_terms_follow_the_trunk(env):
    env.reset()
    q = standing_qpos(env)
    roll = torch.tensor([0.0, 0.1, 0.2, -0.3])
    q[:, 3:7] = qmath.quat_from_euler_xyz(roll, torch.zeros(N), torch.zeros(N))
    q[:, 2] += 0.3  # in the air, so nothing but the trunk angle matters
    set_state(env, q)
    torch.testing.assert_close(env.trunk_roll, roll, atol=2e-3, rtol=0)  # waist joints of the reference pose
    torch.testing.assert_close(env.reward_functions["roll"](), torch.exp(-10 * env.trunk_roll**2))
    torch.testing.assert_close(env.reward_functions["torso_pitch"](), torch.exp(-20 * env.trunk_pitch**2))


def test_waist_yaw_symmetry_and_foot_terms(env):
    env.reset()
    q = standing_qpos(env)
    i_yaw = env.qpos_idx[env.joint_names.index("waist_yaw_joint")]
    i_lknee = env.qpos_idx[env.joint_names.index("left_knee_joint")]
    i_rknee = env.qpos_idx[env.joint_names.index("right_knee_joint")]
    q[:, i_yaw] = 0.3
    q[:, i_lknee] = q[:, i_rknee] + 0.2  # a 0.2 rad mirror error on the knees only
    set_state(env, q)
    torch.testing.assert_close(env.reward_functions["waist_yaw"](), torch.full((N,), math.exp(-10 * 0.09)))
    base = standing_qpos(env)
    lp, rp = base[:, env.qpos_idx[env.mirror_left]], base[:, env.qpos_idx[env.mirror_right]]
    base_err = ((lp - env.mirror_sign * rp) ** 2).sum(dim=1)  # the reference stance's own asymmetry
    assert (env.reward_functions["symmetry"]() < torch.exp(-5 * base_err)).all()
    # Lift the whole robot 5 cm: both soles are 5 cm up (plus their standing height), so the term drops.
    q = standing_qpos(env)
    set_state(env, q)
    flat = env.reward_functions["foot_contact"]()
    lifted = (env.foot_height + 0.05).clamp(min=0).sum(dim=1)
    q[:, 2] += 0.05
    set_state(env, q)
    torch.testing.assert_close(env.reward_functions["foot_contact"](), torch.exp(-50 * lifted), atol=1e-4, rtol=1e-3)
    assert (env.reward_functions["foot_contact"]() < flat).all()
    torch.testing.assert_close(env.reward_functions["ankle_flat"](), torch.exp(-10 * env.foot_tilt))


def test_spin_pitch_rate_and_damping_read_the_torso_gyro(env):
    env.reset()
    q = standing_qpos(env)
    q[:, 2] += 0.3
    qvel = torch.zeros_like(env.sim.qvel)
    wy = torch.tensor([0.0, 0.5, -0.5, 1.0])
    qvel[:, 4] = wy  # free-joint angular velocity about the (upright) pelvis y axis
    qvel[:, 3] = 0.2
    set_state(env, q, qvel)
    gyro = env.gyro
    torch.testing.assert_close(gyro[:, 1], wy, atol=0.05, rtol=0)
    torch.testing.assert_close(env.reward_functions["pitch_rate"](), gyro[:, 1] * gyro[:, 1].abs())
    torch.testing.assert_close(env.reward_functions["pitch_damp"](), torch.exp(-5 * gyro[:, 1] ** 2))
    torch.testing.assert_close(env.reward_functions["spin"](), torch.exp(-0.5 * (gyro[:, 0] ** 2 + gyro[:, 2] ** 2)))


def test_progress_smoothness_and_com_velocity(env):
    env.reset()
    env.head_delta = torch.tensor([0.001, -0.01, 0.05, 0.0])
    torch.testing.assert_close(env.reward_functions["progress"](), torch.tensor([0.3, -1.0, 5.0, 0.0]))
    env.actions = torch.zeros(N, 29)
    env.last_actions = torch.zeros(N, 29)
    env.last_last_actions = torch.zeros(N, 29)
    env.actions[0, 0] = 1.0  # |da| = 1, |d2a| = 1
    env.sim.qvel.zero_()
    torch.testing.assert_close(env.reward_functions["smoothness"]()[0], torch.tensor(-0.2))
    env.com_vel = torch.tensor([[0.3, 0.4, 1.0]] * N)
    torch.testing.assert_close(env.reward_functions["com_velocity"](), torch.full((N,), math.exp(-5 * 0.25)))


def test_cop_terms_use_the_stage_reference(env):
    env.reset()
    env.sim.forward()
    env.compute_derived()
    ref = 0.5 * (env.seat_point + env.feet_mid[:, :2])
    cop_centring = env.reward_functions["cop_centring"]()
    torch.testing.assert_close(cop_centring, torch.exp(-15 * ((env.cop - ref) ** 2).sum(dim=1)))
    set_state(env, standing_qpos(env))
    assert (env.foot_corner_contact.sum(dim=1) >= 3).all()
    torch.testing.assert_close(
        env.reward_functions["zmp"](), torch.exp(-15 * ((env.cop - env.hull_centroid) ** 2).sum(dim=1))
    )
    assert (env.reward_functions["zmp"]() > 0.9).all(), "standing COP is near the support centroid"


def test_stage_selection_by_rise_fraction_is_chair_independent(env):
    env.reset()
    h_s = 1.3236
    env.h0 = torch.tensor([1.00, 1.00, 1.08, 1.08])
    rho = torch.tensor([0.05, 0.5, 0.05, 0.9])
    q = standing_qpos(env)
    set_state(env, q)
    shift = env.h0 + rho * (h_s - env.h0) - env.head_height
    q[:, 2] += shift
    set_state(env, q)
    torch.testing.assert_close(env.rho, rho, atol=1e-4, rtol=0)
    assert env.stage_mask["rise_low"].tolist() == [1, 0, 1, 0]
    assert env.stage_mask["rising"].tolist() == [1, 1, 1, 0]
    assert env.stage_mask["standing"].tolist() == [0, 0, 0, 1]


def test_rise_frac_off_uses_absolute_heights():
    cfg = task_registry.get_cfgs("g1_sts")[0]
    cfg.apply_ablation("rise_frac_off")
    env = make_env(cfg, n=2)
    q = env.poses.standing_qpos[env.pose_idx].clone()
    set_state(env, q)
    env.h0 = torch.tensor([1.00, 1.10])
    env.compute_derived()
    # Same head height, different seated heads: with absolute thresholds the stage is the same.
    assert env.stage_mask["standing"][0] == env.stage_mask["standing"][1]


def test_ablation_switches():
    cfg = task_registry.get_cfgs("g1_sts")[0]
    cfg.apply_ablation("cop_off")
    assert cfg.rewards.terms.cop_centring.weight == 0 and cfg.rewards.terms.zmp.weight == 0
    cfg = task_registry.get_cfgs("g1_sts")[0]
    cfg.apply_ablation("omega_off")
    assert cfg.rewards.terms.pitch_rate.weight == 0
    assert task_registry.get_cfgs("g1_sts")[0].rewards.terms.pitch_rate.weight == 0.5  # the registered one kept
    cfg = task_registry.get_cfgs("g1_sts")[0]
    cfg.apply_ablation("schedule_off")
    assert cfg.curriculum.schedule is False
    with pytest.raises(ValueError, match="unknown ablation"):
        task_registry.get_cfgs("g1_sts")[0].apply_ablation("nope")


def test_termination_and_time_out():
    cfg = task_registry.get_cfgs("g1_sts")[0]
    cfg.env.episode_length_s = 0.06  # 3 control steps
    env = make_env(cfg, n=2)
    dones = []
    for _ in range(3):
        _, _, done, extras = env.step(torch.zeros(2, 29))
        dones.append(done.clone())
    assert dones[-1].all() and extras["time_outs"].all()
    assert (env.episode_length_buf == 0).all()
    q = env.sim.qpos.clone()
    q[:, 3:7] = qmath.quat_from_euler_xyz(torch.tensor([0.0, 0.8]), torch.zeros(2), torch.zeros(2))
    env.sim.qpos.copy_(q)
    env.sim.forward()
    env.episode_length_buf.zero_()
    env.compute_derived()
    env.check_termination()
    assert env.terminated_buf.tolist() == [False, True]


def test_only_done_envs_are_reset(env):
    env.reset()
    for _ in range(2):
        env.step(torch.zeros(N, 29))
    before = env.sim.qpos.clone()
    mask = torch.tensor([True, False, False, True])
    env.reset_idx(mask)
    assert torch.equal(env.sim.qpos[~mask], before[~mask])
    torch.testing.assert_close(env.sim.qpos[mask], env.poses.seated_qpos[env.pose_idx[mask]])
    assert (env.episode_length_buf[mask] == 0).all() and (env.episode_length_buf[~mask] == 2).all()


def test_assist_force_is_applied_to_the_pelvis(env):
    env.reset()
    env.step(torch.zeros(N, 29))
    torch.testing.assert_close(env.sim.xfrc_applied[:, env.root_body, 2], torch.full((N,), 200.0))
    env.set_evaluation_mode()
    env.step(torch.zeros(N, 29))
    assert (env.sim.xfrc_applied[:, env.root_body, 2] == 0).all()
    torch.testing.assert_close(env.beta_max, torch.full((N,), 0.6))  # the final curriculum level's
    env.evaluation = False
    env.curriculum.unfreeze()
    assert (env.curriculum.f_max == 200.0).all()


def test_assist_ramps_out_once_standing_is_reached(env):
    env.reset()
    assert (env.assist_scale == 1).all()
    seated = env.sim.qpos.clone()
    ramp = env.assist_ramp_steps
    assert ramp == 50  # 1 s at 50 Hz
    set_state(env, standing_qpos(env))  # first standing at episode step 0
    for t in (0, ramp // 2, ramp, ramp + 10):
        env.episode_length_buf.fill_(t)
        env.compute_derived()
        torch.testing.assert_close(env.assist_scale, torch.full((N,), max(1.0 - t / ramp, 0.0)))
    set_state(env, seated)  # sitting back down does not bring the assist back
    assert (env.assist_scale == 0).all() and (env.assist_force == 0).all()
    env.reset_idx(torch.ones(N, dtype=torch.bool))
    assert (env.assist_scale == 1).all()
    torch.testing.assert_close(env.assist_force, env.curriculum.f_max)


def test_the_gate_counts_only_episodes_that_end_unassisted(env, monkeypatch):
    seen = []
    monkeypatch.setattr(env.curriculum, "update", lambda done, certified=None, **_: seen.append(certified.clone()))
    env.assist_scale = torch.tensor([0.0, 0.5, 1.0, 0.0])
    env.update_curriculum()
    assert seen[0].tolist() == [True, False, False, True]


def test_staying_seated_too_long_ends_the_episode_as_a_failure():
    cfg = task_registry.get_cfgs("g1_sts")[0]
    cfg.termination.seated_timeout_s = 0.1  # 5 control steps
    cfg.assist.enabled = False
    env = make_env(cfg, n=2)
    for step in range(1, 6):
        _, _, done, extras = env.step(torch.zeros(2, 29))
        assert done.all() == (step == 5)
    assert env.seated_timeout_buf.all() and not extras["time_outs"].any()
    cfg.termination.seated_timeout_s = None
    env = make_env(cfg, n=2)
    for _ in range(5):
        _, _, done, _ = env.step(torch.zeros(2, 29))
    assert not done.any()


def test_the_evaluator_runs_seated_trials_to_their_end_instead_of_counting_them_as_falls():
    cfg = task_registry.get_cfgs("g1_sts")[0]
    cfg.termination.seated_timeout_s = 0.1
    env = make_env(cfg, n=2)
    env.set_evaluation_mode()
    for _ in range(8):
        _, _, done, _ = env.step(torch.zeros(2, 29))
    assert not done.any() and not env.seated_timeout_buf.any()


def test_survival_is_paid_only_off_the_seat(env):
    env.reset()
    env.sim.forward()
    env.compute_derived()
    k = env.reward_names.index("survival")
    assert (env.reward_gates()[:, k] == 0).all()
    set_state(env, standing_qpos(env))
    assert (env.reward_gates()[:, k] == 1).all()


def test_rise_time_prices_each_step_until_the_standing_stage():
    cfg = task_registry.get_cfgs("g1_sts")[0]
    cfg.rewards.terms.rise_time.weight = -2.0
    env = make_env(cfg, n=2)
    env.reset()
    env.sim.forward()
    env.compute_derived()
    k = env.reward_names.index("rise_time")
    assert (env.reward_gates()[:, k] == 1).all()  # seated
    torch.testing.assert_close(env.reward_functions["rise_time"](), torch.ones(2))
    set_state(env, standing_qpos(env))
    assert (env.reward_gates()[:, k] == 0).all()
    assert env.reward_weights["rise_time"] == -2.0


def test_unitree_gains_are_a_named_variant():
    cfg, _ = task_registry.get_cfgs("g1_sts_unitree")
    assert cfg.control.kp[:6] == [100, 100, 100, 150, 40, 40] and cfg.control.joint_armature is None
    assert task_registry.get_task_class("g1_sts_unitree") is task_registry.get_task_class("g1_sts")


def test_fused_and_torch_support_hull_agree(env):
    env.reset()
    set_state(env, standing_qpos(env))
    fused = env.hull_centroid.clone()
    env.cfg.sim.fused_support_hull = False
    try:
        env.compute_derived()
        torch.testing.assert_close(env.hull_centroid, fused, atol=1e-5, rtol=0)
    finally:
        env.cfg.sim.fused_support_hull = True


def test_pd_targets_stop_the_margin_inside_each_joint_range(env):
    env.reset()
    m = env.cfg.control.target_limit_margin
    assert m > 0
    env.pre_physics_step(torch.full((N, 29), 1.0))
    env.pre_physics_step(torch.full((N, 29), -1.0))
    assert (env.targets >= env.q_low + m - 1e-6).all() and (env.targets <= env.q_high - m + 1e-6).all()
    env.sim.qpos[:, env.qpos_idx] = env.q_high  # a joint already on its limit is driven back inside
    env.pre_physics_step(torch.zeros(N, 29))
    torch.testing.assert_close(env.targets, (env.q_high - m).expand(N, -1))
    torch.testing.assert_close(env.sim.ctrl, env.targets)


def test_a_target_margin_wider_than_a_joint_range_is_an_error():
    cfg = task_registry.get_cfgs("g1_sts")[0]
    cfg.control.target_limit_margin = 1.0
    with pytest.raises(ValueError, match="target_limit_margin must be in"):
        make_env(cfg, n=1)


def test_episodes_below_the_final_level_are_short_and_at_it_the_papers_length():
    cfg = task_registry.get_cfgs("g1_sts")[0]
    cfg.env.episode_length_s = 0.1  # 5 control steps at the final level
    cfg.curriculum.episode_length_below_top_s = 0.04  # 2 below it
    env = make_env(cfg, n=2)
    top = env.curriculum.top_level
    env.curriculum.level.copy_(torch.tensor([0, top]))
    env.reset_idx(torch.ones(2, dtype=torch.bool))
    assert env.episode_limit.tolist() == [2, 5]
    ends = [env.step(torch.zeros(2, 29))[2].clone() for _ in range(2)]
    assert ends[-1].tolist()[0] and not ends[-1].tolist()[1]
    env.set_evaluation_mode()  # the evaluator's trials all run the protocol's length
    assert (env.episode_limit == env.max_episode_length).all()
    env.reset_idx(torch.ones(2, dtype=torch.bool))
    assert (env.episode_limit == env.max_episode_length).all()


def test_randomised_episode_progress_stays_inside_each_episode_and_moves_no_level():
    cfg = task_registry.get_cfgs("g1_sts")[0]
    cfg.env.episode_length_s = 0.2  # 10 control steps at the final level
    cfg.curriculum.episode_length_below_top_s = 0.1  # 5 below it
    cfg.termination.seated_timeout_s = 0.08  # 4 steps
    cfg.assist.enabled = False
    env = make_env(cfg, n=8)
    env.curriculum.level.fill_(3)
    env.reset_idx(torch.ones(8, dtype=torch.bool))
    env.randomise_episode_progress()
    assert (env.episode_length_buf >= 0).all() and (env.episode_length_buf < 4).all()
    for _ in range(4):  # every shortened episode ends (seated time-out): no level moves
        env.step(torch.zeros(8, 29))
    assert (env.curriculum.level == 3).all() and not env.curriculum_holdout.any()
    for _ in range(4):  # the next, whole episodes do count: seated out, one level down
        env.step(torch.zeros(8, 29))
    assert (env.curriculum.level == 2).all()


@pytest.mark.parametrize("end_on_pass", [True, False])
def test_a_climbing_episode_ends_as_a_time_out_once_the_gate_holds(end_on_pass):
    cfg = task_registry.get_cfgs("g1_sts")[0]
    cfg.curriculum.end_climbing_episode_on_pass = end_on_pass
    cfg.curriculum.final_condition_share = 0.0
    env = make_env(cfg, n=3)
    cur, top = env.curriculum, env.curriculum.top_level
    cur.level.copy_(torch.tensor([2, top, 2]))
    env.reset_idx(torch.ones(3, dtype=torch.bool))
    set_state(env, standing_qpos(env))
    env.assist_scale = torch.tensor([0.0, 0.0, 0.5])  # env 2 still has assist acting: not a certified pass
    for _ in range(cur.final_steps):
        cur.record_head_height(env.head_height)
    env.episode_length_buf.fill_(100)
    env.check_termination()
    assert not env.terminated_buf.any()
    assert env.time_out_buf.tolist() == [end_on_pass, False, False]  # the final level runs its whole episode
    env.update_curriculum()
    assert cur.level.tolist() == [3 if end_on_pass else 2, top, 2]


def test_a_probe_of_the_final_condition_runs_its_whole_episode_without_assist():
    cfg = task_registry.get_cfgs("g1_sts")[0]
    cfg.curriculum.final_condition_share = 1.0
    env = make_env(cfg, n=2)
    cur = env.curriculum
    cur.level.fill_(3)
    cur.passed_once.copy_(torch.tensor([True, False]))  # only an env that has passed the gate probes
    done = torch.ones(2, dtype=torch.bool)
    cur.begin_episodes(done)
    env.reset_idx(done)
    assert cur.probe.tolist() == [True, False]
    assert env.episode_limit.tolist() == [env.max_episode_length, env.climbing_episode_steps]
    env.step(torch.zeros(2, 29))
    force = env.sim.xfrc_applied[:, env.root_body, 2]
    assert float(force[0]) == 0.0 and float(force[1]) == pytest.approx(float(cur.f_of_level[3]))
    torch.testing.assert_close(env.beta_max, torch.stack((cur.beta_of_level[cur.top_level], cur.beta_of_level[3])))
