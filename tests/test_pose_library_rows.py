"""A pose library whose rows are finite but wrong (a zero quaternion, a robot 5 m up, head heights that are not the
rows') is refused on load, naming the file, the fault and the command that regenerates it."""

from __future__ import annotations

import re

import mujoco
import pytest

from sts_gym.tasks.g1_sts import constants
from sts_gym.tasks.g1_sts.poses import generator, library


@pytest.fixture(scope="module")
def mjm():
    return mujoco.MjModel.from_xml_path(str(library.default_model_path()))


@pytest.fixture(scope="module")
def small(mjm):
    """A small library generated here (2 lanes x 4 poses)."""
    return generator.generate([constants.LANE0_SEAT_TOP, 0.36], poses_per_lane=4, seed=5, workers=1, progress=False)


def _changed(small: dict, name: str, pose: int, columns: slice | None, value) -> dict:
    """The library with entries of one pose of array `name` set to `value` (`columns`: of its row; None: 1-D)."""
    array = small[name].copy()
    array[pose if columns is None else (pose, columns)] = value
    return {**small, name: array}


@pytest.mark.parametrize(
    "change, fault",
    [
        (
            lambda s: _changed(s, "seated_qpos", 5, slice(3, 7), 0.0),
            r"seated_qpos holds a quaternion of norm 0\.000 \(joint 'floating_base'\) in pose 5 \(1 poses in "
            r"all\), not a unit one",
        ),
        (
            lambda s: _changed(s, "standing_qpos", 1, slice(3, 7), [0.5, 0.5, 0.5, 0.0]),
            r"standing_qpos holds a quaternion of norm 0\.866 \(joint 'floating_base'\) in pose 1 ",
        ),
        (
            lambda s: _changed(s, "seated_qpos", 2, slice(2, 3), 5.0),
            r"seated_qpos puts the robot's root 5\.000 m up in pose 2 \(1 poses in all\), outside the plausible "
            r"0\.00-2\.65 m",
        ),
        (
            lambda s: _changed(s, "seated_qpos", 3, slice(2, 3), 1.0),  # a plausible height, but not its head's
            r"head_height_seated 0\.\d{3} m of pose 3 is not its row's: forward kinematics of seated_qpos puts the "
            r"head 1\.\d{3} m up",
        ),
        (
            lambda s: _changed(s, "head_height_standing", 7, None, 1.1),
            r"head_height_standing 1\.100 m of pose 7 is not its row's: forward kinematics of standing_qpos puts the "
            r"head 1\.\d{3} m up",
        ),
    ],
)
def test_rows_that_are_finite_but_wrong_are_refused(small, mjm, tmp_path, change, fault):
    path = generator.save_library(change(small), tmp_path / "rows.npz")
    with pytest.raises(library.PoseLibraryError) as e:
        library.PoseLibrary.load(path, mjm)
    assert re.match(rf"pose library {re.escape(str(path))} is corrupt: {fault}", str(e.value))
    assert str(e.value).endswith(
        "regenerate it with `python sts_gym/tasks/g1_sts/scripts/make_pose_library.py` "
        "(--force replaces the shipped one)"
    )


def test_the_generated_and_the_shipped_rows_pass(small, mjm):
    """Every shipped row's quaternions and root, and its sampled head heights, are within the tolerances."""
    arrays, _ = library.read_library_file(library.default_library_path())
    assert library._rows_problem(arrays, mjm) is None and library._rows_problem(small, mjm) is None
