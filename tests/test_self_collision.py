"""The G1 collides with itself: its links stop at contact in both simulators, every <exclude> is a pair of shapes
that overlap in any configuration, and the pose library's references are free of robot-robot contact."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pytest
import torch

from sts_gym.robots.self_collision import (
    compile_without_excludes,
    random_joint_configurations,
    robot_contacts,
    robot_self_collides,
    touching_pairs,
)
from sts_gym.sim import SimOptions, make_sim
from sts_gym.tasks.g1_sts.poses.library import default_library_path, read_library_file

ROOT = Path(__file__).resolve().parents[1]
SCENE = ROOT / "resources" / "robots" / "g1" / "scene_sts.xml"
ARM = ("shoulder_pitch", "shoulder_roll", "shoulder_yaw", "elbow", "wrist_roll", "wrist_pitch", "wrist_yaw")


@pytest.fixture(scope="module")
def mjm() -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_path(str(SCENE))


def excluded_pairs(path: Path) -> set[tuple[str, str]]:
    return {tuple(sorted((e.bodyname1, e.bodyname2))) for e in mujoco.MjSpec.from_file(str(path)).excludes}


def test_robot_collides_with_itself_the_floor_and_the_seat(mjm):
    assert robot_self_collides(mjm)
    robot = np.flatnonzero((mjm.geom_bodyid > 0) & ((mjm.geom_contype | mjm.geom_conaffinity) > 0))
    assert len(robot) > 30
    for world in (mjm.geom("floor").id, mjm.geom("seat").id):
        for g in robot:
            assert (mjm.geom_contype[g] & mjm.geom_conaffinity[world]) or (
                mjm.geom_contype[world] & mjm.geom_conaffinity[g]
            ), mjm.geom(g).name
    floor, seat = mjm.geom("floor").id, mjm.geom("seat").id
    assert not (
        mjm.geom_contype[floor] & mjm.geom_conaffinity[seat] or mjm.geom_contype[seat] & mjm.geom_conaffinity[floor]
    )


def test_each_exclude_is_a_pair_that_overlaps_in_every_configuration(mjm):
    """An exclude is only for shapes that touch wherever the joints are (across the joint that links them), so
    leaving it out would hold the pair in contact for good; no other pair touches in the zero pose."""
    unfiltered = compile_without_excludes(SCENE)
    configurations = random_joint_configurations(unfiltered, 300, np.random.default_rng(7))
    counts = touching_pairs(unfiltered, configurations)
    excluded = excluded_pairs(SCENE)
    assert excluded, "the model excludes no pair"
    for pair in excluded:
        assert counts[pair] == len(configurations), (pair, counts[pair])
    zero_pose = touching_pairs(unfiltered, [unfiltered.qpos0])
    assert set(zero_pose) == excluded
    assert robot_contacts(mjm, mujoco.MjData(mjm), mjm.qpos0) == []


def test_pose_library_references_are_free_of_robot_robot_contact(mjm):
    arrays, _ = read_library_file(default_library_path())
    for name in ("seated_qpos", "standing_qpos"):
        counts = touching_pairs(mjm, arrays[name].astype(np.float64))
        assert not counts, f"{name}: {sum(counts.values())} contacts, e.g. {counts.most_common(3)}"


def _drive_hand_into_thigh(model: mujoco.MjModel, backend: str) -> list[float]:
    """Hold a seated leg posture floating without gravity and drive the left arm, over 1 s, to a posture that puts
    the hand 5 cm into the left thigh; the signed distance (m) between the hand's and the thigh's shapes after each
    of 100 control steps."""
    model = model.__copy__()
    model.opt.gravity[:] = 0.0
    qpos = model.qpos0.copy()
    qpos[2] = 1.5  # clear of the floor and the seat
    for side in ("left", "right"):
        qpos[model.joint(f"{side}_hip_pitch_joint").qposadr[0]] = -1.45
        qpos[model.joint(f"{side}_knee_joint").qposadr[0]] = 1.55
    arm_qpos = [model.joint(f"left_{j}_joint").qposadr[0] for j in ARM]
    start = np.array([-1.03, 1.67, -1.85, 1.87, 0.0, 0.0, 0.0])  # the hand 35 cm above the thigh
    target = np.array([-0.53, 0.8, -1.41, 0.31, 0.0, 0.0, 0.0])  # the hand 5 cm inside the thigh
    qpos[arm_qpos] = start
    arm_ctrl = [model.actuator(f"left_{j}").id for j in ARM]
    hand = [model.geom(n).id for n in ("left_hand_collision", "left_hand_thumb_side_collision")]
    thigh = [model.geom(n).id for n in ("left_thigh_collision", "left_lower_thigh_collision")]

    sim = make_sim(backend, model, 1, "cpu", SimOptions())
    data, fromto = mujoco.MjData(model), np.zeros(6)
    try:
        sim.reset_worlds(torch.ones(1, dtype=torch.bool), torch.as_tensor(qpos[None], dtype=torch.float32))
        ctrl = torch.as_tensor(qpos[None, 7:], dtype=torch.float32)
        distances = []
        for step in range(100):
            ctrl[0, arm_ctrl] = torch.as_tensor(start + min(1.0, step / 50) * (target - start), dtype=torch.float32)
            sim.ctrl.copy_(ctrl)
            sim.step()
            data.qpos[:] = sim.qpos[0].double().numpy()
            mujoco.mj_kinematics(model, data)
            distances.append(min(mujoco.mj_geomDistance(model, data, a, b, 1.0, fromto) for a in hand for b in thigh))
    finally:
        sim.close()
    return distances


@pytest.mark.parametrize("backend", ["mujoco", "warp"])
def test_a_hand_driven_into_the_thigh_stops_at_contact(mjm, backend):
    distances = _drive_hand_into_thigh(mjm, backend)
    assert distances[0] > 0.2
    assert min(distances) > -0.005  # a contact's soft give, not a pass-through
    assert distances[-1] < 0.002  # pressed against the thigh at the end


def test_without_self_collision_the_same_drive_passes_through_the_thigh():
    spec = mujoco.MjSpec.from_file(str(SCENE))
    robot_bits = spec.geom("left_thigh_collision").contype
    for geom in spec.geoms:
        if geom.contype == robot_bits:
            geom.conaffinity &= ~robot_bits  # the robot's geoms no longer accept each other
    model = spec.compile()
    assert not robot_self_collides(model)
    assert min(_drive_hand_into_thigh(model, "mujoco")) < -0.03
