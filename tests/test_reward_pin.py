"""g1_sts's rewards pinned: the per-term sums of a short fixed CPU trajectory, as the code gave them before the
reward terms became one spec each (RewardTerm). A change to any weight, stage, coefficient or term function, or
to the return scaler, moves these numbers. They were taken before g1_sts raised its action scales by joint and
turned `pelvis_pitch` and `action_excess` on, before `pose` went from 2 to 4, and at the paper's 2 ms x 10
physics step: the test sets those back, so it still pins every other term (`action_excess` has its own test).
The physics is part of the trajectory: these are the sums on the G1 model that collides with itself, with the
armature's constants recomputed."""

from __future__ import annotations

import pytest
import torch

import sts_gym.tasks  # noqa: F401
from sts_gym.utils.cli import get_args
from sts_gym.utils.task_registry import task_registry

# 2 envs x 20 steps, seed 3, actions 0.5 * randn (torch generator seed 0); env 1 starts from its standing
# reference. Summed over envs and steps, in float64; the reward scaler (normalize = True) is on.
PINNED_TERMS = {
    "ankle_flat": 26.281928718090057,
    "anti_brace": 0.0,
    "com_velocity": 19.83163994550705,
    "cop_centring": 21.27419126033783,
    "foot_contact": 37.0796902179718,
    "head_height_rise": 13.002197802066803,
    "head_height_stand": 119.30040693283081,
    "pitch_damp": 14.720126383006573,
    "pitch_rate": 0.31850642203335156,
    "pose": 33.05694353580475,
    "progress": 0.0367283821105957,
    "roll": 39.844685554504395,
    "smoothness": -38.63687315583229,
    "spin": 39.04783171415329,
    "survival": 20.0,
    "symmetry": 31.377647042274475,
    "torso_pitch": 78.27043795585632,
    "waist_yaw": 39.99808830022812,
    "zmp": 78.80991291999817,
}
PINNED_REWARD = [3.5425682440400124, 11.914457768201828]  # per env, after the scaler
PINNED_SCALER_VAR = 13821.273240268087
PINNED_QPOS_ABS_SUM = 19.64981701958459
TOL = dict(rel=1e-6, abs=1e-6)


def test_g1_sts_reward_sums_are_pinned():
    cfg, _ = task_registry.get_cfgs("g1_sts")
    cfg.control.action_scale_by_joint = {}
    cfg.rewards.terms.pelvis_pitch.weight = 0.0
    cfg.rewards.terms.action_excess.weight = 0.0
    cfg.rewards.terms.pose.weight = 2.0
    cfg.sim.dt, cfg.sim.substeps = 0.002, 10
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
