"""Tests for sts_gym.utils.distributions: the clipped Gaussian's deterministic action E[clip(a)], its export, and
how a runner gives it the env's action clip."""

from __future__ import annotations

import pytest
import torch
from rsl_rl.modules.distribution import GaussianDistribution
from test_utils import DummyEnv, EnvCfg, TrainCfg

from sts_gym.utils.distributions import ClippedGaussianDistribution, bind_action_clip, expected_clipped_gaussian
from sts_gym.utils.task_registry import TaskRegistry


def _monte_carlo(mean: torch.Tensor, std: torch.Tensor, clip: float, n: int = 400_000) -> torch.Tensor:
    g = torch.Generator().manual_seed(0)
    z = torch.randn((n,) + mean.shape, generator=g, dtype=torch.float64)
    return (mean + std * z).clamp(-clip, clip).mean(0)


@pytest.mark.parametrize("clip", [1.0, 2.5])
def test_expected_clipped_gaussian_is_the_mean_of_the_clipped_samples(clip):
    mean = torch.linspace(-3.0 * clip, 3.0 * clip, 25, dtype=torch.float64)
    std = torch.full_like(mean, 0.5 * clip)
    # Monte Carlo's standard error is under std / sqrt(n) = 0.0008 clip.
    assert torch.allclose(expected_clipped_gaussian(mean, std, clip), _monte_carlo(mean, std, clip), atol=4e-3 * clip)


def test_expected_clipped_gaussian_limits_and_symmetry():
    mean = torch.tensor([-2.0, -1.0, -0.3, 0.0, 0.3, 1.0, 2.0])
    # No spread: clip(mean).
    assert torch.allclose(expected_clipped_gaussian(mean, torch.tensor(1e-9), 1.0), mean.clamp(-1.0, 1.0))
    # Small spread far inside the clip: the mean itself.
    inside = expected_clipped_gaussian(torch.tensor([0.1]), torch.tensor([0.05]), 1.0)
    assert torch.allclose(inside, torch.tensor([0.1]))
    # Odd in the mean, and always inside the clip.
    std = torch.full_like(mean, 0.7)
    e = expected_clipped_gaussian(mean, std, 1.0)
    assert torch.allclose(e, -expected_clipped_gaussian(-mean, std, 1.0), atol=1e-6)
    assert (e.abs() < 1.0).all()
    # A mean on the clip with std 0.5 applies 1 - 0.5 * E[max(z, 0)] = 1 - 0.5 / sqrt(2 pi) on average (the lower
    # clip, 4 std away, adds under 1e-5).
    on_clip = expected_clipped_gaussian(torch.tensor([1.0]), torch.tensor([0.5]), 1.0)
    assert on_clip.item() == pytest.approx(1.0 - 0.5 * 0.3989422804014327, abs=1e-5)


def test_clipped_gaussian_samples_like_rsl_rls_gaussian_and_plays_the_expected_clipped_action():
    torch.manual_seed(3)
    plain = GaussianDistribution(4, init_std=0.5)
    clipped = ClippedGaussianDistribution(4, clip=1.0, init_std=0.5)
    clipped.load_state_dict(plain.state_dict())  # a checkpoint of either loads into the other
    mean = torch.tensor([[0.0, 0.5, 1.0, -3.0]])
    plain.update(mean)
    clipped.update(mean)
    a = plain.sample()
    assert torch.allclose(clipped.log_prob(a), plain.log_prob(a))
    assert torch.allclose(clipped.entropy, plain.entropy)
    det = clipped.deterministic_output(mean)
    assert torch.allclose(plain.deterministic_output(mean), mean)
    assert torch.allclose(det, expected_clipped_gaussian(mean, torch.full_like(mean, 0.5), 1.0))
    assert det[0, 0] == 0.0 and det[0, 2] < 0.81 and det[0, 3] > -1.0


def test_clipped_gaussian_follows_its_learned_std_and_its_export_matches(tmp_path):
    dist = ClippedGaussianDistribution(3, clip=1.0, init_std=0.8, std_type="log")
    with torch.no_grad():
        dist.log_std_param.copy_(torch.log(torch.tensor([0.1, 0.5, 2.0])))
    x = torch.tensor([[1.0, 1.0, 1.0], [0.2, -0.9, 4.0]])
    expected = expected_clipped_gaussian(x, torch.tensor([0.1, 0.5, 2.0]), 1.0)
    assert torch.allclose(dist.deterministic_output(x), expected)
    module = dist.as_deterministic_output_module()
    assert torch.allclose(module(x), expected)
    scripted = torch.jit.script(module)
    scripted.save(str(tmp_path / "out.pt"))
    assert torch.allclose(torch.jit.load(str(tmp_path / "out.pt"))(x), expected)
    with pytest.raises(ValueError, match="clip must be > 0"):
        ClippedGaussianDistribution(3, clip=0.0)


def _cfg(distribution: dict | None) -> dict:
    return {"actor": {"class_name": "MLPModel", **({"distribution_cfg": distribution} if distribution else {})}}


def test_bind_action_clip_gives_the_env_clip_to_the_clipped_gaussian_only():
    cfg = _cfg({"class_name": "sts_gym.utils.distributions:ClippedGaussianDistribution", "init_std": 0.8})
    bind_action_clip(cfg, 2.0)
    assert cfg["actor"]["distribution_cfg"]["clip"] == 2.0
    bind_action_clip(cfg, 2.0)  # the same clip again is fine
    plain = _cfg({"class_name": "GaussianDistribution", "init_std": 0.8})
    bind_action_clip(plain, 2.0)
    assert "clip" not in plain["actor"]["distribution_cfg"]
    bind_action_clip(_cfg(None), 2.0)  # no distribution: nothing to do
    with pytest.raises(ValueError, match="control.clip_actions = 1.0"):
        bind_action_clip(cfg, 1.0)


def test_a_runner_plays_the_expected_clipped_action_at_the_envs_clip(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)

    class ClippedEnvCfg(EnvCfg):
        class control:
            clip_actions = 0.5

    class ClippedTrainCfg(TrainCfg):
        class actor(TrainCfg.actor):
            class distribution_cfg:
                class_name = "sts_gym.utils.distributions:ClippedGaussianDistribution"
                init_std = 0.3

    registry = TaskRegistry()
    registry.register("dummy", DummyEnv, ClippedEnvCfg(), ClippedTrainCfg())
    env_cfg, train_cfg = registry.get_cfgs("dummy")
    env = registry.build_env("dummy", env_cfg, "cpu")
    runner = registry.build_runner(env, train_cfg)
    policy = runner.get_inference_policy("cpu")
    assert isinstance(policy.distribution, ClippedGaussianDistribution) and policy.distribution.clip == 0.5
    obs = env.get_observations()
    raw = policy.mlp(policy.get_latent(obs))
    assert torch.allclose(policy(obs), expected_clipped_gaussian(raw, torch.full_like(raw, 0.3), 0.5), atol=1e-6)
    assert (policy(obs).abs() < 0.5).all()
    jit = policy.as_jit()
    assert torch.allclose(jit(torch.cat([obs[g] for g in policy.obs_groups], dim=-1)), policy(obs), atol=1e-6)
