"""Which of a robot's links touch each other, and where: the sweep behind the model's <exclude>s and the tests'
checks that the pose library's references are free of robot-robot contact.

    model = compile_without_excludes("resources/robots/g1/scene_sts.xml")     # every pair MuJoCo does not filter
    counts = touching_pairs(model, random_joint_configurations(model, 2000, np.random.default_rng(0)))

Robot geoms are the colliding geoms of the bodies under the root body; only their contacts with each other count
(the floor and the seat are left out). MuJoCo's own filter (parent-child pairs, the model's <exclude>s, collision
bits) applies, so a model compiled from the scene file sees the pairs that collide in the simulation.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable
from pathlib import Path

import mujoco
import numpy as np

__all__ = [
    "compile_without_excludes",
    "random_joint_configurations",
    "robot_contacts",
    "robot_self_collides",
    "touching_pairs",
]


def compile_without_excludes(path: str | Path) -> mujoco.MjModel:
    """The model of `path` with its <exclude>s removed: every body pair that MuJoCo's parent-child filter and the
    collision bits let collide."""
    spec = mujoco.MjSpec.from_file(str(path))
    for exclude in list(spec.excludes):
        spec.delete(exclude)
    return spec.compile()


def _robot_geom_mask(mjm: mujoco.MjModel, root_body: str) -> np.ndarray:
    root = mjm.body(root_body).id
    on_robot = mjm.body_rootid[mjm.geom_bodyid] == mjm.body_rootid[root]
    return on_robot & (mjm.geom_bodyid > 0) & ((mjm.geom_contype | mjm.geom_conaffinity) > 0)


def robot_self_collides(mjm: mujoco.MjModel, root_body: str = "pelvis") -> bool:
    """Whether any two of the robot's bodies that are not parent and child can collide by their compiled collision
    bits (body_contype / body_conaffinity, by which MuJoCo's broadphase filters body pairs)."""
    root = mjm.body(root_body).id
    bodies = [b for b in range(1, mjm.nbody) if mjm.body_rootid[b] == mjm.body_rootid[root]]
    for i, a in enumerate(bodies):
        for b in bodies[i + 1 :]:
            if b in (mjm.body_parentid[a], a) or a == mjm.body_parentid[b]:
                continue
            if (mjm.body_contype[a] & mjm.body_conaffinity[b]) or (mjm.body_contype[b] & mjm.body_conaffinity[a]):
                return True
    return False


def robot_contacts(
    mjm: mujoco.MjModel, data: mujoco.MjData, qpos: np.ndarray, root_body: str = "pelvis"
) -> list[tuple[str, str, float]]:
    """(body, body, signed distance) of each robot-robot contact at `qpos` (kinematics and collision only; the
    two body names sorted)."""
    robot = _robot_geom_mask(mjm, root_body)
    data.qpos[:] = qpos
    mujoco.mj_kinematics(mjm, data)
    mujoco.mj_collision(mjm, data)
    out = []
    for c in data.contact[: data.ncon]:
        g1, g2 = int(c.geom1), int(c.geom2)
        if robot[g1] and robot[g2]:
            b1, b2 = sorted((mjm.body(int(mjm.geom_bodyid[g1])).name, mjm.body(int(mjm.geom_bodyid[g2])).name))
            out.append((b1, b2, float(c.dist)))
    return out


def touching_pairs(
    mjm: mujoco.MjModel, configurations: Iterable[np.ndarray], root_body: str = "pelvis"
) -> Counter[tuple[str, str]]:
    """For each body pair, the number of `configurations` (qpos rows) in which its geoms touch."""
    data = mujoco.MjData(mjm)
    counts: Counter[tuple[str, str]] = Counter()
    for qpos in configurations:
        counts.update({(b1, b2) for b1, b2, _ in robot_contacts(mjm, data, qpos, root_body)})
    return counts


def random_joint_configurations(mjm: mujoco.MjModel, n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, nq): the model's qpos0 with every limited hinge and slide joint uniform over its range."""
    out = np.repeat(mjm.qpos0[None], n, axis=0)
    one_dof = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))
    for j in range(mjm.njnt):
        if int(mjm.jnt_type[j]) in one_dof and mjm.jnt_limited[j]:
            lo, hi = mjm.jnt_range[j]
            out[:, mjm.jnt_qposadr[j]] = rng.uniform(lo, hi, n)
    return out
