"""Offscreen rendering of rollouts with MuJoCo's renderer (EGL where there is a GPU, OSMesa on CPU)."""

from __future__ import annotations

import os


def select_gl_backend() -> str:
    """Pick MUJOCO_GL before mujoco is imported: EGL with a GPU, OSMesa without; a user's choice wins."""
    if "MUJOCO_GL" not in os.environ:
        try:
            import torch

            has_gpu = torch.cuda.is_available()
        except ImportError:
            has_gpu = False
        os.environ["MUJOCO_GL"] = "egl" if has_gpu else "osmesa"
    os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])
    return os.environ["MUJOCO_GL"]


class RolloutRenderer:
    """Renders states of one world (qpos + seat height) from the scene's side camera into frames."""

    def __init__(self, mjm, seat_geom: int, width: int = 640, height: int = 360, camera: str = "side"):
        import mujoco

        self._mujoco = mujoco
        self.model = mjm
        self.data = mujoco.MjData(mjm)
        self.seat_geom = seat_geom
        self.camera = camera
        try:
            self.renderer = mujoco.Renderer(mjm, height, width)
        except Exception as e:  # no GL context at all
            raise RuntimeError(
                f"MuJoCo could not open an offscreen GL context with MUJOCO_GL={os.environ.get('MUJOCO_GL')!r}: {e}. "
                "On a CPU machine install OSMesa (Debian/Ubuntu: apt-get install libosmesa6) and set MUJOCO_GL=osmesa; "
                "with an NVIDIA GPU use MUJOCO_GL=egl. Or pass --no-video."
            ) from e

    def frame(self, qpos, seat_top: float):
        m, d = self.model, self.data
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
