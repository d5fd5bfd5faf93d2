"""MuJoCo writes no MUJOCO_LOG.TXT into the folder a script runs from."""

from __future__ import annotations

import mujoco


def test_mujoco_writes_no_log_file_into_the_working_folder(tmp_path, monkeypatch):
    """MuJoCo's warnings (here: a NaN state) go to the console only, once the package's simulator is imported."""
    import sts_gym.sim  # noqa: F401

    monkeypatch.chdir(tmp_path)
    m = mujoco.MjModel.from_xml_string(
        "<mujoco><worldbody><body><freejoint/><geom size='.1'/></body></worldbody></mujoco>"
    )
    d = mujoco.MjData(m)
    d.qpos[0] = float("nan")
    mujoco.mj_step(m, d)
    assert d.warning[mujoco.mjtWarning.mjWARN_BADQPOS].number == 1 and not list(tmp_path.iterdir())
