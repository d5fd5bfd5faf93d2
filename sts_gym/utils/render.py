"""Offscreen rendering of rollouts with MuJoCo's renderer (EGL where there is a GPU, OSMesa on CPU)."""

from __future__ import annotations

import ctypes
import os

from sts_gym.utils.errors import UserError

# The shared libraries each offscreen backend needs, as PyOpenGL loads them: every group must have one that loads.
BACKEND_LIBRARIES: dict[str, tuple[tuple[str, ...], ...]] = {
    "egl": (("EGL",), ("OpenGL", "GL")),
    "osmesa": (("OSMesa",),),
}

INSTALL_HINT = (
    "install OSMesa (Debian/Ubuntu: apt-get install libosmesa6), or on an NVIDIA GPU machine the driver's EGL "
    "library (libEGL.so.1), or set MUJOCO_GL to a backend that works here"
)


class GLBackendError(UserError, RuntimeError):
    """No offscreen OpenGL to render with; the message is one line that says what to install or pass."""


def library_loads(name: str) -> bool:
    """Whether ``lib<name>.so`` (or ``.so.<N>``) can be loaded, trying the file names PyOpenGL tries."""
    for filename in [f"lib{name}.so", *(f"lib{name}.so.{i}" for i in range(9, -1, -1))]:
        try:
            ctypes.CDLL(filename)
        except OSError:
            continue
        return True
    return False


def backend_available(backend: str) -> bool:
    return all(any(library_loads(name) for name in group) for group in BACKEND_LIBRARIES[backend])


def select_gl_backend() -> str | None:
    """Set MUJOCO_GL before mujoco is imported; returns the backend, or None if there is no offscreen one.

    A user's MUJOCO_GL wins. Otherwise EGL with a GPU, OSMesa without, each only if its libraries load, else the
    other one. With neither, MUJOCO_GL stays unset: mujoco then imports fine (an OSMesa or EGL setting whose
    library is missing makes ``import mujoco`` itself fail) and only rendering fails, see `require_offscreen_gl`.
    """
    if "MUJOCO_GL" not in os.environ:
        try:
            import torch

            has_gpu = torch.cuda.is_available()
        except ImportError:
            has_gpu = False
        preferred = ("egl", "osmesa") if has_gpu else ("osmesa", "egl")
        backend = next((b for b in preferred if backend_available(b)), None)
        if backend is None:
            return None
        os.environ["MUJOCO_GL"] = backend
    backend = os.environ["MUJOCO_GL"]
    if backend in BACKEND_LIBRARIES:
        os.environ.setdefault("PYOPENGL_PLATFORM", backend)
    return backend


def require_offscreen_gl(instead: str) -> str:
    """The GL backend `select_gl_backend` chose, or the user's MUJOCO_GL, once it is seen to be usable here;
    GLBackendError naming the fix when there is none, or when the user's names a backend whose libraries do not
    load (EGL, OSMesa) or that has no display to open (GLFW). Called before a rollout that would render.

    ``instead`` says how to go on without rendering (e.g. "pass --no-video").
    """
    backend = os.environ.get("MUJOCO_GL")
    if not backend:
        raise GLBackendError(
            f"no offscreen OpenGL for rendering: neither libOSMesa nor libEGL loads; {INSTALL_HINT}; or {instead}"
        )
    if backend in BACKEND_LIBRARIES and not backend_available(backend):
        needs = " and ".join(" or ".join(f"lib{name}" for name in group) for group in BACKEND_LIBRARIES[backend])
        raise GLBackendError(
            f"MUJOCO_GL={backend} cannot render here: {needs} not found; {INSTALL_HINT} (or unset "
            f"MUJOCO_GL to let the scripts pick one that loads); or {instead}"
        )
    if backend == "glfw" and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise GLBackendError(
            f"MUJOCO_GL=glfw needs a display and there is none (DISPLAY is unset); set MUJOCO_GL to "
            f"egl or osmesa, or unset it; or {instead}"
        )
    return backend


class RolloutRenderer:
    """Renders states of one world (qpos + seat height) from the scene's side camera into frames; with no
    `seat_geom` (a task without a seat), the scene as compiled."""

    def __init__(self, mjm, seat_geom: int | None, width: int = 640, height: int = 360, camera: str = "side"):
        import mujoco

        self._mujoco = mujoco
        self.model = mjm
        self.data = mujoco.MjData(mjm)
        self.seat_geom = seat_geom
        self.camera = camera
        try:
            self.renderer = mujoco.Renderer(mjm, height, width)
        except Exception as e:  # no GL context at all
            raise GLBackendError(
                f"MuJoCo could not open an offscreen GL context with MUJOCO_GL={os.environ.get('MUJOCO_GL')!r} "
                f"({' '.join(str(e).split())}); {INSTALL_HINT}; or render nothing (play.py --no-video, evaluate.py "
                "without --figures)"
            ) from e

    def frame(self, qpos, seat_top: float | None = None):
        m, d = self.model, self.data
        if self.seat_geom is not None:
            if seat_top is None:
                raise ValueError("RolloutRenderer.frame: a renderer with a seat_geom needs seat_top")
            m.geom_pos[self.seat_geom, 2] = seat_top - m.geom_size[self.seat_geom, 2]
        d.qpos[:] = qpos
        self._mujoco.mj_forward(m, d)
        self.renderer.update_scene(d, camera=self.camera)
        return self.renderer.render().copy()

    def close(self) -> None:
        self.renderer.close()


def write_video(path: str, frames, fps: int) -> None:
    import imageio.v2 as imageio

    with imageio.get_writer(path, fps=fps, codec="libx264", quality=7, macro_block_size=8) as w:
        for f in frames:
            w.append_data(f)
