"""The g1_stand env on Warp's CPU device: stepping, resets at standing references, pushes, the push curriculum,
the actuation holding a standing reference without assist, and a 2-iteration training run."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

import sts_gym.envs  # noqa: F401
from sts_gym.envs.g1.g1_stand import PushCurriculum
from sts_gym.scripts import train as train_script
from sts_gym.utils.cli import get_args
from sts_gym.utils.run_folders import get_load_path
from sts_gym.utils.task_registry import task_registry

N = 4


def make_env(n: int = N, **push):
    cfg, _ = task_registry.get_cfgs("g1_stand")
    for key, value in push.items():
        setattr(cfg.push, key, value)
    env, _ = task_registry.make_env("g1_stand", args=get_args(["--num_envs", str(n), "--device", "cpu"]),
                                    env_cfg=cfg)
    return env


@pytest.fixture(scope="module")
def env():
    return make_env()


def test_steps_with_finite_observations_and_rewards(env):
    env.reset()
    env.cfg.env.log_interval = 1
    for _ in range(3):
        obs, rew, done, extras = env.step(torch.zeros(N, env.num_actions))
    assert obs["policy"].shape == (N, 96) and obs["critic"].shape[1] > 96  # beta_max is fixed: not observed
    assert torch.isfinite(obs["policy"]).all() and torch.isfinite(obs["critic"]).all() and torch.isfinite(rew).all()
    assert {"Curriculum/push_force_p50", "Curriculum/survived_push_mean"} <= set(extras["log"])
    assert {f"Episode/rew_{k}" for k in env.reward_names} <= set(extras["log"])
    torch.testing.assert_close(env.beta_max, torch.full((N,), 0.6))
    env.cfg.env.log_interval = 24


def test_resets_start_at_standing_references(env):
    env.reset()
    ref = env.poses.standing_qpos[env.pose_idx]
    base = torch.ones(ref.shape[1], dtype=torch.bool)
    base[env.qpos_idx] = False
    torch.testing.assert_close(env.sim.qpos[:, base], ref[:, base])  # the floating base exactly
    assert (env.dof_pos - ref[:, env.qpos_idx]).abs().max() <= env.cfg.init.joint_noise + 1e-6
    torch.testing.assert_close(env.q_ref, ref[:, env.qpos_idx])
    assert (env.head_height - env.head_ref).abs().max() < 0.05
    seat = env.mj_model.geom(env.cfg.asset.seat_geom).id
    assert env.mj_model.geom_contype[seat] == 0 and env.mj_model.geom_conaffinity[seat] == 0


def test_a_push_acts_on_the_pelvis_with_its_levels_force_for_its_duration(env):
    env.reset()
    env.push_curriculum.level.fill_(5)
    env.push_countdown.fill_(0)  # due now
    actions = torch.zeros(N, env.num_actions)
    env.step(actions)
    force = env.sim.xfrc_applied[:, env.root_body]
    torch.testing.assert_close(torch.linalg.vector_norm(force[:, :2], dim=1), torch.full((N,), 100.0))
    assert (force[:, 2:] == 0).all()
    others = torch.ones(env.mj_model.nbody, dtype=torch.bool)
    others[env.root_body] = False
    assert (env.sim.xfrc_applied[:, others] == 0).all()
    for _ in range(env.push_duration - 1):
        env.step(actions)
        assert env.push_acting.all()
    env.step(actions)
    assert not env.push_acting.any()
    assert (env.push_countdown > 0).all()  # the next push is drawn, not due yet
    torch.testing.assert_close(env.episode_max_push, torch.full((N,), 100.0))


def test_the_curriculum_moves_up_after_a_survived_episode_and_down_after_a_fall(env):
    cur = PushCurriculum(3, "cpu", force_step=20.0, num_levels=3)
    cur.update(torch.tensor([True, True, False]), torch.tensor([False, False, True]))
    assert cur.level.tolist() == [1, 1, 0]  # level 0 is the floor
    cur.update(torch.tensor([True, False, False]), torch.tensor([False, True, False]))
    assert cur.level.tolist() == [2, 0, 0]
    cur.update(torch.tensor([True, False, False]), torch.tensor([False, False, False]))
    assert cur.level.tolist() == [2, 0, 0] and cur.force.tolist() == [40.0, 0.0, 0.0]  # the top is the ceiling

    env.reset()  # in the env: a time-out is one up, a fall one down
    env.push_curriculum.level.fill_(3)
    env.episode_length_buf.fill_(env.max_episode_length - 1)
    fallen = env.sim.qpos.clone()
    fallen[0, 3:7] = torch.tensor([0.7071, 0.7071, 0.0, 0.0])  # world 0 lies on its side, in the air
    env.sim.qpos.copy_(fallen)
    env.step(torch.zeros(N, env.num_actions))
    assert env.push_curriculum.level.tolist() == [2, 4, 4, 4]
    assert (env.episode_length_buf == 0).all()


def test_the_servos_hold_standing_references_up_without_pushes_or_assist():
    """The actuation check: position servos aimed at a standing reference (the paper's kp 200 and damping, the
    G1's torque limits, no policy, no assist, no pushes) bear the robot's weight without sagging.

    Passive, the hold is only marginally stable: of these 16 references, 2 tip over between 1.8 and 2 s (5 by
    2.4 s, on Warp and MuJoCo C alike; with kp 400 none do), so standing longer is the policy's balance to learn.
    """
    cfg, _ = task_registry.get_cfgs("g1_stand")
    cfg.push.enabled, cfg.init.joint_noise = False, 0.0
    env, _ = task_registry.make_env("g1_stand", args=get_args(["--num_envs", "16", "--device", "cpu"]), env_cfg=cfg)
    torch.manual_seed(0)
    env.reset()
    up = torch.ones(16, dtype=torch.bool)
    for step in range(int(2.0 / env.dt)):
        env.sim.ctrl.copy_(env.q_ref)  # the servos aim at the reference: what a PD hold of it is
        env.sim.step()
        env.post_physics_step()
        up &= ~env.terminated_buf
        if step + 1 == int(0.5 / env.dt):  # no joint sags under the load (later, the tipping ones lean)
            assert (env.head_height - env.head_ref).abs().max() < 0.02
        if step + 1 == int(1.5 / env.dt):
            assert up.all(), "the PD servos let the robot fall within 1.5 s at a standing reference"
    assert int(up.sum()) >= 12
    assert (env.sim.xfrc_applied == 0).all()


def test_train_two_iterations_on_the_cpu_writes_a_checkpoint(tmp_path):
    args = train_script.parse_args(["--task=g1_stand", "--device", "cpu", "--num_envs", "4", "--max_iterations", "2",
                                    "--headless", "--logdir", str(tmp_path)])
    train_script.train(args)
    ckpt = Path(get_load_path(str(tmp_path / "g1_stand")))
    assert ckpt.is_file()
    state = torch.load(ckpt, weights_only=False)
    assert len(state["infos"]["env_state"]["push_curriculum"]["level"]) == 4
