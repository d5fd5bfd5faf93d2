"""Foot contacts other than the model file's: the released model's spheres in place of our foot capsules."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
import torch

import sts_gym.tasks  # noqa: F401
from sts_gym.envs.base.terms import TaskConfigError
from sts_gym.robots.foot_contacts import FootContactError, FootSpheres, load_with_foot_spheres, sole_heights
from sts_gym.robots.g1 import G1, RELEASED_FOOT_SPHERES
from sts_gym.utils.cli import get_args
from sts_gym.utils.task_registry import task_registry

FEET = list(G1.foot_bodies)
SCENE = G1.scene_xml.format(STS_GYM_ROOT=str(__import__("sts_gym").STS_GYM_ROOT))


def _colliding(m: mujoco.MjModel, body: str) -> np.ndarray:
    return np.flatnonzero((m.geom_bodyid == m.body(body).id) & ((m.geom_contype | m.geom_conaffinity) > 0))


@pytest.fixture(scope="module")
def sphere_env():
    env, _ = task_registry.make_env(
        "g1_sts", args=get_args(["--num_envs", "2", "--device", "cpu", "--set", "asset.foot_contacts=released_spheres"])
    )
    return env


def test_the_default_keeps_the_model_files_feet():
    env, _ = task_registry.make_env("g1_sts", args=get_args(["--num_envs", "1", "--device", "cpu"]))
    m = env.mj_model
    for foot in FEET:
        geoms = _colliding(m, foot)
        assert len(geoms) == 7 and (m.geom_type[geoms] == mujoco.mjtGeom.mjGEOM_CAPSULE).all()
    assert env.scene_file_model is m


def test_released_spheres_replace_only_the_foot_collisions(sphere_env):
    m, as_file = sphere_env.mj_model, sphere_env.scene_file_model
    for foot in FEET:
        geoms = _colliding(m, foot)
        assert len(geoms) == 4 and (m.geom_type[geoms] == mujoco.mjtGeom.mjGEOM_SPHERE).all()
        np.testing.assert_allclose(m.geom_size[geoms, 0], 0.005)
        np.testing.assert_allclose(m.geom_friction[geoms, 0], 0.6)
        assert (m.geom_priority[geoms] == 1).all() and (m.geom_condim[geoms] == 3).all()
        np.testing.assert_allclose(m.geom_solref[geoms], [[0.02, 1.0]] * 4)
        centres = sorted(map(tuple, np.round(m.geom_pos[geoms], 6)))
        assert centres == sorted(RELEASED_FOOT_SPHERES.centres)
        # the capsules stay, as visuals only
        capsules = np.flatnonzero((m.geom_bodyid == m.body(foot).id) & (m.geom_type == mujoco.mjtGeom.mjGEOM_CAPSULE))
        assert len(capsules) == 7
        assert (m.geom_contype[capsules] == 0).all() and (m.geom_conaffinity[capsules] == 0).all()
    # every other geom is the file's, unchanged and in the same order
    feet = [m.body(f).id for f in FEET]
    mine, theirs = ~np.isin(m.geom_bodyid, feet), ~np.isin(as_file.geom_bodyid, feet)
    for field in (
        "geom_bodyid",
        "geom_type",
        "geom_size",
        "geom_pos",
        "geom_contype",
        "geom_conaffinity",
        "geom_friction",
        "geom_priority",
        "geom_solref",
    ):
        np.testing.assert_array_equal(getattr(m, field)[mine], getattr(as_file, field)[theirs], err_msg=field)
    np.testing.assert_allclose(sole_heights(m, FEET), sole_heights(as_file, FEET), atol=1e-3)


def test_standing_on_spheres_the_floor_touches_only_them(sphere_env):
    m = sphere_env.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = sphere_env.poses.standing_qpos[0].cpu().numpy()
    mujoco.mj_forward(m, d)
    floor = m.geom("floor").id
    sphere_ids = {int(g) for f in FEET for g in _colliding(m, f)}
    touching = {
        int(c.geom[0]) if c.geom[1] == floor else int(c.geom[1])
        for c in d.contact[: d.ncon]
        if floor in (c.geom[0], c.geom[1])
    }
    assert touching and touching <= sphere_ids
    # priority 1 over the floor: the contact's friction is the spheres' 0.6, not the larger of the two (0.9)
    frictions = [d.contact[i].friction[0] for i in range(d.ncon) if floor in d.contact[i].geom]
    np.testing.assert_allclose(frictions, 0.6)


def test_an_env_on_spheres_steps_and_the_feet_carry_load(sphere_env):
    sphere_env.reset()
    for _ in range(20):
        sphere_env.step(torch.zeros(sphere_env.num_envs, sphere_env.num_actions))
    per_foot = sphere_env.touch_force[:, :8].reshape(-1, 2, 4).sum(dim=2)
    assert (per_foot > 10.0).all(), per_foot  # seated, both feet bear weight through the spheres' touch zones


def test_an_unknown_foot_contact_set_is_refused_with_the_known_ones():
    with pytest.raises(TaskConfigError, match="names no foot contact set; known: model, released_spheres"):
        task_registry.make_env(
            "g1_sts", args=get_args(["--num_envs", "1", "--device", "cpu", "--set", "asset.foot_contacts=spheres"])
        )


def test_spheres_that_would_move_the_sole_are_refused():
    low = FootSpheres(centres=((0.0, 0.0, -0.04),), radius=0.005, friction=(0.6, 0.005, 0.0001))
    with pytest.raises(FootContactError, match="pose library's poses would start in or above the floor"):
        load_with_foot_spheres(SCENE, FEET, low)


def test_bad_foot_sphere_values_name_the_set():
    with pytest.raises(FootContactError, match=r"foot_contact_sets\['mine'\].*radius must be > 0"):
        FootSpheres.from_config("mine", {"centres": [[0, 0, -0.03]], "radius": 0.0, "friction": [0.6, 0, 0]})
    with pytest.raises(FootContactError, match=r"foot_contact_sets\['mine'\].*fields: centres"):
        FootSpheres.from_config("mine", {"centres": [[0, 0, -0.03]], "radius": 0.005, "frction": [0.6, 0, 0]})
    # a config's lists (as JSON gives them back) make the same spheres as the robot's tuples
    from dataclasses import asdict

    as_json = {
        k: [list(c) for c in v] if k == "centres" else list(v) if isinstance(v, tuple) else v
        for k, v in asdict(RELEASED_FOOT_SPHERES).items()
    }
    assert FootSpheres.from_config("released_spheres", as_json) == RELEASED_FOOT_SPHERES
