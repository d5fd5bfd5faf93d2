"""A world that goes NaN/inf: training resets it and goes on (finite rewards and observations, a logged count,
no host sync); evaluate.py and play.py stop with an error naming the world and the step. The same on both simulator
backends: MuJoCo C's own auto-reset, which would hide a blown-up world from the env, is off."""

from __future__ import annotations

import math
from types import SimpleNamespace

import pytest
import torch
from sync_guard import forbid_host_sync

import sts_gym.tasks  # noqa: F401
from sts_gym.envs.base.rewards import RunningReturnScaler
from sts_gym.envs.base.rollout_checks import NonFiniteStateError, NonFiniteWatch
from sts_gym.scripts import play as play_script
from sts_gym.scripts.evaluate import main as evaluate_main
from sts_gym.tasks.g1_sts.g1_sts import G1Sts
from sts_gym.utils.cli import get_args
from sts_gym.utils.policy_io import shipped_checkpoint
from sts_gym.utils.runner import StsRunner
from sts_gym.utils.task_registry import task_registry

N = 4
NAN_WORLD = 1


BACKENDS = ("warp", "mujoco")


def make_env(n: int = N, backend: str = "warp"):
    """g1_sts with its reward scaler on, publishing its logs every step."""
    cfg, _ = task_registry.get_cfgs("g1_sts")
    cfg.env.log_interval = 1
    cfg.sim.backend = backend
    assert cfg.rewards.normalize
    env, _ = task_registry.make_env("g1_sts", args=get_args(["--num_envs", str(n), "--device", "cpu"]), env_cfg=cfg)
    return env


@pytest.fixture(scope="module", params=BACKENDS)
def env(request):
    return make_env(backend=request.param)


@pytest.fixture(scope="module")
def warp_env():
    return make_env()


def nan_actions(world: int = NAN_WORLD, n: int = N) -> torch.Tensor:
    actions = torch.zeros(n, 29)
    actions[world, 5] = math.nan
    return actions


def assert_only_world_was_reset(env, world: int, steps_before: int, step_out) -> None:
    obs, rew, done, extras = step_out
    others = torch.arange(env.num_envs) != world
    assert done[world] and env.terminated_buf[world] and not extras["time_outs"][world]
    assert env.episode_length_buf[world] == 0 and (env.episode_length_buf[others] == steps_before + 1).all()
    torch.testing.assert_close(env.sim.qpos[world], env.poses.seated_qpos[env.pose_idx[world]])
    assert torch.isfinite(rew).all() and rew[world] == 0.0
    assert torch.isfinite(obs["policy"]).all() and torch.isfinite(obs["critic"]).all()
    assert torch.isfinite(env.sim.qpos).all() and torch.isfinite(env.sim.qvel).all()
    assert float(extras["log"]["Diagnostics/nonfinite_resets"]) == 1.0
    assert all(bool(torch.isfinite(v).all()) for v in extras["log"].values())
    assert torch.isfinite(env.reward_scaler.var) and torch.isfinite(env.reward_scaler.ret).all()


def test_a_nan_action_terminates_and_resets_only_that_world(env):
    env.reset()
    for _ in range(2):
        env.step(torch.zeros(N, 29))
    assert_only_world_was_reset(env, NAN_WORLD, 2, env.step(nan_actions()))
    _, rew, _, extras = env.step(torch.zeros(N, 29))
    assert float(extras["log"]["Diagnostics/nonfinite_resets"]) == 0.0 and torch.isfinite(rew).all()


@pytest.mark.parametrize("field, value", [("qpos", math.nan), ("qvel", math.inf), ("qvel", -math.inf), ("qvel", 1e12)])
def test_a_non_finite_joint_state_terminates_and_resets_only_that_world(env, field, value):
    """A NaN/inf joint state, or speeds that blow the world up (MuJoCo C's auto-reset caught those unseen)."""
    env.reset()
    env.step(torch.zeros(N, 29))
    getattr(env.sim, field)[2, 10] = value
    assert_only_world_was_reset(env, 2, 1, env.step(torch.zeros(N, 29)))
    _, rew, done, _ = env.step(torch.zeros(N, 29))  # the reset world steps on like the others
    assert not done.any() and torch.isfinite(rew).all() and torch.isfinite(env.sim.qvel).all()


def test_the_step_of_a_nan_world_does_not_sync_with_the_host(warp_env):
    env = warp_env
    env.reset()
    env.step(torch.zeros(N, 29))
    interval = env.cfg.sim.overflow_check_interval
    env.cfg.sim.overflow_check_interval = 0  # its periodic sync is meant to be one
    try:
        with forbid_host_sync():
            for _ in range(3):
                env.step(nan_actions())
    finally:
        env.cfg.sim.overflow_check_interval = interval
    assert torch.isfinite(env.rew_buf).all()


def test_the_return_scaler_leaves_non_finite_returns_out():
    with_bad, without = RunningReturnScaler(4, "cpu", 0.99, 10.0), RunningReturnScaler(3, "cpu", 0.99, 10.0)
    good = torch.tensor([True, False, True, True])
    done = torch.zeros(4, dtype=torch.bool)
    for rew in ([1.0, math.nan, 2.0, 3.0], [0.5, math.inf, -1.0, 2.0], [1.0, -math.inf, 0.0, 4.0]):
        rew = torch.tensor(rew)
        out = with_bad(rew, done)
        torch.testing.assert_close(out[good], without(rew[good], done[good]))
    assert with_bad.state_dict() == pytest.approx(without.state_dict())
    assert with_bad.ret[1] == 0.0 and torch.isfinite(with_bad.ret).all()


def test_the_watch_names_the_world_that_went_non_finite_first():
    fake = SimpleNamespace(num_envs=5, device="cpu", nonfinite_buf=torch.zeros(5, dtype=torch.bool))
    watch = NonFiniteWatch(fake)
    watch.record(fake)
    watch.check()  # nothing yet
    for bad in ([3], [1, 3], [4]):
        fake.nonfinite_buf = torch.zeros(5, dtype=torch.bool)
        fake.nonfinite_buf[bad] = True
        watch.record(fake)
    with pytest.raises(NonFiniteStateError, match=r"^world 3 \(env index\) .* at control step 1 .*; 2 other worlds"):
        watch.check()


def _policy_with_a_nan_at(step: int, world: int):
    """A stand-in for the runner's inference policy: zeros, and one NaN action at `step` in `world`."""
    calls = 0

    def policy(obs):
        nonlocal calls
        actions = torch.zeros(obs["policy"].shape[0], 29)
        if calls == step:
            actions[world, 0] = math.nan
        calls += 1
        return actions

    return policy


@pytest.fixture
def nan_policy(monkeypatch):
    if not shipped_checkpoint("g1_sts").is_file():
        pytest.skip("no shipped policy to load")
    monkeypatch.setattr(StsRunner, "get_inference_policy", lambda self, device=None: _policy_with_a_nan_at(3, 1))


@pytest.fixture
def blow_up(monkeypatch):
    """The shipped policy, and world 1's joint speeds set to NaN just before the physics of control step 3 (as a
    simulation that diverges there would leave them)."""
    if not shipped_checkpoint("g1_sts").is_file():
        pytest.skip("no shipped policy to load")
    original = G1Sts.apply_external_forces
    calls = {}

    def blow_up_at_step_3(self):
        original(self)
        calls[id(self)] = calls.get(id(self), -1) + 1
        if calls[id(self)] == 3:
            self.sim.qvel[1, 0] = math.nan

    monkeypatch.setattr(G1Sts, "apply_external_forces", blow_up_at_step_3)


def _evaluate_stops_at_world_1_step_3(tmp_path, capsys, *flags: str) -> None:
    """evaluate.py on 2 trials of 20 steps: one `error:` line naming world 1 at control step 3, exit 2, no table."""
    with pytest.raises(SystemExit) as e:
        evaluate_main(
            [
                "--device",
                "cpu",
                "--lanes",
                "2",
                "--resets",
                "1",
                "--steps",
                "20",
                *flags,
                "--logdir",
                str(tmp_path),
                "--out",
                str(tmp_path / "eval"),
            ]
        )
    assert e.value.code == 2
    assert (
        capsys.readouterr()
        .err.strip()
        .splitlines()[-1]
        .startswith("error: world 1 (env index) went non-finite (a NaN/inf action or joint state) at control step 3")
    )
    assert not (tmp_path / "eval").exists()


def test_evaluate_stops_naming_the_world_and_step_and_writes_no_table(nan_policy, tmp_path, capsys):
    _evaluate_stops_at_world_1_step_3(tmp_path, capsys)


def test_play_stops_naming_the_world_and_step(nan_policy, tmp_path):
    args = play_script.parse_args(
        [
            "--task=g1_sts",
            "--device",
            "cpu",
            "--num_envs",
            "2",
            "--seconds",
            "0.2",
            "--no-video",
            "--out",
            str(tmp_path),
        ]
    )
    with pytest.raises(NonFiniteStateError, match=r"^world 1 \(env index\) .* at control step 3 "):
        play_script.play(args)


@pytest.mark.parametrize("backend", BACKENDS)
def test_evaluate_stops_at_a_world_whose_simulation_blew_up(blow_up, backend, tmp_path, capsys):
    """MuJoCo C's auto-reset used to put the world back at its default standing pose: a success at 0.1 s."""
    _evaluate_stops_at_world_1_step_3(tmp_path, capsys, "--backend", backend)


@pytest.mark.parametrize("backend", BACKENDS)
def test_play_stops_at_a_world_whose_simulation_blew_up(blow_up, backend, tmp_path):
    args = play_script.parse_args(
        [
            "--task=g1_sts",
            "--device",
            "cpu",
            "--num_envs",
            "2",
            "--seconds",
            "0.2",
            "--no-video",
            "--out",
            str(tmp_path),
            "--set",
            f"sim.backend='{backend}'",
        ]
    )
    with pytest.raises(NonFiniteStateError, match=r"^world 1 \(env index\) .* at control step 3 "):
        play_script.play(args)
