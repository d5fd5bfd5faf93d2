"""The G1's scenes: the bare floor (g1_stand) and the sit-to-stand scene (g1_sts) hold the same robot, the
committed files are the generator's output, and the pose library's fingerprint covers the robot and not the scene,
so the library loads against either."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import mujoco
import pytest

from sts_gym.tasks.g1_sts.poses import library

G1_DIR = Path(__file__).resolve().parents[1] / "resources" / "robots" / "g1"
FLOOR, STS = G1_DIR / "scene_floor.xml", G1_DIR / "scene_sts.xml"


def _names(m: mujoco.MjModel, kind: str, count: int) -> list[str]:
    return [getattr(m, kind)(i).name for i in range(count)]


@pytest.fixture(scope="module")
def floor():
    return mujoco.MjModel.from_xml_path(str(FLOOR))


@pytest.fixture(scope="module")
def sts():
    return mujoco.MjModel.from_xml_path(str(STS))


def test_the_committed_scenes_are_the_generators_output():
    spec = importlib.util.spec_from_file_location("generate_mjcf", G1_DIR / "generate_mjcf.py")
    gen = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(gen)
    assert FLOOR.read_text() == gen.floor_scene_xml()
    assert STS.read_text() == gen.scene_xml()


def test_the_bare_floor_has_no_chair_and_the_same_robot_sensors_first(floor, sts):
    floor_geoms = _names(floor, "geom", floor.ngeom)
    assert not [n for n in _names(floor, "body", floor.nbody) + floor_geoms if "seat" in n or "chair" in n]
    assert "floor" in floor_geoms and "seat" in _names(sts, "geom", sts.ngeom)
    assert _names(floor, "body", floor.nbody) == _names(sts, "body", sts.nbody)
    assert (floor.nq, floor.nv, floor.nu, floor.njnt) == (sts.nq, sts.nv, sts.nu, sts.njnt)
    # The robot's sensors, at the same addresses; the seat's contact sensor only in the sit-to-stand scene.
    floor_sensors = _names(floor, "sensor", floor.nsensor)
    assert floor_sensors == _names(sts, "sensor", sts.nsensor)[: floor.nsensor]
    assert "seat_contact" not in floor_sensors and "seat_contact" in _names(sts, "sensor", sts.nsensor)
    assert list(floor.sensor_adr) == list(sts.sensor_adr[: floor.nsensor])
    assert floor.opt.timestep == sts.opt.timestep and floor.camera("side").id >= 0


def test_the_fingerprint_covers_the_robot_and_not_the_scene(floor, sts):
    fp = library.model_fingerprint(floor)
    assert library.model_fingerprint(sts) == fp
    scene = mujoco.MjModel.from_xml_path(str(STS))
    scene.geom_pos[scene.geom("seat").id] = (0.0, 0.0, -5.0)
    scene.geom_size[scene.geom("floor").id, 2] = 0.2
    assert library.model_fingerprint(scene) == fp
    robot = mujoco.MjModel.from_xml_path(str(FLOOR))
    robot.body_mass[robot.body("torso_link").id] += 0.1
    assert library.model_fingerprint(robot) != fp
    robot = mujoco.MjModel.from_xml_path(str(FLOOR))
    robot.geom_size[robot.geom("pelvis_collision").id, 0] += 0.01
    assert library.model_fingerprint(robot) != fp


def test_the_pose_library_loads_against_the_bare_floor(floor):
    poses = library.PoseLibrary.load(library.default_library_path(), floor)
    assert len(poses) > 0 and poses.standing_qpos.shape[1] == floor.nq
