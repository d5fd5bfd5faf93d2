"""play.py's interactive viewer: MuJoCo's passive viewer (`mujoco.viewer.launch_passive`) on one world of the
batched rollout, paced to real time.

The batched simulator (MuJoCo Warp or C) steps every world; each control step the viewer's own mjData gets world
0's qpos / qvel (and its seat's height) and is drawn. The passive viewer's keys and mouse work as in MuJoCo's
`simulate` (mouse drags rotate / move / zoom the camera, a left double-click selects a body, Ctrl + a right
double-click tracks it, Esc frees the camera, Tab / Shift+Tab show the side panels, hidden at the start); its
simulation keys do not reach a passive viewer, so the rollout takes its own:

    Space        pause / resume the policy (the rollout's clock stops while paused)
    Right arrow  while paused: one control step

Closing the window ends the rollout.
"""

from __future__ import annotations

import copy
import os
import threading
import time

from sts_gym.utils.errors import UserError

KEY_SPACE = 32  # GLFW key codes, as the viewer's key_callback receives them
KEY_RIGHT = 262
MAX_LAG_S = 0.1  # further behind real time than this (a slow step), the clock restarts instead of catching up


def display_available() -> bool:
    """Whether there is a display to open a window on (X11's DISPLAY or Wayland's WAYLAND_DISPLAY)."""
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


class ViewerError(UserError, RuntimeError):
    """The viewer could not open; the message is one line that says how to go on (--headless)."""


def require_gl_window() -> None:
    """ViewerError unless GLFW opens an OpenGL window here: `launch_passive` opens its window on a thread of its
    own and, where that fails, never returns; this tries a hidden one first."""
    import warnings

    import glfw

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the glfw package warns of each GLFW error; the message says it once
        window = glfw.create_window(16, 16, "sts_gym", None, None) if _hidden_window_hints(glfw) else None
    if not window:
        where = os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
        raise ViewerError(
            f"MuJoCo's viewer cannot open an OpenGL window on display {where!r} (GLFW: "
            f"{glfw.get_error()[1] or b'no window'!r}); on X11 it needs GLX (Debian/Ubuntu: apt-get install "
            "libgl1-mesa-dri libglx-mesa0); or pass --headless to write the MP4"
        )
    glfw.destroy_window(window)


def _hidden_window_hints(glfw) -> bool:
    if not glfw.init():
        return False
    glfw.default_window_hints()
    glfw.window_hint(glfw.VISIBLE, glfw.FALSE)
    return True


class ViewerKeys:
    """The rollout's keys: Space toggles `paused`; Right arrow while paused asks for one control step. Called on
    the viewer's thread; the rollout reads it on its own."""

    def __init__(self) -> None:
        self.paused = False
        self.steps_requested = 0

    def __call__(self, key: int) -> None:
        if key == KEY_SPACE:
            self.paused = not self.paused
            self.steps_requested = 0
        elif key == KEY_RIGHT and self.paused:
            self.steps_requested += 1


class RolloutViewer:
    """A passive MuJoCo viewer on world `world` of `env` (a Humanoid), for a rollout loop: `wait_for_step()` (False
    once the window is closed) before each `env.step`, `show()` after it, `close()` at the end."""

    _paused_shown = False  # whether the "Paused" overlay is up

    def __init__(self, env, world: int = 0, poll_s: float = 0.01):
        try:
            import mujoco
            import mujoco.viewer
        except (ImportError, RuntimeError) as e:  # no glfw package, or no GLFW library
            raise ViewerError(f"MuJoCo's viewer needs GLFW ({' '.join(str(e).split())}); or pass --headless") from e
        require_gl_window()
        self._mujoco = mujoco
        self.env, self.world, self.dt, self.poll_s = env, world, float(env.dt), poll_s
        self.model = copy.deepcopy(env.mj_model)  # the seat moves here, never in the env's model
        self.data = mujoco.MjData(self.model)
        self.keys = ViewerKeys()
        self._copy_state()
        before = set(threading.enumerate())
        try:
            self.handle = mujoco.viewer.launch_passive(
                self.model, self.data, key_callback=self.keys, show_left_ui=False, show_right_ui=False
            )
        except Exception as e:  # GLFW could not open a window (no display server, no GLX)
            raise ViewerError(
                f"MuJoCo's viewer could not open a window on {os.environ.get('DISPLAY') or 'the display'} "
                f"({' '.join(str(e).split())}); pass --headless to write the MP4 instead"
            ) from e
        self._threads = [t for t in threading.enumerate() if t not in before]  # the viewer's window thread
        root = next((b for b in range(1, self.model.nbody) if self.model.body_jntnum[b]), 1)
        with self.handle.lock():  # the scene's side view, following the robot
            cam = self.handle.cam
            cam.type = mujoco.mjtCamera.mjCAMERA_TRACKING
            cam.trackbodyid = root
            cam.distance, cam.azimuth, cam.elevation = 3.0, 90.0, -10.0
        self.handle.sync()
        self._deadline = time.perf_counter()
        print(
            f"[play] viewer: world {world} of {env.num_envs} in real time; Space pauses, Right arrow steps while "
            "paused, closing the window ends the rollout"
        )

    def is_running(self) -> bool:
        return self.handle.is_running()

    def wait_for_step(self) -> bool:
        """Block until the next control step is due: one dt of wall-clock time after the last, or a step key while
        paused. False once the window is closed."""
        if self.keys.paused:
            self._say_paused(True)
        while self.keys.paused:
            if not self.is_running():
                return False
            if self.keys.steps_requested > 0:
                self.keys.steps_requested -= 1
                self._deadline = time.perf_counter()
                return True
            time.sleep(self.poll_s)
            self._deadline = time.perf_counter()  # resuming starts the clock afresh
        self._say_paused(False)
        self._deadline += self.dt
        lag = time.perf_counter() - self._deadline
        if lag > MAX_LAG_S:
            self._deadline += lag
        elif lag < 0:
            time.sleep(-lag)
        return self.is_running()

    def _say_paused(self, paused: bool) -> None:
        if paused == self._paused_shown:
            return
        self._paused_shown = paused
        if paused:
            self.handle.set_texts((None, None, "Paused", "Space: resume, Right arrow: one step"))
        else:
            self.handle.clear_texts()

    def _copy_state(self) -> None:
        m, d, sim = self.model, self.data, self.env.sim
        video_seat = getattr(self.env, "video_seat", None)  # a task with a seat per world (G1Sts) places it
        seat = None if video_seat is None else video_seat(self.world)
        if seat is not None:
            geom, top = seat
            m.geom_pos[geom, 2] = top - m.geom_size[geom, 2]
        d.qpos[:] = sim.qpos[self.world].detach().cpu().numpy()
        d.qvel[:] = sim.qvel[self.world].detach().cpu().numpy()
        d.time = self.dt * float(self.env.episode_length_buf[self.world])  # the episode clock
        self._mujoco.mj_forward(m, d)

    def show(self) -> None:
        """Draw the world's current state (the batched simulator's torch state, copied into the viewer's)."""
        with self.handle.lock():
            self._copy_state()
        self.handle.sync()

    def close(self, timeout_s: float = 10.0) -> None:
        """Close the window (unless closed already) and wait for the viewer's thread to tear it down, so that the
        process can exit (GLFW is terminated at exit)."""
        if self.handle.is_running():
            self.handle.close()
        for t in self._threads:
            t.join(timeout=timeout_s)
