"""The G1's collision shapes where its links meet follow the paper's released meshes.

MESH_EXTENTS were measured once from the paper's public repository (github.com/meetpal644/
Sit-to-Stand-Motion-Synthesis-For-Humanoids at commit 3dddc2d: g1_smooth.xml and its assets/*.STL, the link
meshes torso_link_rev_1_0, pelvis_contour_link, left_hip_yaw_link, left_shoulder_yaw_link and left_rubber_hand,
placed as g1_smooth.xml places them): each mesh's triangles cut by the plane at the given height along the link
(mm, in the body frame, which is the same in both models), and the cross-section's extent along the two other
axes. The test needs no network: it cuts our shapes at the same heights and compares.
"""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
SCENE = ROOT / "resources" / "robots" / "g1" / "scene_sts.xml"

# body: (the axis the heights run along, {height: ((min, max) along the first other axis, (min, max) along the
# second)}), mm. The other axes in order: x, y for heights along z; y, z for heights along x.
MESH_EXTENTS = {
    "torso_link": (
        "z",
        {
            40: ((-56.5, 68.2), (-78.1, 78.1)),
            60: ((-57.9, 70.3), (-89.9, 89.9)),
            80: ((-59.2, 72.0), (-95.7, 95.9)),
            100: ((-60.5, 73.8), (-97.0, 97.0)),
            120: ((-61.8, 75.5), (-98.1, 98.0)),
            140: ((-63.1, 77.6), (-99.1, 99.0)),
            160: ((-64.4, 80.3), (-100.1, 100.1)),
            180: ((-65.6, 83.4), (-101.2, 101.1)),
            200: ((-66.4, 81.5), (-102.2, 102.2)),
            220: ((-66.5, 78.3), (-107.0, 107.0)),
            240: ((-65.3, 73.1), (-103.4, 103.4)),
            260: ((-62.4, 65.5), (-99.4, 99.4)),
        },
    ),
    "pelvis": (
        "z",
        {
            -140: ((-37.5, 37.6), (-29.8, 29.8)),
            -120: ((-53.9, 54.2), (-37.3, 37.3)),
            -100: ((-56.8, 59.7), (-44.8, 44.9)),
            -80: ((-58.1, 61.4), (-52.4, 52.4)),
            -60: ((-57.3, 60.4), (-67.0, 67.0)),
            -40: ((-54.2, 55.9), (-66.5, 66.5)),
        },
    ),
    "left_hip_yaw_link": (
        "z",
        {
            -200: ((-121.6, -31.9), (-45.4, 17.5)),
            -180: ((-127.2, -16.3), (-45.4, 32.4)),
            -160: ((-124.1, -3.2), (-45.4, 35.1)),
            -140: ((-110.1, 8.0), (-36.0, 35.3)),
            -120: ((-51.9, 17.7), (-35.4, 34.9)),
            -100: ((-47.0, 26.0), (-36.0, 35.4)),
            -80: ((-48.8, 33.3), (-37.2, 36.4)),
            -60: ((-54.5, 39.5), (-38.7, 37.8)),
        },
    ),
    "left_shoulder_yaw_link": (
        "z",
        {
            -100: ((-20.0, 42.1), (-38.9, 22.5)),
            -80: ((-29.3, 48.3), (-41.4, 22.5)),
            -60: ((-31.6, 41.1), (-41.4, 22.5)),
            -40: ((-32.0, 18.0), (-26.3, 23.5)),
            -20: ((-32.3, 22.0), (-28.7, 29.0)),
            0: ((-32.5, 31.7), (-31.3, 32.1)),
            20: ((-32.7, 32.6), (-32.0, 32.8)),
        },
    ),
    # The hand the released model draws (its collision mesh ends at the wrist).
    "left_wrist_yaw_link": (
        "x",
        {
            50: ((-10.7, 20.9), (-22.1, 25.2)),
            70: ((-10.2, 21.5), (-33.8, 34.6)),
            90: ((-10.0, 20.0), (-38.1, 48.9)),
            110: ((-15.4, 14.9), (-37.7, 58.9)),
            130: ((-24.7, 6.8), (-40.8, 63.1)),
            150: ((-25.5, 1.5), (-42.9, 35.4)),
        },
    ),
}

# How far (mm) our cross-section's edges may lie from the mesh's. The pelvis sphere is the figures' own: its lower
# half is the seat contact that the pose library's seated poses rest on (its radius fits lane 0's seat height), so
# it stays; below its centre it is up to 23 mm wider (y) than the mesh, where it lies between the hip-roll links,
# which it does not collide with (generate_mjcf.py's excludes). The thigh (the knee motor behind its lower end) and
# the flat hand are fitted within 16 mm, the upper arm within 18: one capsule for a round link with the elbow motor
# at its lower end and, above the motor, a recess in front (where the forearm's clevis sits; the forearm is its
# child, which never collides with it).
TOLERANCE_MM = {
    "torso_link": 8.0,
    "pelvis": 25.0,
    "left_hip_yaw_link": 16.0,
    "left_shoulder_yaw_link": 18.0,
    "left_wrist_yaw_link": 16.0,
}
AXES = {"x": 0, "y": 1, "z": 2}


@pytest.fixture(scope="module")
def mjm() -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_path(str(SCENE))


def collision_segments(mjm: mujoco.MjModel, body: str) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """(end, end, radius) in the body frame of each colliding sphere (both ends the centre) or capsule of `body`."""
    out = []
    for g in np.flatnonzero((mjm.geom_bodyid == mjm.body(body).id) & (mjm.geom_contype | mjm.geom_conaffinity > 0)):
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, mjm.geom_quat[g])
        axis = rot.reshape(3, 3)[:, 2]
        if mjm.geom_type[g] == mujoco.mjtGeom.mjGEOM_SPHERE:
            half = 0.0
        elif mjm.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE:
            half = mjm.geom_size[g, 1]
        else:
            raise AssertionError(
                f"{mjm.geom(g).name}: a {mujoco.mjtGeom(mjm.geom_type[g]).name}, expected a sphere or capsule"
            )
        centre = mjm.geom_pos[g]
        out.append((centre - half * axis, centre + half * axis, float(mjm.geom_size[g, 0])))
    return out


def cross_section(segments, axis: int, height: float) -> np.ndarray | None:
    """[[min, max] along each other axis] of the union of the swept spheres cut at coordinate `axis` = height."""
    others = [k for k in range(3) if k != axis]
    lo, hi = np.full(2, np.inf), np.full(2, -np.inf)
    for a, b, r in segments:
        points = a + np.linspace(0.0, 1.0, 2001)[:, None] * (b - a)
        reach_sq = r * r - (points[:, axis] - height) ** 2
        cut = reach_sq >= 0
        if not cut.any():
            continue
        reach = np.sqrt(reach_sq[cut])
        for i, k in enumerate(others):
            lo[i] = min(lo[i], (points[cut, k] - reach).min())
            hi[i] = max(hi[i], (points[cut, k] + reach).max())
    return None if np.isinf(lo).any() else np.stack([lo, hi], axis=1)


@pytest.mark.parametrize("body", sorted(MESH_EXTENTS))
def test_shapes_follow_the_released_mesh(mjm, body):
    axis_name, table = MESH_EXTENTS[body]
    axis = AXES[axis_name]
    segments = collision_segments(mjm, body)
    worst = []
    for height_mm, mesh in table.items():
        ours = cross_section(segments, axis, height_mm / 1000.0)
        assert ours is not None, f"{body}: no collision shape at {axis_name} = {height_mm} mm, where the mesh is"
        deviation = np.abs(ours * 1000.0 - np.asarray(mesh))
        worst.append((float(deviation.max()), height_mm, np.round(ours * 1000.0, 1).tolist()))
    dev, height_mm, ours = max(worst)
    assert dev <= TOLERANCE_MM[body], (
        f"{body} at {axis_name} = {height_mm} mm: ours {ours} mm, the mesh's {table[height_mm]} mm ({dev:.1f} mm apart)"
    )


@pytest.mark.parametrize("body", ["hip_yaw_link", "shoulder_yaw_link", "wrist_yaw_link"])
def test_right_links_mirror_the_left(mjm, body):
    """The right link's shapes are the left's mirrored in y, so the left's comparison holds for both."""
    left, right = collision_segments(mjm, f"left_{body}"), collision_segments(mjm, f"right_{body}")
    mirror = np.array([1.0, -1.0, 1.0])

    def key(segments):
        return sorted((*sorted((tuple(np.round(a, 6)), tuple(np.round(b, 6)))), round(r, 6)) for a, b, r in segments)

    assert key(right) == key([(a * mirror, b * mirror, r) for a, b, r in left])
