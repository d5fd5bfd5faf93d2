"""The choice of MuJoCo's offscreen GL backend, and what play.py / evaluate.py do when there is none."""

from __future__ import annotations

import os
import re
import subprocess
import sys

import pytest
import torch

from sts_gym.scripts.evaluate import main as evaluate_main
from sts_gym.utils import render
from sts_gym.utils.cli import exit_on_user_error
from sts_gym.utils.run_folders import STS_GYM_ROOT_DIR

# Run first in a fresh interpreter: makes libOSMesa and libEGL fail to load, as on a machine without them.
HIDE_GL_LIBRARIES = """
import ctypes, os, re
os.environ.pop("MUJOCO_GL", None)
os.environ.pop("PYOPENGL_PLATFORM", None)
_load = ctypes.CDLL.__init__
def _load_without_gl(self, name, *args, **kwargs):
    if name and re.search(r"OSMesa|EGL", os.path.basename(str(name))):
        raise OSError(f"{name}: cannot open shared object file: No such file or directory")
    _load(self, name, *args, **kwargs)
ctypes.CDLL.__init__ = _load_without_gl
"""


def _python(code: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": STS_GYM_ROOT_DIR}
    return subprocess.run(
        [sys.executable, "-c", HIDE_GL_LIBRARIES + code],
        capture_output=True,
        text=True,
        env=env,
        cwd=STS_GYM_ROOT_DIR,
        timeout=900,
    )


def test_without_gl_libraries_no_backend_is_chosen_and_mujoco_imports():
    proc = _python(
        "from sts_gym.utils.render import select_gl_backend\n"
        "print('backend', select_gl_backend())\n"
        "import mujoco\n"
        "print('MUJOCO_GL', os.environ.get('MUJOCO_GL'))\n"
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == ["backend", "None", "MUJOCO_GL", "None"]


def test_play_without_gl_is_one_line_with_the_fix():
    proc = _python(
        "import runpy, sys\n"
        "sys.argv = ['play.py', '--task=g1_sts', '--device', 'cpu']\n"
        "runpy.run_module('sts_gym.scripts.play', run_name='__main__')\n"
    )
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    line = proc.stderr.strip().splitlines()[-1]
    assert line.startswith("error: no offscreen OpenGL for rendering")
    assert "apt-get install libosmesa6" in line and line.endswith("or pass --no-video")


def test_evaluate_figures_without_gl_stops_before_the_rollout(monkeypatch, capsys):
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    with pytest.raises(SystemExit) as e:
        evaluate_main(["--device", "cpu", "--lanes", "1", "--resets", "1", "--steps", "2", "--figures"])
    assert e.value.code == 2
    line = capsys.readouterr().err.strip().splitlines()[-1]
    assert line.startswith("error: no offscreen OpenGL") and line.endswith("or drop --figures")


@pytest.fixture
def loadable(monkeypatch):
    """Pretend only the named libraries load; MUJOCO_GL and PYOPENGL_PLATFORM unset (restored afterwards)."""
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    monkeypatch.delenv("PYOPENGL_PLATFORM", raising=False)

    def only(*names: str) -> None:
        monkeypatch.setattr(render, "library_loads", lambda name: name in names)

    return only


@pytest.mark.parametrize(
    "gpu, libraries, backend",
    [
        (True, ("EGL", "OpenGL", "OSMesa"), "egl"),
        (True, ("OSMesa", "GL"), "osmesa"),  # a GPU machine without libEGL
        (True, ("EGL", "OSMesa"), "osmesa"),  # EGL needs libOpenGL or libGL too
        (False, ("EGL", "GL", "OSMesa"), "osmesa"),
        (False, ("EGL", "GL"), "egl"),
        (False, (), None),
    ],
)
def test_a_backend_is_chosen_only_if_its_libraries_load(loadable, monkeypatch, gpu, libraries, backend):
    loadable(*libraries)
    monkeypatch.setattr(torch.cuda, "is_available", lambda: gpu)
    assert render.select_gl_backend() == backend
    assert os.environ.get("MUJOCO_GL") == backend and os.environ.get("PYOPENGL_PLATFORM") == backend


def test_the_users_mujoco_gl_wins(loadable, monkeypatch):
    loadable("EGL", "OpenGL")
    monkeypatch.setenv("MUJOCO_GL", "egl")
    assert render.select_gl_backend() == "egl"
    assert os.environ["PYOPENGL_PLATFORM"] == "egl"
    assert render.require_offscreen_gl(instead="pass --no-video") == "egl"


@pytest.mark.parametrize(
    "backend, fault",
    [
        ("osmesa", "MUJOCO_GL=osmesa cannot render here: libOSMesa not found; install OSMesa"),
        ("egl", "MUJOCO_GL=egl cannot render here: libEGL and libOpenGL or libGL not found; install OSMesa"),
        ("glfw", "MUJOCO_GL=glfw needs a display and there is none (DISPLAY is unset)"),
    ],
)
def test_a_users_mujoco_gl_that_cannot_render_here_is_one_line(loadable, monkeypatch, backend, fault):
    loadable()
    monkeypatch.setenv("MUJOCO_GL", backend)
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert render.select_gl_backend() == backend  # the user's choice stands
    with pytest.raises(render.GLBackendError, match=rf"^{re.escape(fault)}.*; or pass --no-video$"):
        render.require_offscreen_gl(instead="pass --no-video")


def test_play_checks_the_users_mujoco_gl_before_the_rollout_and_the_exports(loadable, monkeypatch, tmp_path, capsys):
    """It used to fail only when the video was rendered, after the rollout, the exports written."""
    from sts_gym.scripts import play as play_script
    from sts_gym.utils.task_registry import task_registry

    loadable()
    monkeypatch.setenv("MUJOCO_GL", "osmesa")
    monkeypatch.setattr(task_registry, "build_env", lambda *a, **k: pytest.fail("an env was built"))
    with pytest.raises(SystemExit) as e:
        with exit_on_user_error():
            play_script.play(play_script.parse_args(["--task=g1_sts", "--device", "cpu", "--out", str(tmp_path)]))
    assert e.value.code == 2 and not list(tmp_path.iterdir())
    line = capsys.readouterr().err.strip().splitlines()[-1]
    assert line.startswith("error: MUJOCO_GL=osmesa cannot render here: libOSMesa not found") and line.endswith(
        "or pass --no-video"
    )


def test_library_loads_tells_a_present_library_from_a_missing_one():
    assert render.library_loads("c")  # libc.so.6
    assert not render.library_loads("sts_gym_no_such_library")
