"""play.py's interactive viewer: its keys and real-time clock (no display needed), play.py's choice between the
viewer and the MP4, and MuJoCo's viewer on a rollout of play.py under Xvfb, checked by screenshots of the window.

Run as a script (`python tests/test_viewer.py OUT`), this file is the probe that the Xvfb test starts on the
virtual display: play.py's rollout of the shipped policy, whose viewer takes two screenshots at its 5th control
step (the robot shown, then the robot's geom groups hidden) and then closes the window.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import threading
import time
import types
from pathlib import Path

import numpy as np
import pytest

from sts_gym.utils import viewer as viewer_module
from sts_gym.utils.viewer import KEY_RIGHT, KEY_SPACE, RolloutViewer, ViewerKeys

PROBE_STEPS = 5  # the control step at which the probe screenshots and closes the window
SKIP_EXIT = 77  # the probe's exit status where MuJoCo's viewer cannot open (no GLFW / GLX)


# ---------------------------------------------------------------------------------------------- no display needed
class _Handle:
    def __init__(self) -> None:
        self.running, self.texts = True, None

    def set_texts(self, texts) -> None:
        self.texts = texts

    def clear_texts(self) -> None:
        self.texts = None

    def is_running(self) -> bool:
        return self.running


def _bare_viewer(dt: float = 0.02) -> RolloutViewer:
    """A RolloutViewer's clock and keys without a window (the handle only answers is_running)."""
    v = RolloutViewer.__new__(RolloutViewer)
    v.dt, v.poll_s, v.keys, v.handle = dt, 0.005, ViewerKeys(), _Handle()
    v._deadline = time.perf_counter()
    return v


def test_the_viewer_steps_in_real_time():
    v = _bare_viewer(dt=0.02)
    start = time.perf_counter()
    assert all(v.wait_for_step() for _ in range(10))
    assert 0.19 <= time.perf_counter() - start < 0.5


def test_space_pauses_the_rollout_and_right_arrow_steps_it():
    v = _bare_viewer(dt=0.001)
    v.keys(KEY_SPACE)
    returned = []
    waiter = threading.Thread(target=lambda: returned.append(v.wait_for_step()))
    waiter.start()
    time.sleep(0.2)
    assert not returned, "a paused rollout must not step"
    assert v.handle.texts[2] == "Paused"
    v.keys(KEY_RIGHT)  # one step while paused
    waiter.join(timeout=2)
    assert returned == [True] and v.keys.paused
    waiter = threading.Thread(target=lambda: returned.append(v.wait_for_step()))
    waiter.start()
    time.sleep(0.1)
    assert returned == [True], "one Right arrow is one step"
    v.keys(KEY_SPACE)  # resume
    waiter.join(timeout=2)
    assert returned == [True, True] and v.handle.texts is None
    v.keys(KEY_RIGHT)  # not paused: ignored
    assert v.keys.steps_requested == 0


def test_closing_the_window_ends_the_wait():
    v = _bare_viewer()
    v.keys(KEY_SPACE)
    v.handle.running = False
    assert v.wait_for_step() is False
    v.keys(KEY_SPACE)
    assert v.wait_for_step() is False


@pytest.mark.parametrize(
    ("display", "wayland", "headless", "viewer"),
    [
        (None, None, False, False),
        (":0", None, False, True),
        (None, "wayland-0", False, True),
        (":0", None, True, False),
    ],
)
def test_play_opens_the_viewer_only_with_a_display_and_without_headless(
    monkeypatch, display, wayland, headless, viewer
):
    from sts_gym.scripts import play as play_script

    for name, value in (("DISPLAY", display), ("WAYLAND_DISPLAY", wayland)):
        if value is None:
            monkeypatch.delenv(name, raising=False)
        else:
            monkeypatch.setenv(name, value)
    args = play_script.parse_args(["--headless"] if headless else [])
    assert (not args.headless and viewer_module.display_available()) is viewer


def test_play_help_says_what_headless_does():
    from sts_gym.scripts import play as play_script

    parser_help = subprocess.run(
        [sys.executable, play_script.__file__, "--help"], capture_output=True, text=True, check=True
    ).stdout
    assert "Run without a viewer (play.py writes the MP4 instead" in " ".join(parser_help.split())


def test_a_display_that_cannot_be_opened_is_one_error_line(monkeypatch):
    """A DISPLAY with no server behind it: ViewerError naming --headless, not a viewer thread that never returns."""
    pytest.importorskip("glfw")
    monkeypatch.setenv("DISPLAY", ":12345")
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(viewer_module.ViewerError, match="--headless"):
        RolloutViewer(types.SimpleNamespace(dt=0.02))


def _shipped_or_skip() -> None:
    from sts_gym.utils.policy_io import shipped_checkpoint

    if not shipped_checkpoint("g1_sts").is_file():
        pytest.skip("no shipped g1_sts policy")


def test_play_without_a_display_writes_the_mp4_even_without_headless(monkeypatch, tmp_path, offscreen_gl):
    from sts_gym.scripts import play as play_script

    _shipped_or_skip()
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)

    def no_viewer(*_, **__):
        raise AssertionError("play.py opened the viewer without a display")

    monkeypatch.setattr(play_script, "RolloutViewer", no_viewer)
    args = play_script.parse_args(["--task=g1_sts", "--device", "cpu", "--seconds", "0.1", "--out", str(tmp_path)])
    assert not args.headless
    result = play_script.play(args)
    assert Path(result["video"]).stat().st_size > 0 and Path(result["video"]).parent == tmp_path
    assert (tmp_path / "policy.pt").is_file() and len(result["head_height"]) == 5


# ---------------------------------------------------------------------------------------------- under Xvfb
def read_xwd(data: bytes) -> np.ndarray:
    """(H, W, 3) uint8 RGB of an `xwd` dump of a TrueColor screen of 24 or 32 bits per pixel."""
    header = np.frombuffer(data[:100], dtype=">u4")
    header_size, width, height, byte_order, bits_per_pixel, bytes_per_line, ncolors = (
        int(header[i]) for i in (0, 4, 5, 7, 11, 12, 19)
    )
    if bits_per_pixel not in (24, 32):
        raise ValueError(f"xwd: {bits_per_pixel} bits per pixel, this reader takes 24 or 32")
    n = bits_per_pixel // 8
    start = header_size + 12 * ncolors
    rows = np.frombuffer(data[start : start + height * bytes_per_line], dtype=np.uint8).reshape(height, -1)
    pixels = rows[:, : n * width].reshape(height, width, n)
    return pixels[..., [2, 1, 0]] if byte_order == 0 else pixels[..., [n - 3, n - 2, n - 1]]  # LSB first: B G R


def screenshot() -> np.ndarray:
    return read_xwd(subprocess.run(["xwd", "-root", "-silent"], capture_output=True, check=True).stdout)


def _probe(out: Path) -> None:
    """On the display in DISPLAY: play.py on the shipped policy, its viewer screenshot at step PROBE_STEPS (robot
    shown, robot hidden) and closed there; what it saw goes to out/probe.npz and out/probe.json."""
    from sts_gym.scripts import play as play_script
    from sts_gym.utils.viewer import ViewerError

    seen: dict = {}

    class ProbeViewer(RolloutViewer):
        def __init__(self, env, *a, **kw):
            super().__init__(env, *a, **kw)
            self.shown, self.opened = 0, time.perf_counter()

        def show(self) -> None:
            super().show()
            self.shown += 1
            if self.shown != PROBE_STEPS:
                return
            seen["wall_s"] = time.perf_counter() - self.opened
            seen["world0_qpos"] = bool(np.allclose(self.data.qpos, self.env.sim.qpos[0].cpu().numpy(), atol=1e-6))
            time.sleep(1.0)  # the render thread draws at its refresh rate
            seen["robot"] = screenshot()
            robot_groups = set(self.model.geom_group[self.model.geom_bodyid != 0]) - set(
                self.model.geom_group[self.model.geom_bodyid == 0]
            )
            with self.handle.lock():
                for g in robot_groups:
                    self.handle.opt.geomgroup[g] = 0
            self.handle.sync()
            time.sleep(1.0)
            seen["hidden"] = screenshot()
            self.handle.close()  # what the window's close button does: the rollout ends at its next step

    play_script.RolloutViewer = ProbeViewer
    args = play_script.parse_args(["--task=g1_sts", "--device", "cpu", "--seconds", "1", "--out", str(out)])
    try:
        result = play_script.play(args)
    except ViewerError as e:
        print(f"viewer unavailable: {e}", file=sys.stderr)
        raise SystemExit(SKIP_EXIT) from None
    np.savez(out / "probe.npz", robot=seen.pop("robot"), hidden=seen.pop("hidden"))
    (out / "probe.json").write_text(json.dumps({**seen, **result}))


@pytest.fixture
def xvfb_display():
    """A fresh Xvfb display ':N' (skip where Xvfb or xwd is missing); stopped afterwards."""
    missing = [tool for tool in ("Xvfb", "xwd") if shutil.which(tool) is None]
    if missing:
        pytest.skip(f"{' and '.join(missing)} not installed (apt-get install xvfb x11-apps)")
    read, write = os.pipe()
    server = subprocess.Popen(
        ["Xvfb", "-displayfd", str(write), "-screen", "0", "1024x768x24", "-nolisten", "tcp"],
        pass_fds=(write,),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    os.close(write)
    try:
        with os.fdopen(read) as f:
            number = f.readline().strip()
        if not number:
            pytest.skip("Xvfb did not start")
        yield f":{number}"
    finally:
        server.terminate()
        server.wait(timeout=10)


def test_the_viewer_shows_the_robot_under_xvfb(xvfb_display, tmp_path):
    _shipped_or_skip()
    env = {**os.environ, "DISPLAY": xvfb_display}
    env.pop("WAYLAND_DISPLAY", None)
    probe = subprocess.run(
        [sys.executable, __file__, str(tmp_path)], env=env, capture_output=True, text=True, timeout=120
    )
    if probe.returncode == SKIP_EXIT:
        pytest.skip(probe.stderr.strip().splitlines()[-1])
    assert probe.returncode == 0, probe.stdout[-2000:] + probe.stderr[-4000:]
    assert "[play] viewer: world 0 of 1" in probe.stdout
    seen = json.loads((tmp_path / "probe.json").read_text())
    shots = np.load(tmp_path / "probe.npz")
    robot, hidden = shots["robot"].astype(int), shots["hidden"].astype(int)

    window = robot.any(axis=2)  # the root window is black; the viewer's window is not
    ys, xs = np.nonzero(window)
    assert window.mean() > 0.2, "no viewer window on the screen"
    box = robot[ys.min() : ys.max() + 1, xs.min() : xs.max() + 1]
    assert box.reshape(-1, 3).std(axis=0).max() > 10, "the viewer's window is uniform"
    robot_pixels = np.abs(robot - hidden).max(axis=2) > 30
    share = robot_pixels.sum() / window.sum()
    ry, rx = np.nonzero(robot_pixels)
    print(
        f"window {box.shape[1]}x{box.shape[0]}, robot pixels {share:.1%} of it, centred at "
        f"({rx.mean():.0f}, {ry.mean():.0f})"
    )
    assert share > 0.01, f"the robot covers {share:.2%} of the window"
    centre = np.array([(xs.min() + xs.max()) / 2, (ys.min() + ys.max()) / 2])
    size = np.array([xs.max() - xs.min(), ys.max() - ys.min()])
    assert (np.abs(np.array([rx.mean(), ry.mean()]) - centre) < size / 4).all(), "the robot is not in the middle"

    # play.py: world 0 shown, the rollout ended where the window was closed, exports written, no MP4.
    assert seen["world0_qpos"]
    assert len(seen["head_height"]) == PROBE_STEPS and "video" not in seen
    assert all(Path(p).is_file() for p in seen["exported"])
    assert seen["wall_s"] >= (PROBE_STEPS - 1) * 0.02


if __name__ == "__main__":
    _probe(Path(sys.argv[1]))
