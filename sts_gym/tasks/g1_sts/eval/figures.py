"""Figures of one evaluated rollout, as in the paper: pitch-joint torques and angles over the rise (Fig. 3), the
COP locus from the seat to the foot-support centroid (Fig. 4), a sagittal stop-motion strip and an MP4.

Input: an `EvalResult` from `evaluator.evaluate(..., trace="lanes")` (or "all"): its `trace` holds the per-step
time series of the traced trials. Rendering uses `RolloutRenderer` (MuJoCo's offscreen renderer; call
`sts_gym.utils.render.select_gl_backend()` before mujoco is first imported).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from sts_gym.envs.mdp.cop import support_hull_polygon

SEAT_OFF_FORCE = 1.0  # N: the seat counts as unloaded below this
PITCH_JOINTS = ("hip_pitch", "knee", "ankle_pitch")
SEAT_LOAD = 8  # index of the seat load in the env's touch forces (8 sole corners first)


# ==============================================================================================================
# Picking and cutting a trial
# ==============================================================================================================


def representative_trial(result) -> int:
    """Position (in `result.trace_envs`) of a traced trial to show: the first balanced success, else the one
    that lasted longest."""
    if not result.trace_envs:
        raise ValueError("the result has no traced trials: evaluate with trace='lanes' or trace='all'")
    envs = result.trace_envs
    for k, e in enumerate(envs):
        if bool(result.success[e]):
            return k
    return int(np.argmax([int(result.steps[e]) for e in envs]))


def trial_series(result, k: int) -> dict[str, np.ndarray]:
    """Time series of traced trial k, cut to its own steps (up to its termination or time-out)."""
    env = result.trace_envs[k]
    n = int(result.steps[env])
    return {name: v[:n, k].numpy() for name, v in result.trace.items()}


def seat_off_step(touch_force: np.ndarray, threshold: float = SEAT_OFF_FORCE) -> int | None:
    """First step at which the pelvis touch force drops below `threshold` (after carrying load), or None."""
    f = touch_force[:, SEAT_LOAD]
    loaded = np.flatnonzero(f >= threshold)
    if loaded.size == 0:
        return None
    off = np.flatnonzero(f[loaded[0] :] < threshold)
    return None if off.size == 0 else int(loaded[0] + off[0])


def rise_step(head: np.ndarray, h0: float, h_stand: float, fraction: float = 0.9) -> int | None:
    """First step with rise fraction (h - h0) / (h_stand - h0) >= `fraction`, or None."""
    rho = (head - h0) / max(h_stand - h0, 1e-6)
    hit = np.flatnonzero(rho >= fraction)
    return None if hit.size == 0 else int(hit[0])


# ==============================================================================================================
# Plots
# ==============================================================================================================


def _markers(ax, t_off: float | None, t_rise: float | None) -> None:
    if t_off is not None:
        ax.axvline(t_off, color="red", lw=1.2, label=f"seat-off ({t_off:.2f} s)")
    if t_rise is not None:
        ax.axvline(t_rise, color="green", lw=1.2, ls="--", label=f"90% rise ({t_rise:.2f} s)")


def plot_pitch_joints(
    series: dict, joint_names: list[str], dt: float, h0: float, h_stand: float, path: str | Path, extra_s: float = 1.5
) -> Path:
    """Fig. 3: pitch-joint torques (applied) and angles over the rise, seat-off and 90%-rise lines."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    off, rise = seat_off_step(series["touch_force"]), rise_step(series["head_height"], h0, h_stand)
    n = len(series["head_height"])
    end = n if rise is None else min(n, rise + int(round(extra_s / dt)))
    t = (np.arange(end) + 1) * dt
    picks = []  # (label, index, colour, style)
    colours = ("tab:blue", "tab:orange", "tab:purple", "tab:brown")
    for c, j in enumerate(PITCH_JOINTS):
        for side, ls in (("left", "-"), ("right", ":")):
            name = f"{side}_{j}_joint"
            if name in joint_names:
                picks.append((f"{side} {j.replace('_', ' ')}", joint_names.index(name), colours[c], ls))
    if "waist_pitch_joint" in joint_names:
        picks.append(("waist pitch", joint_names.index("waist_pitch_joint"), colours[3], "-"))

    fig, axes = plt.subplots(1, 2, figsize=(12, 4), constrained_layout=True)
    for ax, key, ylabel, title in (
        (axes[0], "applied_torques", "torque (N m)", "(a) pitch joint torques"),
        (axes[1], "dof_pos", "angle (rad)", "(b) pitch joint angles"),
    ):
        for label, i, c, ls in picks:
            ax.plot(t, series[key][:end, i], color=c, ls=ls, lw=1.3, label=label)
        _markers(ax, None if off is None else (off + 1) * dt, None if rise is None else (rise + 1) * dt)
        ax.set_xlabel("time (s)")
        ax.set_ylabel(ylabel)
        ax.set_title(title)
        ax.grid(alpha=0.3)
    axes[1].legend(fontsize=7, ncol=2, loc="best")
    path = Path(path)
    fig.savefig(path, dpi=150)
    plt.close(fig)
    return path


def plot_cop_locus(series: dict, dt: float, path: str | Path) -> Path:
    """Fig. 4: the COP path from the seat contact to the centroid of the final foot-only support polygon."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cop = series["cop"]
    n = len(cop)
    t = (np.arange(n) + 1) * dt
    corners = series["touch_pos"][-1, :8, :2]
    contact = series["foot_corner_contact"][-1].astype(bool)
    fig, ax = plt.subplots(figsize=(6, 5), constrained_layout=True)
    hull = support_hull_polygon(torch.as_tensor(corners, dtype=torch.float64), torch.as_tensor(contact)).numpy()
    if len(hull) >= 3:
        ax.fill(hull[:, 0], hull[:, 1], color="tab:green", alpha=0.15, label="foot support polygon (final)")
        ax.plot(*np.vstack([hull, hull[:1]]).T, color="tab:green", lw=1)
    ax.scatter(corners[:, 0], corners[:, 1], s=12, c=np.where(contact, "tab:green", "lightgray"), zorder=3)
    sc = ax.scatter(cop[:, 0], cop[:, 1], c=t, cmap="viridis", s=6, zorder=4)
    fig.colorbar(sc, ax=ax, label="time (s)")
    ax.plot(cop[0, 0], cop[0, 1], "o", ms=16, mfc="none", mec="red", mew=2, zorder=5, label="start (seated)")
    seat = series["touch_pos"][0, SEAT_LOAD, :2]
    ax.plot(seat[0], seat[1], "s", color="saddlebrown", ms=6, zorder=5, label="seat load point")
    off = seat_off_step(series["touch_force"])
    if off is not None:
        ax.plot(
            cop[off, 0],
            cop[off, 1],
            "x",
            color="red",
            ms=9,
            mew=2,
            zorder=6,
            label=f"seat-off ({(off + 1) * dt:.2f} s)",
        )
    c = series["hull_centroid"][-1]
    ax.plot(c[0], c[1], "*", color="black", ms=14, zorder=6, label="support centroid (final)")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m, forward)")
    ax.set_ylabel("y (m, left)")
    ax.set_title("COP locus: seat to foot support")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="best")
    path = Path(path)
    fig.savefig(path, dpi=150)
    plt.close(fig)
    return path


# ==============================================================================================================
# Rendering
# ==============================================================================================================


def stop_motion(
    mjm,
    seat_geom: int,
    qpos: np.ndarray,
    seat_top: float,
    steps: list[int],
    dt: float,
    path: str | Path,
    width: int = 360,
    height: int = 480,
    keep_rows: float = 0.7,
) -> Path:
    """Sagittal frames at `steps`, side by side with their times, as one PNG (the bare floor in the bottom
    1 - `keep_rows` of each frame is cropped)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from sts_gym.utils.render import RolloutRenderer

    r = RolloutRenderer(mjm, seat_geom, width=width, height=height)
    try:
        frames = [r.frame(qpos[s], seat_top)[: int(keep_rows * height)] for s in steps]
    finally:
        r.close()
    fig, axes = plt.subplots(1, len(frames), figsize=(1.6 * len(frames), 1.7), constrained_layout=True)
    for ax, f, s in zip(np.atleast_1d(axes), frames, steps):
        ax.imshow(f)
        ax.set_title(f"t = {(s + 1) * dt:.1f} s", fontsize=8)
        ax.axis("off")
    path = Path(path)
    fig.savefig(path, dpi=200)
    plt.close(fig)
    return path


def rollout_video(
    mjm,
    seat_geom: int,
    qpos: np.ndarray,
    seat_top: float,
    dt: float,
    path: str | Path,
    seconds: float | None = 8.0,
    width: int = 640,
    height: int = 360,
) -> Path:
    """MP4 of the rollout at the control rate (the first `seconds`; None = all of it)."""
    from sts_gym.utils.render import RolloutRenderer, write_video

    n = len(qpos) if seconds is None else min(len(qpos), int(round(seconds / dt)))
    r = RolloutRenderer(mjm, seat_geom, width=width, height=height)
    try:
        frames = [r.frame(qpos[s], seat_top) for s in range(n)]
    finally:
        r.close()
    path = Path(path)
    write_video(str(path), frames, fps=int(round(1.0 / dt)))
    return path


def make_figures(
    result, out_dir: str | Path, video: bool = True, frames: int = 6, video_seconds: float | None = 8.0
) -> dict:
    """All figures of the representative traced trial into `out_dir`; returns {name: path, "trial": {...}}."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    info = result.env_info
    k = representative_trial(result)
    env = result.trace_envs[k]
    s = trial_series(result, k)
    dt, h_stand, h0 = info["dt"], info["h_stand"], float(info["h0"][env])
    seat_top = float(result.seat_height[env])
    paths = {
        "pitch_joints": plot_pitch_joints(s, info["joint_names"], dt, h0, h_stand, out / "pitch_joints.png"),
        "cop_locus": plot_cop_locus(s, dt, out / "cop_locus.png"),
    }
    n = len(s["head_height"])
    rise = rise_step(s["head_height"], h0, h_stand)
    last = n - 1 if rise is None else min(n - 1, rise + int(round(0.5 / dt)))
    picks = sorted({int(round(x)) for x in np.linspace(0, last, max(frames, 2))})
    paths["stop_motion"] = stop_motion(
        info["mj_model"], info["seat_geom"], s["qpos"], seat_top, picks, dt, out / "stop_motion.png"
    )
    if video:
        paths["video"] = rollout_video(
            info["mj_model"], info["seat_geom"], s["qpos"], seat_top, dt, out / "rollout.mp4", seconds=video_seconds
        )
    summary = {
        "trial": int(env),
        "lane": int(result.lane[env]),
        "success": bool(result.success[env]),
        "seat_off_s": None if seat_off_step(s["touch_force"]) is None else (seat_off_step(s["touch_force"]) + 1) * dt,
        "rise90_s": None if rise is None else (rise + 1) * dt,
    }
    return {**{k: str(v) for k, v in paths.items()}, "trial": summary}
