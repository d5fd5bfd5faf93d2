"""rsl-rl's symmetry augmentation for g1_sts (sts_gym/tasks/g1_sts/symmetry.py): mirroring twice is the
identity, a mirrored state gives the mirrored observation, the model checks catch a wrong description, and a PPO
update with augmentation and mirror loss runs. MuJoCo C on the CPU, 2 worlds."""

from __future__ import annotations

import copy
import math
import types

import pytest
import torch
from tensordict import TensorDict

import sts_gym.tasks  # noqa: F401
from sts_gym.envs.base.symmetry import (
    HUMANOID_MIRROR_RULES,
    MirrorRuleError,
    ObservationMirror,
    joint_mirror,
    site_mirror,
)
from sts_gym.robots.robot import MirrorPair
from sts_gym.sim.mujoco_c import MujocoCSim
from sts_gym.tasks.g1_sts.symmetry import G1_STS_MIRROR_RULES, mirror_g1_sts
from sts_gym.utils import math as qmath
from sts_gym.utils.cli import get_args
from sts_gym.utils.task_registry import task_registry

N = 2
ALGORITHM_SYMMETRY = {
    "use_data_augmentation": True,
    "use_mirror_loss": True,
    "mirror_loss_coeff": 0.1,
    "data_augmentation_func": "sts_gym.tasks.g1_sts.symmetry:mirror_g1_sts",
}


def make_env(n: int = N):
    cfg = task_registry.get_cfgs("g1_sts")[0]
    cfg.sim.backend = "mujoco"
    cfg.sim.fused_support_hull = False  # the torch reference (the same results, test_cop_warp.py): no kernel build
    env, _ = task_registry.make_env("g1_sts", args=get_args(["--num_envs", str(n), "--device", "cpu"]), env_cfg=cfg)
    return env


@pytest.fixture(scope="module")
def env():
    return make_env()


# ---------------------------------------------------------------------------------------------- a reference mirror
def name_mirror(names: list[str]) -> tuple[list[int], list[float]]:
    """The mirror of the G1's joints by their names alone (independent of the module's model-checked table):
    left_X <-> right_X, roll and yaw joints negate, pitch, knee and elbow joints keep; so the unpaired waist yaw
    and roll negate and its pitch keeps."""
    index, sign = [], []
    for n in names:
        twin = n.replace("left_", "right_") if n.startswith("left_") else n.replace("right_", "left_")
        index.append(names.index(twin))
        sign.append(-1.0 if ("roll" in n or "yaw" in n) else 1.0)
    return index, sign


def mirror_state(env, qpos: torch.Tensor, qvel: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The mirror image (y -> -y) of one free-base state: base y, quaternion (w, x, y, z) -> (w, -x, y, -z), world
    linear velocity's y, body angular velocity's x and z, and the joints by `name_mirror`."""
    index, sign = name_mirror(env.joint_names)
    q, v = qpos.clone(), qvel.clone()
    q[1], q[4], q[6] = -qpos[1], -qpos[4], -qpos[6]
    v[1], v[3], v[5] = -qvel[1], -qvel[3], -qvel[5]
    s = torch.tensor(sign)
    q[env.qpos_idx] = qpos[env.qpos_idx[index]] * s
    v[env.dof_idx] = qvel[env.dof_idx[index]] * s
    return q, v


def mirror_actions(env, a: torch.Tensor) -> torch.Tensor:
    index, sign = name_mirror(env.joint_names)
    return a[..., index] * torch.tensor(sign)


# ---------------------------------------------------------------------------------------------- (1) the tables
def test_the_joint_table_is_the_name_rule_and_mirroring_twice_is_the_identity(env):
    assert joint_mirror(env) == name_mirror(env.joint_names)
    mirror = ObservationMirror(env, G1_STS_MIRROR_RULES)
    obs = env.get_observations()
    assert mirror.tables["policy"][0].numel() == obs["policy"].shape[1] == 97
    assert mirror.tables["critic"][0].numel() == obs["critic"].shape[1]
    x = TensorDict(
        {"policy": torch.randn(5, obs["policy"].shape[1]), "critic": torch.randn(5, obs["critic"].shape[1])},
        batch_size=[5],
    )
    twice = mirror.observations(mirror.observations(x))
    for k in ("policy", "critic"):
        torch.testing.assert_close(twice[k], x[k], atol=0, rtol=0)
        assert not torch.equal(mirror.observations(x)[k], x[k])
    a = torch.randn(5, 29)
    torch.testing.assert_close(mirror.actions(mirror.actions(a)), a, atol=0, rtol=0)
    torch.testing.assert_close(mirror.actions(a), mirror_actions(env, a), atol=0, rtol=0)


def test_the_touch_corners_swap_with_their_mirror_corners(env):
    names = [env.mj_model.site(s).name for s in env.foot_touch_sites.tolist()]
    perm = site_mirror(env, env.foot_touch_sites.tolist())

    def mirrored(n: str) -> str:  # left foot <-> right foot, and the corner's own left <-> right
        side, x, y, *_ = n.split("_")
        return "_".join(({"left": "right", "right": "left"}[side], x, {"left": "right", "right": "left"}[y], "touch"))

    assert [names[k] for k in perm] == [mirrored(n) for n in names]


def test_a_term_without_a_mirror_rule_or_a_wrong_rule_is_an_error(env):
    rules = dict(G1_STS_MIRROR_RULES)
    del rules["seat_height"]
    with pytest.raises(MirrorRuleError, match="'seat_height' .* has no mirror rule"):
        ObservationMirror(env, rules)
    rules = {**G1_STS_MIRROR_RULES, "cop_offset": HUMANOID_MIRROR_RULES["gravity"]}  # 3 entries for a 2-entry term
    with pytest.raises(MirrorRuleError, match="'cop_offset': its mirror rule gives 3 entries"):
        ObservationMirror(env, rules)


def test_a_pair_sign_or_a_missing_pair_that_the_model_contradicts_is_an_error(env):
    def fake(pairs: dict) -> types.SimpleNamespace:
        cfg = types.SimpleNamespace(asset=types.SimpleNamespace(mirror_pairs=pairs))
        return types.SimpleNamespace(
            joint_names=env.joint_names, mj_model=env.mj_model, root_body=env.root_body, cfg=cfg
        )

    groups = copy.deepcopy(dict(env.cfg.asset.mirror_pairs))
    legs = list(groups["legs"])
    knee = next(i for i, p in enumerate(legs) if "knee" in p.left)
    legs[knee] = MirrorPair(legs[knee].left, legs[knee].right, -1.0)
    with pytest.raises(MirrorRuleError, match="left_knee_joint.*sign -1.*fix the pair's sign"):
        joint_mirror(fake({**groups, "legs": tuple(legs)}))
    with pytest.raises(MirrorRuleError, match="left_shoulder_pitch_joint' is in no .* pair but lies"):
        joint_mirror(fake({"legs": groups["legs"]}))  # the arms unpaired
    # The config as JSON gives dicts: they work the same.
    as_dicts = {g: [{"left": p.left, "right": p.right, "sign": p.sign} for p in ps] for g, ps in groups.items()}
    assert joint_mirror(fake(as_dicts)) == joint_mirror(env)


# ---------------------------------------------------------------------------------------------- (2) mirrored states
def put_mirrored_states(env, pose: str, seed: int, tilt: float = 0.05) -> torch.Tensor:
    """World 0: a pose-library pose (seated or standing) drawn from `seed`, turned by a random small rotation,
    with random base and joint velocities and PD targets; world 1: its mirror image on the same chair. Returns the
    actions world 0 last took (world 1's are their mirror image)."""
    g = torch.Generator().manual_seed(seed)
    all_envs = torch.ones(N, dtype=torch.bool)
    env.reset()
    # The same library pose for both, drawn from `seed` alone, so that a state does not depend on the tests before.
    i = int(torch.randint(len(env.poses), (1,), generator=g))
    env.pose_idx[:] = i
    env.lane[:] = env.poses.lane[i]
    env.on_reset(all_envs)
    library = env.poses.seated_qpos if pose == "seated" else env.poses.standing_qpos
    q = library[env.pose_idx[0]].clone()
    rpy = (torch.rand(3, generator=g) - 0.5) * 2 * tilt  # up to `tilt` rad about each axis
    q[3:7] = qmath.quat_mul(qmath.quat_from_euler_xyz(*rpy.unsqueeze(1)).squeeze(0), q[3:7])
    v = torch.zeros(env.mj_model.nv)
    v[:3] = (torch.rand(3, generator=g) - 0.5) * 0.2  # m/s
    v[3:6] = (torch.rand(3, generator=g) - 0.5) * 0.4  # rad/s
    v[env.dof_idx] = torch.randn(29, generator=g) * 0.5  # rad/s
    q1, v1 = mirror_state(env, q, v)
    env.sim.qpos.copy_(torch.stack((q, q1)))
    env.sim.qvel.copy_(torch.stack((v, v1)))
    targets = q[env.qpos_idx] + torch.randn(29, generator=g) * 0.02
    env.sim.ctrl.copy_(torch.stack((targets, mirror_actions(env, targets))))
    a = torch.randn(29, generator=g).clamp(-1, 1)
    env.actions.copy_(torch.stack((a, mirror_actions(env, a))))
    env.sim.forward()
    env.compute_derived()
    env.com_prev.copy_(env.com - env.dt * env.sim.qvel[:, :3])  # com_vel reads the base's linear velocity
    env.head_prev.copy_(env.head_height)
    env.compute_derived()
    env.just_reset.zero_()
    env.compute_observations()
    return a


def worst_gaps(env, obs: TensorDict) -> dict[str, float]:
    """Per observation term, the largest |obs(world 1) - mirror(obs(world 0))| (critic: every term)."""
    mirrored, _ = mirror_g1_sts(env, obs[:1], None)
    mirror = ObservationMirror(env, G1_STS_MIRROR_RULES)
    gap = (obs["critic"][1] - mirrored["critic"][1]).abs()
    torch.testing.assert_close(obs["policy"], obs["critic"][:, :97])
    return {name: float(gap[s].max()) for name, s in mirror.term_slices["critic"].items()}


def mujoco_c_models(env) -> list:
    """MuJoCo C's per-world models, which this test edits world by world: a field only that backend has."""
    sim = env.sim
    assert isinstance(sim, MujocoCSim), type(sim).__name__
    return sim.models


def symmetrise(env) -> dict:
    """Remove the two known asymmetries of the G1 model from the simulated worlds (MuJoCo C's per-world models):
    the IMU site goes onto the torso's centre line and each sole's touch zones are split on the foot's centre line
    (the file splits them 0.5 mm to the left). Returns what `restore` puts back."""
    saved = {}
    imu = env.imu_site
    for m in mujoco_c_models(env):
        saved.setdefault("imu", float(m.site_pos[imu, 1]))
        m.site_pos[imu, 1] = 0.0
        for sid in env.foot_touch_sites.tolist():
            saved.setdefault(sid, (float(m.site_pos[sid, 1]), float(m.site_size[sid, 1])))
            half = 0.5 * (abs(m.site_pos[sid, 1]) + m.site_size[sid, 1])  # the zone from the centre line out
            m.site_pos[sid, 1] = half if m.site_pos[sid, 1] > 0 else -half
            m.site_size[sid, 1] = half
    return saved


def restore(env, saved: dict) -> None:
    for m in mujoco_c_models(env):
        m.site_pos[env.imu_site, 1] = saved["imu"]
        for sid in env.foot_touch_sites.tolist():
            m.site_pos[sid, 1], m.site_size[sid, 1] = saved[sid]


STATES = [(pose, seed) for pose in ("seated", "standing") for seed in (0, 1, 2)]
EXACT_ATOL = 1e-4  # float32 round-off of a forward pass, where the model is its own mirror image


def check_mirrored_state(env, pose: str, seed: int, forward_tol: dict, step_tol: dict, step_atol: float) -> None:
    a = put_mirrored_states(env, pose, seed)
    forward = worst_gaps(env, env.get_observations())
    env.step(torch.stack((a, mirror_actions(env, a))))  # world 1 takes the mirror image of world 0's actions
    assert not env.reset_buf.any()
    step = worst_gaps(env, env.get_observations())
    for name, gap in forward.items():
        assert gap <= forward_tol.get(name, EXACT_ATOL), f"{name} after forward(): {gap:.3g}"
    for name, gap in step.items():
        assert gap <= step_tol.get(name, step_atol), f"{name} after a control step: {gap:.3g}"


# The model so made its own mirror image keeps small asymmetries: inertias (the knee links' differ by 0.05%, the
# torso's and waist links' COMs lie 0.02-0.34 mm off the centre line), the left foot's inner toe capsule tilted and
# 0.5 mm further out than its mirror (left_foot1_collision against right_foot7_collision), and the contact solver's
# finite tolerance. They move the accelerations and contact forces, and after a step every velocity, a little.
# Largest gaps measured over STATES (MuJoCo C), the tolerances about 2x: after forward() acc 0.16 m/s^2 (the
# torso's angular acceleration reaches 100-200 rad/s^2 in these crafted states), touch_force 0.013 (100 N),
# cop_offset 0.4 mm, all else < 1e-4; after a control step acc 0.020, dof_vel 0.011 rad/s (both on the seated pose
# of seed 2), touch_force 0.0012, gyro 0.0015 rad/s, all else < 1e-3. A wrong sign or pair in the mirror moves a
# term by its own size (joint velocities here are about 0.5 rad/s), far above these.
SYMMETRIC_FORWARD_TOL = {"acc": 0.35, "touch_force": 0.03, "cop_offset": 1e-3}
SYMMETRIC_STEP_TOL = {"acc": 0.05, "dof_vel": 0.025, "touch_force": 5e-3, "cop_offset": 1e-3}
SYMMETRIC_STEP_ATOL = 5e-3


@pytest.mark.parametrize("pose,seed", STATES)
def test_a_mirrored_state_gives_the_mirrored_observation_where_the_model_is_symmetric(env, pose, seed):
    saved = symmetrise(env)
    try:
        check_mirrored_state(env, pose, seed, SYMMETRIC_FORWARD_TOL, SYMMETRIC_STEP_TOL, SYMMETRIC_STEP_ATOL)
    finally:
        restore(env, saved)


# The model as it is (resources/robots/g1/g1_29dof.xml), beside the inertias above:
# - the IMU site lies 2.24 mm right of the torso's centre line (imu_in_torso, y = -0.00224), so world 1's
#   accelerometer sits 4.5 mm from the mirror image of world 0's and reads alpha x r + w x (w x r) more: with the
#   random joint velocities here the torso's angular acceleration reaches 100-200 rad/s^2: acc differs by up to
#   1.8 m/s^2 after forward() and 0.10 after a control step (0.16 and 0.020 without the offset);
# - the sole's touch zones split each foot 0.5 mm left of its centre line (y = +0.0005 in the foot frame), and the
#   centre capsule (left/right_foot4_collision, y = 0) touches the floor on that line: its load goes to each
#   foot's *_right_touch zone, the inner corner of the left foot and the outer corner of the right one. A corner's
#   reading then differs by up to that capsule's load (measured: 1.26, i.e. 126 N, on these crafted states), the
#   COP, built from the zones' centres, by its lever (6 mm after forward(), 13 mm after a step), and the
#   support-hull centroid by a corner counted in one world only (23 mm). Measured over STATES, the tolerances about
#   2x; dof_vel after a step: 0.011 rad/s.
FORWARD_TOL = {"acc": 3.5, "touch_force": 2.5, "cop_offset": 0.015, "hull_offset": 0.05}
STEP_TOL = {"acc": 0.25, "dof_vel": 0.025, "touch_force": 1.0, "cop_offset": 0.03, "hull_offset": 0.04}
STEP_ATOL = 1e-2


@pytest.mark.parametrize("pose,seed", STATES)
def test_a_mirrored_state_gives_the_mirrored_observation_within_the_models_asymmetry(env, pose, seed):
    check_mirrored_state(env, pose, seed, FORWARD_TOL, STEP_TOL, STEP_ATOL)


# ---------------------------------------------------------------------------------------------- (3) rsl-rl
def test_the_augmentation_follows_rsl_rls_contract(env):
    obs = env.get_observations()[:2]
    a = torch.randn(2, 29)
    obs_aug, a_aug = mirror_g1_sts(env, obs, a)
    assert obs_aug.batch_size == torch.Size([4]) and a_aug.shape == (4, 29)
    for k in ("policy", "critic"):
        torch.testing.assert_close(obs_aug[k][:2], obs[k], atol=0, rtol=0)  # the originals first
    torch.testing.assert_close(a_aug[:2], a, atol=0, rtol=0)
    torch.testing.assert_close(a_aug[2:], mirror_actions(env, a), atol=0, rtol=0)
    knee_l, knee_r = env.joint_names.index("left_knee_joint"), env.joint_names.index("right_knee_joint")
    assert float(obs_aug["policy"][2, 9 + knee_r]) == float(obs["policy"][0, 9 + knee_l])  # dof_pos, swapped
    only_obs, none = mirror_g1_sts(env, obs, None)
    assert none is None and only_obs.batch_size == torch.Size([4])
    none, only_a = mirror_g1_sts(env, None, a)
    assert none is None and only_a.shape == (4, 29)
    with pytest.raises(MirrorRuleError, match="no mirror table"):
        mirror_g1_sts(env, TensorDict({"other": torch.zeros(2, 3)}, batch_size=[2]), None)


def test_a_ppo_update_with_symmetry_runs(env):
    _, train_cfg = task_registry.get_cfgs("g1_sts")
    assert train_cfg.algorithm.symmetry_cfg is None  # off unless asked
    sets = [
        "--set",
        f"train.algorithm.symmetry_cfg={ALGORITHM_SYMMETRY!r}",
        "--set",
        "train.runner.num_steps_per_env=4",
        "--set",
        "train.algorithm.num_mini_batches=2",
    ]
    runner, train_cfg = task_registry.make_alg_runner(
        env, "g1_sts", get_args(["--device", "cpu", *sets]), log_root=None
    )
    assert runner.alg.symmetry is not None and runner.alg.symmetry.use_data_augmentation
    seen: dict[str, object] = {}
    augment, update = runner.alg.symmetry.data_augmentation_func, runner.alg.update

    def recording_augment(env, obs, actions):
        out = augment(env=env, obs=obs, actions=actions)
        if obs is not None and actions is not None:
            seen["sizes"] = (obs.batch_size[0], out[0].batch_size[0], out[1].shape[0])
        return out

    def recording_update():
        seen["losses"] = update()
        return seen["losses"]

    runner.alg.symmetry.data_augmentation_func = recording_augment
    runner.alg.update = recording_update
    runner.learn(1)
    batch = seen["sizes"][0]
    assert seen["sizes"] == (batch, 2 * batch, 2 * batch)  # each mini-batch doubled by its mirror image
    assert math.isfinite(seen["losses"]["symmetry"]) and seen["losses"]["symmetry"] > 0
