"""The pose library at run time: read, validate and fingerprint a library file, and sample poses on the device.

What the env needs and nothing more (no mink, no IK, no multiprocessing: those are the generator's,
:mod:`sts_gym.tasks.g1_sts.poses.generator`)::

    lib = PoseLibrary.load(default_library_path(), mjm, device="cuda")
    idx = lib.sample(lanes)                                  # (N,) pose indices, on device
    qpos0, qpos_ref, h0 = lib.seated_qpos[idx], lib.standing_qpos[idx], lib.head_height_seated[idx]
"""

from __future__ import annotations

import hashlib
import json
import math
import zipfile
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
import torch

import sts_gym.utils.quiet_mujoco  # noqa: F401  (no MUJOCO_LOG.TXT in the working folder)
from sts_gym import STS_GYM_ROOT
from sts_gym.tasks.g1_sts.constants import FEASIBLE_SEAT_RANGE, H_STAND
from sts_gym.utils.errors import UserError

__all__ = [
    "GENERATOR_VERSION",
    "LIBRARY_FORMAT",
    "PoseLibrary",
    "PoseLibraryError",
    "default_library_path",
    "default_model_path",
    "library_lanes",
    "load_model",
    "model_fingerprint",
    "read_library_file",
]

# The file format's version: a library made by another version is stale. It also seeds every pose's RNG stream.
GENERATOR_VERSION = 1
LIBRARY_FORMAT = "sts_gym pose library"  # the meta's "format"
_REGEN_HINT = (
    "regenerate it with `python sts_gym/tasks/g1_sts/scripts/make_pose_library.py` (--force replaces the shipped one)"
)


class PoseLibraryError(UserError, RuntimeError):
    """A pose-library file is missing, corrupt, stale or made for another robot model."""


# ==============================================================================================================
# Paths, model, fingerprint
# ==============================================================================================================


def default_library_path() -> Path:
    return Path(STS_GYM_ROOT) / "resources" / "robots" / "g1" / "poses" / "g1_sts_poses.npz"


def default_model_path() -> Path:
    return Path(STS_GYM_ROOT) / "resources" / "robots" / "g1" / "scene_sts.xml"


def load_model(path: str | Path | None) -> mujoco.MjModel:
    """The MuJoCo model of the scene at ``path`` (None: the G1 sit-to-stand scene)."""
    path = Path(path) if path is not None else default_model_path()
    if not path.is_file():
        raise FileNotFoundError(f"robot scene not found: {path}")
    return mujoco.MjModel.from_xml_path(str(path))


def model_fingerprint(mjm: mujoco.MjModel) -> str:
    """Hash of what the poses depend on (robot only, not the scene): nq, joint names and ranges, the robot's
    body names, masses and offsets, its collision geoms' sizes and placements."""
    h = hashlib.sha256()
    root = mjm.body("pelvis").id
    bodies = np.flatnonzero(mjm.body_rootid == mjm.body_rootid[root])
    geoms = np.flatnonzero(np.isin(mjm.geom_bodyid, bodies) & ((mjm.geom_contype | mjm.geom_conaffinity) > 0))
    h.update(f"nq={mjm.nq};nv={mjm.nv};njnt={mjm.njnt}".encode())
    h.update(",".join(mjm.joint(i).name for i in range(mjm.njnt)).encode())
    h.update(",".join(mjm.body(int(i)).name for i in bodies).encode())
    for arr in (
        mjm.jnt_range,
        mjm.body_mass[bodies],
        mjm.body_pos[bodies],
        mjm.body_quat[bodies],
        mjm.geom_size[geoms],
        mjm.geom_pos[geoms],
        mjm.geom_quat[geoms],
    ):
        h.update(np.round(np.asarray(arr, dtype=np.float64), 6).tobytes())
    return h.hexdigest()[:16]


# ==============================================================================================================
# Loading + device sampling
# ==============================================================================================================

_REQUIRED = ("seated_qpos", "standing_qpos", "lane", "seat_height", "head_height_seated", "meta")
_PER_POSE_FIELDS = ("lane", "seat_height", "head_height_seated", "head_height_standing", "seat_load")
_FINITE_FIELDS = ("seated_qpos", "standing_qpos", "seat_height", "head_height_seated", "head_height_standing")
# What a loaded library may hold: the generator's seat tops (float32 round-off allowed), heads above the floor
# and below twice the standing height.
_PLAUSIBLE_SEAT = (FEASIBLE_SEAT_RANGE[0] - 1e-5, FEASIBLE_SEAT_RANGE[1] + 1e-5)
_PLAUSIBLE_HEAD = (0.0, 2.0 * H_STAND)


def read_library_file(path: str | Path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """The arrays and the JSON meta of a pose-library file, with its lane heights checked (values and shapes of
    the arrays are `PoseLibrary.load`'s to check); PoseLibraryError if it is missing, unreadable or not one."""
    path = Path(path)
    if not path.is_file():
        raise PoseLibraryError(f"pose library not found: {path}; {_REGEN_HINT}")
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = [k for k in _REQUIRED if k not in z.files]
            if missing:
                raise PoseLibraryError(f"pose library {path} is corrupt (missing {missing}); {_REGEN_HINT}")
            arrays = {k: z[k] for k in z.files}
        meta = json.loads(str(arrays.pop("meta")))
    except PoseLibraryError:
        raise
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, json.JSONDecodeError, KeyError) as e:
        raise PoseLibraryError(f"pose library {path} is corrupt or unreadable ({e}); {_REGEN_HINT}") from e
    if not isinstance(meta, dict) or meta.get("format") != LIBRARY_FORMAT:
        raise PoseLibraryError(f"{path} is not an sts_gym pose library; {_REGEN_HINT}")
    problem = _lane_heights_problem(meta.get("lane_heights"))
    if problem:
        raise PoseLibraryError(f"pose library {path} is corrupt: {problem}; {_REGEN_HINT}")
    return arrays, meta


def library_lanes(path: str | Path) -> int:
    """The number of lanes (chairs) of a pose-library file; PoseLibraryError if it cannot be read."""
    return len(read_library_file(path)[1]["lane_heights"])


def _outside(values: np.ndarray, plausible: tuple[float, float]) -> np.ndarray:
    return np.flatnonzero((values < plausible[0]) | (values > plausible[1]))


def _lane_heights_problem(lane_heights: Any) -> str | None:
    """What is wrong with the meta's nominal seat top per lane, or None."""
    if not isinstance(lane_heights, list) or not lane_heights:
        return f"meta lane_heights is {lane_heights!r}, expected a list of seat tops (m), one per lane"
    if not all(isinstance(h, (int, float)) and not isinstance(h, bool) and math.isfinite(h) for h in lane_heights):
        return f"meta lane_heights {lane_heights} are not all finite numbers"
    out = _outside(np.asarray(lane_heights, dtype=np.float64), _PLAUSIBLE_SEAT)
    if out.size:
        return (
            f"meta lane_heights {[lane_heights[i] for i in out]} lie outside the plausible seat tops "
            f"{FEASIBLE_SEAT_RANGE[0]:.2f}-{FEASIBLE_SEAT_RANGE[1]:.2f} m"
        )
    return None


def _arrays_problem(arrays: dict[str, np.ndarray], num_lanes: int, nq: int) -> str | None:
    """What is wrong with the shapes and values of a library's arrays (for a model with ``nq``), or None."""
    for name, a in arrays.items():
        if not np.issubdtype(a.dtype, np.number):
            return f"{name} has dtype {a.dtype}, expected numbers"
    seated = arrays["seated_qpos"]
    if seated.ndim != 2 or seated.shape[0] == 0 or seated.shape[1] != nq:
        return f"seated_qpos has shape {seated.shape}, expected (poses, {nq}) with at least one pose"
    num_poses = seated.shape[0]
    expected = {"standing_qpos": (num_poses, nq), **{name: (num_poses,) for name in _PER_POSE_FIELDS}}
    for name, shape in expected.items():
        if name in arrays and arrays[name].shape != shape:
            return f"{name} has shape {arrays[name].shape}, expected {shape} (one row per pose of seated_qpos)"
    lane = arrays["lane"]
    if not np.issubdtype(lane.dtype, np.integer):
        return f"lane has dtype {lane.dtype}, expected integer lane ids"
    if lane.min() < 0 or lane.max() >= num_lanes:
        return (
            f"lane ids span {lane.min()}..{lane.max()}, outside 0..{num_lanes - 1} (meta lane_heights has "
            f"{num_lanes} lanes)"
        )
    empty = np.flatnonzero(np.bincount(lane, minlength=num_lanes) == 0)
    if empty.size:
        return f"lanes {empty.tolist()} have no poses"
    for name in _FINITE_FIELDS:
        if name in arrays:
            bad = np.flatnonzero(~np.isfinite(arrays[name]).reshape(num_poses, -1).all(axis=1))
            if bad.size:
                return f"{name} holds NaN/inf in {bad.size} of {num_poses} poses (the first: pose {bad[0]})"
    plausible = {
        "seat_height": _PLAUSIBLE_SEAT,
        "head_height_seated": _PLAUSIBLE_HEAD,
        "head_height_standing": _PLAUSIBLE_HEAD,
    }
    for name, (lo, hi) in plausible.items():
        if name in arrays:
            out = _outside(arrays[name], (lo, hi))
            if out.size:
                return (
                    f"{name} {arrays[name][out[0]]:.3f} m of pose {out[0]} ({out.size} poses in all) lies "
                    f"outside the plausible {max(lo, 0.0):.2f}-{hi:.2f} m"
                )
    return None


QUATERNION_TOLERANCE = 1e-3  # |norm - 1| of a stored joint quaternion (float32 rows of unit quaternions)
HEAD_TOLERANCE_M = 1e-3  # stored head height against forward kinematics of its row
FK_SAMPLE_ROWS = 64  # rows per array whose head height is recomputed on load (evenly spread, first and last)


def _rows_problem(arrays: dict[str, np.ndarray], mjm: mujoco.MjModel) -> str | None:
    """What is wrong with the poses themselves for the robot ``mjm``, or None: in every row, each free or ball
    joint's quaternion must be a unit one and the free joint's height plausible; in a sample of rows, the stored
    head heights must be what forward kinematics of the row gives."""
    free, ball = int(mujoco.mjtJoint.mjJNT_FREE), int(mujoco.mjtJoint.mjJNT_BALL)
    quats = [
        (mjm.joint(j).name, int(mjm.jnt_qposadr[j]) + (3 if mjm.jnt_type[j] == free else 0))
        for j in range(mjm.njnt)
        if mjm.jnt_type[j] in (free, ball)
    ]
    roots = [int(mjm.jnt_qposadr[j]) + 2 for j in range(mjm.njnt) if mjm.jnt_type[j] == free]
    for name in ("seated_qpos", "standing_qpos"):
        q = np.asarray(arrays[name], dtype=np.float64)
        for joint, adr in quats:
            norm = np.linalg.norm(q[:, adr : adr + 4], axis=1)
            bad = np.flatnonzero(np.abs(norm - 1.0) > QUATERNION_TOLERANCE)
            if bad.size:
                return (
                    f"{name} holds a quaternion of norm {norm[bad[0]]:.3f} (joint {joint!r}) in pose {bad[0]} "
                    f"({bad.size} poses in all), not a unit one"
                )
        for adr in roots:
            out = _outside(q[:, adr], _PLAUSIBLE_HEAD)
            if out.size:
                return (
                    f"{name} puts the robot's root {q[out[0], adr]:.3f} m up in pose {out[0]} ({out.size} poses "
                    f"in all), outside the plausible {_PLAUSIBLE_HEAD[0]:.2f}-{_PLAUSIBLE_HEAD[1]:.2f} m"
                )
    head = mujoco.mj_name2id(mjm, mujoco.mjtObj.mjOBJ_SITE, "head")
    if head < 0:
        return None
    d = mujoco.MjData(mjm)
    for name, stored in (("seated_qpos", "head_height_seated"), ("standing_qpos", "head_height_standing")):
        if stored not in arrays:
            continue
        q = arrays[name]
        for i in np.unique(np.linspace(0, len(q) - 1, min(len(q), FK_SAMPLE_ROWS)).round().astype(int)):
            d.qpos[:] = q[i]
            mujoco.mj_kinematics(mjm, d)
            fk = float(d.site_xpos[head, 2])
            if abs(fk - float(arrays[stored][i])) > HEAD_TOLERANCE_M:
                return (
                    f"{stored} {float(arrays[stored][i]):.3f} m of pose {i} is not its row's: forward "
                    f"kinematics of {name} puts the head {fk:.3f} m up"
                )
    return None


class PoseLibrary:
    """The pose library on a torch device.

    Attributes: ``seated_qpos`` / ``standing_qpos`` (P, nq) float32 (row i of standing is the reference paired
    with seated pose i), ``lane`` (P,) long, ``seat_height`` (P,) seat top (m), ``head_height_seated`` (P,) h0,
    ``head_height_standing`` (P,), ``lane_heights`` (nominal seat top per lane), ``meta`` (dict),
    ``lane_offsets`` / ``lane_counts`` (L,) long (poses are stored grouped by lane).
    """

    def __init__(
        self,
        seated_qpos: torch.Tensor,
        standing_qpos: torch.Tensor,
        lane: torch.Tensor,
        seat_height: torch.Tensor,
        head_height_seated: torch.Tensor,
        head_height_standing: torch.Tensor,
        lane_heights: list[float],
        meta: dict,
    ):
        self.seated_qpos = seated_qpos
        self.standing_qpos = standing_qpos
        self.lane = lane
        self.seat_height = seat_height
        self.head_height_seated = head_height_seated
        self.head_height_standing = head_height_standing
        self.lane_heights = list(lane_heights)
        self.meta = meta
        num_lanes = len(self.lane_heights)
        counts = torch.bincount(lane, minlength=num_lanes)
        self.lane_counts = counts.to(torch.long)
        self.lane_offsets = (torch.cumsum(counts, 0) - counts).to(torch.long)

    @property
    def device(self) -> torch.device:
        return self.seated_qpos.device

    @property
    def num_lanes(self) -> int:
        return len(self.lane_heights)

    def __len__(self) -> int:
        return int(self.seated_qpos.shape[0])

    def __repr__(self) -> str:
        return (
            f"PoseLibrary({len(self)} poses, {self.num_lanes} lanes "
            f"{[round(h, 4) for h in self.lane_heights]}, device={self.device})"
        )

    @classmethod
    def from_arrays(cls, arrays: dict[str, Any], device: str | torch.device = "cpu") -> PoseLibrary:
        meta = arrays["meta"]
        lane = np.asarray(arrays["lane"]).astype(np.int64)
        order = np.argsort(lane, kind="stable")  # group by lane (generate() already does)

        def t(x, dtype=torch.float32):
            return torch.as_tensor(np.ascontiguousarray(np.asarray(x)[order]), dtype=dtype, device=device)

        hs = arrays.get("head_height_standing")
        if hs is None:
            hs = np.full(lane.shape, np.nan, np.float32)
        return cls(
            seated_qpos=t(arrays["seated_qpos"]),
            standing_qpos=t(arrays["standing_qpos"]),
            lane=t(lane, torch.long),
            seat_height=t(arrays["seat_height"]),
            head_height_seated=t(arrays["head_height_seated"]),
            head_height_standing=t(hs),
            lane_heights=meta["lane_heights"],
            meta=meta,
        )

    @classmethod
    def load(cls, path: str | Path, mjm: mujoco.MjModel, device: str | torch.device = "cpu") -> PoseLibrary:
        """Load and validate a library file against the robot model ``mjm`` (PoseLibraryError if unusable)."""
        path = Path(path)
        arrays, meta = read_library_file(path)
        version = meta.get("generator_version")
        if version != GENERATOR_VERSION:
            raise PoseLibraryError(
                f"pose library {path} is stale: made by generator version {version}, this code is version "
                f"{GENERATOR_VERSION}; {_REGEN_HINT}"
            )
        fp = model_fingerprint(mjm)
        if meta.get("nq") != mjm.nq or meta.get("model_fingerprint") != fp:
            raise PoseLibraryError(
                f"pose library {path} was made for another robot model (fingerprint {meta.get('model_fingerprint')}, "
                f"nq {meta.get('nq')}; this model: {fp}, nq {mjm.nq}); {_REGEN_HINT}"
            )
        problem = _arrays_problem(arrays, len(meta["lane_heights"]), mjm.nq) or _rows_problem(arrays, mjm)
        if problem:
            raise PoseLibraryError(f"pose library {path} is corrupt: {problem}; {_REGEN_HINT}")
        return cls.from_arrays({**arrays, "meta": meta}, device=device)

    def to(self, device: str | torch.device) -> PoseLibrary:
        def mv(x: torch.Tensor) -> torch.Tensor:
            return x.to(device)

        return PoseLibrary(
            mv(self.seated_qpos),
            mv(self.standing_qpos),
            mv(self.lane),
            mv(self.seat_height),
            mv(self.head_height_seated),
            mv(self.head_height_standing),
            self.lane_heights,
            self.meta,
        )

    def sample(self, lanes: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        """(N,) long lane per env -> (N,) pose indices, each uniform over that lane's poses (on device, no sync).

        ``lanes`` must lie in [0, num_lanes) (not checked: a check would sync). ``generator``, if given, must live
        on the library's device.
        """
        lanes = lanes.to(device=self.device, dtype=torch.long)
        counts = self.lane_counts[lanes]
        u = torch.rand(lanes.shape, device=self.device, generator=generator)
        k = torch.minimum((u * counts).long(), counts - 1)
        return self.lane_offsets[lanes] + k
