"""Generate the IK pose library of seated starts and paired standing references for the G1 sit-to-stand task.

Paper Sec. 2.2 ("Randomisation"): joint-space noise on a contact-rich seated pose either clips through the chair
or has to be tiny, so the initial seated states are produced by whole-body inverse kinematics (mink) over the
randomised DOFs (:mod:`~sts_gym.tasks.g1_sts.poses.randomise`)

* the seat height (a small jitter inside each of the eight chair lanes),
* the pelvis position along the seat plane (x, small y), the pelvis pitch and the torso pitch,
* the planar position (and a small toe-out yaw) of each foot, flat on the floor,

with the arms randomised in joint space (free of the seat, the thighs and the body). Each seated pose is paired
with a standing reference of the same stance (same foot placements, upright, knees nearly straight). Every stored
pose is checked with MuJoCo (C) before it is kept: penetration, contacts, self-collision, joint ranges and, for
seated poses, a 0.5 s settle under the PD hold (see :class:`~sts_gym.tasks.g1_sts.poses.worker.PoseWorker`).

Lane 0 is fitted to our model (:func:`~sts_gym.tasks.g1_sts.poses.randomise.fit_lane0_seat_height`): the seat top at
which the robot sits deep, pelvis on the seat, hip-knee line horizontal, shins vertical and feet flat. The other lanes
sit at the paper's offsets above it (figures: ``paper_chair_lanes.offsets_above_lane0_m``).

Regenerate the shipped library (deterministic from the seed, whatever the worker count)::

    python sts_gym/tasks/g1_sts/scripts/make_pose_library.py --force    # ~29.3k poses, 2 workers, over the shipped file

The env reads it with :class:`~sts_gym.tasks.g1_sts.poses.library.PoseLibrary`.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from sts_gym.tasks.g1_sts.constants import FEASIBLE_SEAT_RANGE, H_STAND, LANE0_SEAT_TOP, LANE_OFFSETS
from sts_gym.tasks.g1_sts.poses.library import GENERATOR_VERSION, LIBRARY_FORMAT, load_model, model_fingerprint
from sts_gym.tasks.g1_sts.poses.randomise import sample_params
from sts_gym.tasks.g1_sts.poses.worker import (
    IK_TOL,
    MAX_PENETRATION,
    MIN_FOOT_GEOMS,
    SETTLE_MAX_HEAD_DROP,
    SETTLE_MAX_PELVIS_SHIFT,
    SETTLE_MIN_SEAT_LOAD,
    SETTLE_TIME,
    PoseWorker,
)
from sts_gym.utils.checkpoints import atomic_write
from sts_gym.utils.errors import UserError
from sts_gym.utils.progress import progress_bar

__all__ = [
    "DEFAULT_POSES_PER_LANE",
    "DEFAULT_SEED",
    "SEAT_JITTER",
    "check_seat_heights",
    "default_lane_heights",
    "generate",
    "save_library",
]

SEAT_JITTER = 0.004  # +-4 mm seat-height jitter inside a lane (lanes are >= 10 mm apart: bands never overlap)
DEFAULT_POSES_PER_LANE = 3658  # 8 x 3658 = 29,264 >= the paper's 29,260
DEFAULT_SEED = 0
MAX_ATTEMPTS = 200  # per pose before the height is declared infeasible


def default_lane_heights(lane0: float = LANE0_SEAT_TOP) -> list[float]:
    return [round(lane0 + o, 6) for o in LANE_OFFSETS]


# ==============================================================================================================
# Generation (multiprocessing over chunks; every pose has its own RNG stream, so results do not depend on the
# worker count or the chunking)
# ==============================================================================================================

_CHUNK = 48
_WORKER: PoseWorker | None = None


def _init_worker(mjm_path: str | None) -> None:
    global _WORKER
    _WORKER = PoseWorker(mjm_path)


def _height_key(h: float) -> int:
    return int(round(h * 1e6))


def _pose_rng(seed: int, height: float, index: int) -> np.random.Generator:
    return np.random.default_rng([int(seed), GENERATOR_VERSION, _height_key(height), int(index)])


def _make_pose(w: PoseWorker, seed: int, height: float, index: int, jitter: float, band, rejects: Counter):
    rng = _pose_rng(seed, height, index)
    for _ in range(MAX_ATTEMPTS):
        p = sample_params(rng, height, jitter, band)
        reason, q, qs, extras = w.attempt(p, rng)
        if reason is None:
            return q, qs, p["seat"], extras
        rejects[reason] += 1
    return None


def _run_chunk(task):
    hi, height, start, stop, seed, jitter, band = task
    w = _WORKER
    assert w is not None
    n = stop - start
    nq = w.m.nq
    out = dict(
        seated=np.zeros((n, nq), np.float32),
        standing=np.zeros((n, nq), np.float32),
        seat=np.zeros(n, np.float32),
        head_seated=np.zeros(n, np.float32),
        head_standing=np.zeros(n, np.float32),
        seat_load=np.zeros(n, np.float32),
    )
    rejects: Counter = Counter()
    for k, i in enumerate(range(start, stop)):
        res = _make_pose(w, seed, height, i, jitter, band, rejects)
        if res is None:
            return hi, start, None, rejects
        q, qs, seat, ex = res
        out["seated"][k] = q
        out["standing"][k] = qs
        out["seat"][k] = seat
        out["head_seated"][k] = ex["head_seated"]
        out["head_standing"][k] = ex["head_standing"]
        out["seat_load"][k] = ex["seat_load"]
    return hi, start, out, rejects


class InfeasibleSeatError(UserError, ValueError):
    """A seat height the robot cannot sit on; the message gives the feasible range."""


def _infeasible(height: float, why: str) -> InfeasibleSeatError:
    lo, hi = FEASIBLE_SEAT_RANGE
    return InfeasibleSeatError(
        f"seat height {height:.4f} m: the robot cannot sit on it ({why}); feasible seat tops are "
        f"{lo:.2f}-{hi:.2f} m for this model (lane 0 = {LANE0_SEAT_TOP:.4f} m)"
    )


def check_seat_heights(seat_heights, jitter: float = SEAT_JITTER, mjm_path=None, worker: PoseWorker | None = None):
    """InfeasibleSeatError (a ValueError, with the feasible range) for heights the robot cannot sit on; returns the
    sphere-x bands."""
    heights = [float(h) for h in seat_heights]
    if not heights:
        raise ValueError("seat_heights is empty")
    lo, hi = FEASIBLE_SEAT_RANGE
    for h in heights:
        if not (math.isfinite(h) and lo <= h - jitter and h + jitter <= hi):
            raise _infeasible(h, "outside the feasible range, jitter included")
    w = worker or PoseWorker(mjm_path)
    bands = []
    for h in heights:
        band = w.calibrate(h, jitter)
        if band is None:
            raise _infeasible(h, "the thighs cannot clear the seat with the pelvis on it")
        # Pilot: a few candidates (own RNG stream, not part of the library) must yield a valid pose.
        rng = np.random.default_rng([7919, _height_key(h)])
        for _ in range(12):
            if w.attempt(sample_params(rng, h, jitter, band), rng)[0] is None:
                break
        else:
            raise _infeasible(h, "no valid seated pose in the pilot draws")
        bands.append(band)
    return bands


def generate(
    seat_heights: list[float] | None = None,
    poses_per_lane: int = DEFAULT_POSES_PER_LANE,
    seed: int = DEFAULT_SEED,
    workers: int = 2,
    mjm_path: str | Path | None = None,
    progress: bool | None = None,
    seat_jitter: float = SEAT_JITTER,
) -> dict[str, Any]:
    """Generate ``poses_per_lane`` validated seated poses (+ paired standing references) per seat height.

    ``seat_heights`` are nominal seat tops (default: fitted lane 0 + the paper's offsets); each pose's seat is the
    nominal height + U(-seat_jitter, seat_jitter). Any height in ``FEASIBLE_SEAT_RANGE`` works (unseen chairs
    for evaluation: e.g. ``generate([0.31, 0.42], 64, seed=1, seat_jitter=0.0)``); others raise ValueError
    before any work. Deterministic: same arguments -> bitwise-identical arrays, whatever ``workers``.
    ``progress``: a bar of the poses done (None: only when stdout is a terminal, see `progress_bar`).

    Returns a dict of numpy arrays (``seated_qpos``, ``standing_qpos`` (P, nq) float32, ``lane`` (P,) int64,
    ``seat_height``, ``head_height_seated``, ``head_height_standing``, ``seat_load`` (P,) float32) and ``meta``.
    """
    t0 = time.time()
    heights = default_lane_heights() if seat_heights is None else [float(h) for h in seat_heights]
    poses_per_lane = int(poses_per_lane)
    if poses_per_lane < 1:
        raise ValueError("poses_per_lane must be >= 1")
    mjm = load_model(mjm_path)
    worker = PoseWorker(mjm_path)
    bands = check_seat_heights(heights, seat_jitter, worker=worker)
    tasks = [
        (hi, h, s, min(s + _CHUNK, poses_per_lane), int(seed), float(seat_jitter), bands[hi])
        for hi, h in enumerate(heights)
        for s in range(0, poses_per_lane, _CHUNK)
    ]
    P = poses_per_lane * len(heights)
    nq = mjm.nq
    arrays = dict(
        seated_qpos=np.zeros((P, nq), np.float32),
        standing_qpos=np.zeros((P, nq), np.float32),
        lane=np.repeat(np.arange(len(heights), dtype=np.int64), poses_per_lane),
        seat_height=np.zeros(P, np.float32),
        head_height_seated=np.zeros(P, np.float32),
        head_height_standing=np.zeros(P, np.float32),
        seat_load=np.zeros(P, np.float32),
    )
    rejects = [Counter() for _ in heights]
    bar = progress_bar(total=P, desc="pose library", unit="pose", show=progress, smoothing=0.05)

    def collect(res):
        hi, start, out, rej = res
        rejects[hi].update(rej)
        if out is None:
            raise _infeasible(heights[hi], f"a pose needed more than {MAX_ATTEMPTS} candidates")
        sl = slice(hi * poses_per_lane + start, hi * poses_per_lane + start + len(out["seat"]))
        arrays["seated_qpos"][sl] = out["seated"]
        arrays["standing_qpos"][sl] = out["standing"]
        arrays["seat_height"][sl] = out["seat"]
        arrays["head_height_seated"][sl] = out["head_seated"]
        arrays["head_height_standing"][sl] = out["head_standing"]
        arrays["seat_load"][sl] = out["seat_load"]
        bar.update(len(out["seat"]))

    workers = max(1, int(workers))
    try:
        if workers == 1:
            global _WORKER
            prev, _WORKER = _WORKER, worker
            try:
                for t in tasks:
                    collect(_run_chunk(t))
            finally:
                _WORKER = prev
        else:
            import multiprocessing as mp

            # fork where there is one (works from any caller, e.g. a REPL or pytest; the children only run
            # MuJoCo/mink/numpy, never torch or CUDA); spawn elsewhere.
            ctx = mp.get_context("fork" if "fork" in mp.get_all_start_methods() else "spawn")
            env_keep = {k: os.environ.get(k) for k in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")}
            os.environ.update({k: "1" for k in env_keep})
            try:
                init_args = (None if mjm_path is None else str(mjm_path),)
                with ctx.Pool(workers, initializer=_init_worker, initargs=init_args) as pool:
                    for res in pool.imap_unordered(_run_chunk, tasks):
                        collect(res)
            finally:
                for k, v in env_keep.items():
                    if v is None:
                        os.environ.pop(k, None)
                    else:
                        os.environ[k] = v
    finally:
        bar.close()

    rise = H_STAND - arrays["head_height_seated"].astype(np.float64)
    per_lane = []
    for hi, h in enumerate(heights):
        sl = slice(hi * poses_per_lane, (hi + 1) * poses_per_lane)
        r = rise[sl]
        acc = poses_per_lane
        rej = dict(sorted(rejects[hi].items()))
        per_lane.append(
            dict(
                lane=hi,
                seat_top_nominal=h,
                seat_top_range=[float(arrays["seat_height"][sl].min()), float(arrays["seat_height"][sl].max())],
                count=acc,
                attempts=acc + sum(rej.values()),
                rejections=rej,
                head_rise_min=float(r.min()),
                head_rise_max=float(r.max()),
                head_rise_mean=float(r.mean()),
                head_seated_mean=float(arrays["head_height_seated"][sl].mean()),
                head_standing_range=[
                    float(arrays["head_height_standing"][sl].min()),
                    float(arrays["head_height_standing"][sl].max()),
                ],
                seat_load_mean=float(arrays["seat_load"][sl].mean()),
                seat_load_min=float(arrays["seat_load"][sl].min()),
                sphere_x_band=list(bands[hi]),
            )
        )
    total_rej: Counter = Counter()
    for c in rejects:
        total_rej.update(c)
    meta = dict(
        format=LIBRARY_FORMAT,
        generator_version=GENERATOR_VERSION,
        seed=int(seed),
        seat_heights=heights,
        lane_heights=heights,
        lane0_fit=LANE0_SEAT_TOP,
        lane_offsets_paper=list(LANE_OFFSETS),
        seat_jitter=float(seat_jitter),
        poses_per_lane=poses_per_lane,
        counts_per_lane=[poses_per_lane] * len(heights),
        total=P,
        rejections=dict(sorted(total_rej.items())),
        lanes=per_lane,
        head_rise_range_per_lane=[[d["head_rise_min"], d["head_rise_max"]] for d in per_lane],
        h_stand=H_STAND,
        model_fingerprint=model_fingerprint(mjm),
        nq=int(mjm.nq),
        joint_names=[mjm.joint(i).name for i in range(mjm.njnt)],
        qpos_layout="free joint (pos xyz, quat wxyz) + 29 hinges in joint_names order",
        checks=dict(
            max_penetration_m=MAX_PENETRATION,
            ik_tol=IK_TOL,
            min_foot_geoms_in_contact=MIN_FOOT_GEOMS,
            foot_flat_deg=2.0,
            settle_s=SETTLE_TIME,
            settle_max_pelvis_shift_m=SETTLE_MAX_PELVIS_SHIFT,
            settle_max_head_drop_m=SETTLE_MAX_HEAD_DROP,
            settle_min_seat_load=SETTLE_MIN_SEAT_LOAD,
        ),
        workers=workers,
        generation_wall_s=round(time.time() - t0, 1),
    )
    return dict(arrays, meta=meta)


def save_library(lib: dict[str, Any], path: str | Path) -> Path:
    """Write a generate() result as a compressed npz (arrays + a JSON ``meta`` entry), atomically: a failed or
    killed write leaves the old file and no temporary one."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {k: v for k, v in lib.items() if k != "meta"}
    arrays["lane"] = np.asarray(arrays["lane"]).astype(np.int16)
    with atomic_write(path) as f:
        np.savez_compressed(f, meta=np.array(json.dumps(lib["meta"])), **arrays)
    return path
