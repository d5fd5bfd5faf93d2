"""g1_sts's rewards pinned: the per-term sums of a short fixed CPU trajectory, as the code gave them before the
reward terms became one spec each (RewardTerm). A change to any weight, stage, coefficient or term function, or
to the return scaler, moves these numbers. They were taken before g1_sts doubled the waist pitch's action scale
and turned `pelvis_pitch` and `action_excess` on, and before `pose` went from 2 to 4: the test sets those back, so
it still pins every other term (`action_excess` has its own test)."""

from __future__ import annotations

import pytest
import torch

import sts_gym.envs  # noqa: F401
from sts_gym.utils.cli import get_args
from sts_gym.utils.task_registry import task_registry

# 2 envs x 20 steps, seed 3, actions 0.5 * randn (torch generator seed 0); env 1 starts from its standing
# reference. Summed over envs and steps, in float64; the reward scaler (normalize = True) is on.
PINNED_TERMS = {
    "ankle_flat": 26.344677418470383,
    "anti_brace": 0.0,
    "com_velocity": 19.824774384498596,
    "cop_centring": 22.212640464305878,
    "foot_contact": 37.18629336357117,
    "head_height_rise": 13.031605780124664,
    "head_height_stand": 119.30018281936646,
    "pitch_damp": 14.958483897149563,
    "pitch_rate": 0.33727130672195926,
    "pose": 33.1157488822937,
    "progress": 0.18943548202514648,
    "roll": 39.84577441215515,
    "smoothness": -38.63808989524841,
    "spin": 39.038923382759094,
    "survival": 20.0,
    "symmetry": 31.376311004161835,
    "torso_pitch": 78.44075298309326,
    "waist_yaw": 39.99804210662842,
    "zmp": 79.00195121765137,
}
PINNED_REWARD = [3.5636284798383713, 11.925633981823921]  # per env, after the scaler
PINNED_SCALER_VAR = 13832.669392151669
PINNED_QPOS_ABS_SUM = 19.64828757257783
TOL = dict(rel=1e-6, abs=1e-6)


def test_g1_sts_reward_sums_are_pinned():
    cfg, _ = task_registry.get_cfgs("g1_sts")
    cfg.control.action_scale_by_joint = {}
    cfg.rewards.terms.pelvis_pitch.weight = 0.0
    cfg.rewards.terms.action_excess.weight = 0.0
    cfg.rewards.terms.pose.weight = 2.0
    args = get_args(["--num_envs", "2", "--device", "cpu", "--seed", "3"])
    env, _ = task_registry.make_env("g1_sts", args=args, env_cfg=cfg)
    q = env.sim.qpos.clone()
    q[1] = env.poses.standing_qpos[env.pose_idx[1]]
    env.sim.qpos.copy_(q)
    env.sim.qvel.zero_()
    env.sim.ctrl.copy_(q[:, env.qpos_idx])
    env.sim.forward()
    env.compute_derived(contacts=False)
    env.com_prev.copy_(env.com)
    env.head_prev.copy_(env.head_height)
    g = torch.Generator().manual_seed(0)
    sums = torch.zeros(len(env.reward_names), dtype=torch.float64)
    rew = torch.zeros(2, dtype=torch.float64)
    dones = 0
    for _ in range(20):
        _, r, d, _ = env.step(0.5 * torch.randn(2, 29, generator=g))
        sums += env.reward_terms.double().sum(0)
        rew += r.double()
        dones += int(d.sum())
    assert dict(zip(env.reward_names, sums.tolist())) == pytest.approx(PINNED_TERMS, **TOL)
    assert rew.tolist() == pytest.approx(PINNED_REWARD, **TOL)
    assert dones == 0
    assert float(env.reward_scaler.var) == pytest.approx(PINNED_SCALER_VAR, **TOL)
    assert float(env.sim.qpos.double().abs().sum()) == pytest.approx(PINNED_QPOS_ABS_SUM, **TOL)
