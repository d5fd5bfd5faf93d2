"""IK pose library: shipped file, validity of its poses, determinism, device sampling, errors, head rise."""

import copy
import json
import math
import subprocess
import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest
import torch

from sts_gym.tasks.g1_sts import constants
from sts_gym.tasks.g1_sts.poses import generator, library, randomise, worker

H_STAND = 1.3236
PAPER_TOTAL = 29_260


@pytest.fixture(scope="module")
def mjm():
    return mujoco.MjModel.from_xml_path(str(library.default_model_path()))


@pytest.fixture(scope="module")
def lib(mjm):
    return library.PoseLibrary.load(library.default_library_path(), mjm)


@pytest.fixture(scope="module")
def small(mjm):
    """A small library generated here (2 lanes x 4 poses)."""
    return generator.generate([constants.LANE0_SEAT_TOP, 0.36], poses_per_lane=4, seed=5, workers=1, progress=False)


# ---------------------------------------------------------------------------------------------------------------
# An independent validity check (same rules as the generator, written separately)
# ---------------------------------------------------------------------------------------------------------------


class _Checker:
    def __init__(self, mjm):
        self.m = copy.deepcopy(mjm)
        self.m.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_MIDPHASE  # seat moved via geom_pos (see generator)
        # The model's own collision bits let the robot collide with itself (an edit of geom_contype after
        # compiling would not: MuJoCo filters body pairs by the compiled body_contype / body_conaffinity).
        self.ms = self.m
        self.d, self.ds = mujoco.MjData(self.m), mujoco.MjData(self.ms)
        self.seat, self.floor = self.m.geom("seat").id, self.m.geom("floor").id
        self.pelvis = self.m.geom("pelvis_collision").id
        names = [self.m.geom(g).name or "" for g in range(self.m.ngeom)]
        self.feet = [{g for g, n in enumerate(names) if n.startswith(f"{s}_foot")} for s in ("left", "right")]
        self.ankles = [self.m.body(f"{s}_ankle_roll_link").id for s in ("left", "right")]

    def set_seat(self, m, top):
        m.geom_pos[self.seat, 2] = top - m.geom_size[self.seat, 2]

    def problems(self, q, seat_top, seated):
        q = np.asarray(q, np.float64)
        out = []
        lo, hi = self.m.jnt_range[1:, 0], self.m.jnt_range[1:, 1]
        if np.any(q[7:] < lo - 1e-6) or np.any(q[7:] > hi + 1e-6):
            out.append("joint range")
        self.set_seat(self.ms, seat_top)
        self.ds.qpos[:] = q
        mujoco.mj_forward(self.ms, self.ds)
        feet = [0, 0]
        on_seat = False
        for c in self.ds.contact[: self.ds.ncon]:
            g1, g2 = int(c.geom1), int(c.geom2)
            if c.dist < -0.002:
                out.append(f"penetration {c.dist:.4f}")
            b1, b2 = self.ms.geom_bodyid[g1], self.ms.geom_bodyid[g2]
            if b1 > 0 and b2 > 0:
                out.append(f"self collision {self.ms.geom(g1).name}/{self.ms.geom(g2).name}")
            for k in (0, 1):
                feet[k] += self.floor in (g1, g2) and bool({g1, g2} & self.feet[k])
            if self.seat in (g1, g2):
                on_seat |= self.pelvis in (g1, g2)
                if not seated:
                    out.append("standing pose touches the seat")
        for k in (0, 1):
            if feet[k] == 0:
                out.append(f"foot {k} not on the floor")
            if self.ds.xmat[self.ankles[k]].reshape(3, 3)[2, 2] < math.cos(math.radians(3)):
                out.append(f"foot {k} not flat")
        if seated and not on_seat:
            out.append("pelvis not on the seat")
        return out

    def settle(self, q, seat_top, seconds=0.5):
        """PD hold on the chair: (pelvis displacement, head drop)."""
        m, d = self.m, self.d
        self.set_seat(m, seat_top)
        mujoco.mj_resetData(m, d)
        d.qpos[:] = q
        d.ctrl[:] = q[7:]
        mujoco.mj_forward(m, d)
        p0, h0 = d.xpos[1].copy(), d.site_xpos[m.site("head").id][2]
        for _ in range(int(round(seconds / m.opt.timestep))):
            mujoco.mj_step(m, d)
        return float(np.linalg.norm(d.xpos[1] - p0)), float(h0 - d.site_xpos[m.site("head").id][2])


# ---------------------------------------------------------------------------------------------------------------
# Shipped file
# ---------------------------------------------------------------------------------------------------------------


def test_shipped_counts_and_meta(lib, mjm):
    meta = lib.meta
    assert len(lib) >= PAPER_TOTAL
    assert lib.num_lanes == 8
    counts = torch.bincount(lib.lane, minlength=8).tolist()
    assert counts == meta["counts_per_lane"] == lib.lane_counts.tolist()
    assert sum(counts) == meta["total"] == len(lib)
    assert min(counts) >= PAPER_TOTAL // 8
    assert meta["model_fingerprint"] == library.model_fingerprint(mjm)
    assert meta["nq"] == mjm.nq and lib.seated_qpos.shape == (len(lib), mjm.nq)
    assert lib.standing_qpos.shape == lib.seated_qpos.shape
    assert lib.seated_qpos.dtype == torch.float32 and lib.lane.dtype == torch.long
    assert meta["generator_version"] == library.GENERATOR_VERSION
    # default lanes: fitted lane 0 + the paper's offsets
    assert lib.lane_heights == pytest.approx(generator.default_lane_heights(), abs=1e-9)
    assert np.diff(lib.lane_heights) == pytest.approx(np.diff(constants.LANE_OFFSETS), abs=1e-9)
    # each pose's seat within its lane band; bands do not overlap
    jit = meta["seat_jitter"]
    nominal = torch.tensor(lib.lane_heights)[lib.lane]
    assert torch.all((lib.seat_height - nominal).abs() <= jit + 1e-6)
    assert min(np.diff(lib.lane_heights)) > 2 * jit
    for k in worker.REJECT_REASONS:  # rejection counts are reported under known reasons
        assert meta["rejections"].get(k, 0) >= 0
    assert set(meta["rejections"]) <= set(worker.REJECT_REASONS)


def test_lane0_fit_matches_model(mjm):
    assert randomise.fit_lane0_seat_height(mjm) == pytest.approx(constants.LANE0_SEAT_TOP, abs=1e-4)


def test_shipped_sample_is_valid(lib, mjm):
    chk = _Checker(mjm)
    idx = torch.randperm(len(lib), generator=torch.Generator().manual_seed(0))[:20].tolist()
    for i in idx:
        q, qs, seat = lib.seated_qpos[i].numpy(), lib.standing_qpos[i].numpy(), float(lib.seat_height[i])
        assert chk.problems(q, seat, seated=True) == [], f"seated pose {i}"
        assert chk.problems(qs, seat, seated=False) == [], f"standing pose {i}"
        # paired standing reference: same foot placements, upright, knees nearly straight, head near h_stand
        chk.ds.qpos[:] = q
        mujoco.mj_kinematics(chk.ms, chk.ds)
        feet_sit = chk.ds.site_xpos[[chk.ms.site("left_foot").id, chk.ms.site("right_foot").id]].copy()
        h0 = chk.ds.site_xpos[chk.ms.site("head").id][2]
        chk.ds.qpos[:] = qs
        mujoco.mj_kinematics(chk.ms, chk.ds)
        feet_std = chk.ds.site_xpos[[chk.ms.site("left_foot").id, chk.ms.site("right_foot").id]]
        assert np.abs(feet_std - feet_sit).max() < 1e-3
        assert h0 == pytest.approx(float(lib.head_height_seated[i]), abs=1e-4)
        hs = chk.ds.site_xpos[chk.ms.site("head").id][2]
        assert 1.28 < hs <= H_STAND + 0.005
        assert np.all(qs[[10, 16]] < 0.7)  # knees
    for i in idx[:5]:  # statically plausible on the chair under the PD hold
        shift, drop = chk.settle(lib.seated_qpos[i].numpy(), float(lib.seat_height[i]))
        assert shift < 0.03 and drop < 0.03, (i, shift, drop)


def test_head_rise_contract(lib):
    """Paper: the head rises 0.24-0.34 m from seat to full stand, most on the lowest chair, less as it rises."""
    rise = H_STAND - lib.head_height_seated
    means, medians = [], []
    for k in range(lib.num_lanes):
        r = rise[lib.lane == k]
        # the paper's 0.24-0.34 m to its two-digit precision (+-4 mm seat jitter and the pitch spread included)
        assert r.min() >= 0.23 and r.max() <= 0.35, (k, float(r.min()), float(r.max()))
        lo, hi = lib.meta["head_rise_range_per_lane"][k]
        assert float(r.min()) == pytest.approx(lo, abs=1e-5) and float(r.max()) == pytest.approx(hi, abs=1e-5)
        means.append(float(r.mean()))
        medians.append(float(r.median()))
    assert 0.33 <= means[0] <= 0.345  # lane 0 (deep seat): ~0.34 m
    assert 0.235 <= means[-1] <= 0.25  # lane 7: ~0.24 m
    assert all(a > b for a, b in zip(medians, medians[1:]))
    assert all(a > b for a, b in zip(means, means[1:]))


# ---------------------------------------------------------------------------------------------------------------
# Device sampling
# ---------------------------------------------------------------------------------------------------------------


def test_sample_returns_poses_of_requested_lanes(lib):
    g = torch.Generator().manual_seed(3)
    lanes = torch.randint(0, lib.num_lanes, (5000,), generator=g)
    idx = lib.sample(lanes, generator=torch.Generator().manual_seed(1))
    assert idx.dtype == torch.long and idx.shape == lanes.shape and idx.device == lib.device
    assert torch.all((idx >= 0) & (idx < len(lib)))
    assert torch.equal(lib.lane[idx], lanes)
    # uniform within the lane: many distinct poses, spread over the whole lane
    sel = idx[lanes == 7] - lib.lane_offsets[7]
    assert sel.unique().numel() > 400
    assert sel.min() < 0.1 * lib.lane_counts[7] and sel.max() > 0.9 * lib.lane_counts[7]
    # reproducible with a generator; a single lane works too
    again = lib.sample(lanes, generator=torch.Generator().manual_seed(1))
    assert torch.equal(idx, again)
    one = lib.sample(torch.zeros(64, dtype=torch.long))
    assert torch.all(lib.lane[one] == 0)
    # to(): same data, new device object
    moved = lib.to("cpu")
    assert torch.equal(moved.seated_qpos, lib.seated_qpos) and moved.lane_heights == lib.lane_heights


def test_sample_extreme_uniforms(lib, monkeypatch):
    """u = 1 - 2^-24 (the largest float32 below 1) must not index past the lane."""
    monkeypatch.setattr(torch, "rand", lambda shape, **kw: torch.full(shape, 1.0 - 2**-24, device=kw.get("device")))
    for k in range(lib.num_lanes):
        lanes = torch.full((4,), k, dtype=torch.long)
        assert torch.all(lib.lane[lib.sample(lanes)] == k)


# ---------------------------------------------------------------------------------------------------------------
# Determinism and unseen heights
# ---------------------------------------------------------------------------------------------------------------


def test_generate_deterministic_any_worker_count(small):
    heights = [constants.LANE0_SEAT_TOP, 0.36]
    again = generator.generate(heights, poses_per_lane=4, seed=5, workers=2, progress=False)
    for k, v in small.items():
        if k == "meta":
            continue
        assert isinstance(v, np.ndarray)
        assert np.array_equal(v, again[k]), k
    assert small["seated_qpos"].dtype == np.float32
    assert small["meta"]["counts_per_lane"] == [4, 4]
    other = generator.generate(heights[:1], poses_per_lane=4, seed=6, workers=1, progress=False)
    assert not np.array_equal(other["seated_qpos"], small["seated_qpos"][:4])
    # a chunk of a lane does not depend on the lane size (per-pose RNG streams)
    part = generator.generate(heights[:1], poses_per_lane=2, seed=5, workers=1, progress=False)
    assert np.array_equal(part["seated_qpos"], small["seated_qpos"][:2])


def test_generate_unseen_heights(mjm):
    out = generator.generate([0.31, 0.42], poses_per_lane=3, seed=1, workers=1, progress=False, seat_jitter=0.0)
    chk = _Checker(mjm)
    assert np.allclose(out["seat_height"], np.repeat([0.31, 0.42], 3))
    for q, seat in zip(out["seated_qpos"], out["seat_height"]):
        assert chk.problems(q, float(seat), seated=True) == []
    rise = H_STAND - out["head_height_seated"]
    assert rise[:3].min() > rise[3:].max()


def test_generator_reproduces_the_shipped_library(lib):
    """The first poses of each lane, drawn again with the shipped file's seed and jitter, are its poses bit for bit
    (per-pose RNG streams: a lane's first k poses do not depend on the lane size)."""
    k = 3
    again = generator.generate(
        None, poses_per_lane=k, seed=lib.meta["seed"], workers=1, progress=False, seat_jitter=lib.meta["seat_jitter"]
    )
    first = torch.cat([torch.arange(k) + offset for offset in lib.lane_offsets.tolist()])
    for name in ("seated_qpos", "standing_qpos", "seat_height", "head_height_seated", "head_height_standing"):
        assert np.array_equal(getattr(lib, name)[first].numpy(), again[name]), name
    assert again["meta"]["lane_heights"] == lib.lane_heights


def test_the_sampler_imports_no_generator_code():
    """What the env imports at run time pulls in neither mink nor the generator's modules."""
    root = str(Path(__file__).resolve().parents[1])  # this checkout's sts_gym, not an installed one
    code = (
        f"import sys; sys.path.insert(0, {root!r}); import sts_gym.tasks.g1_sts.poses.library; "
        "print(sorted(m for m in sys.modules if m.split('.')[0] in ('mink', 'qpsolvers', 'daqp') "
        "or m.startswith('sts_gym.tasks.g1_sts.poses.') and m != 'sts_gym.tasks.g1_sts.poses.library'))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


@pytest.mark.parametrize("height", [0.05, 0.8, 0.44, float("nan")])
def test_impossible_seat_height_is_a_clear_error(height):
    with pytest.raises(ValueError, match="feasible seat tops"):
        generator.generate([height], poses_per_lane=2, seed=0, workers=1, progress=False)


# ---------------------------------------------------------------------------------------------------------------
# Loading errors
# ---------------------------------------------------------------------------------------------------------------


def test_load_round_trip(small, mjm, tmp_path):
    path = generator.save_library(small, tmp_path / "lib.npz")
    lib = library.PoseLibrary.load(path, mjm)
    assert len(lib) == 8 and lib.lane_heights == pytest.approx([constants.LANE0_SEAT_TOP, 0.36])
    assert np.array_equal(lib.seated_qpos.numpy(), small["seated_qpos"])
    assert torch.equal(lib.lane, torch.tensor([0, 0, 0, 0, 1, 1, 1, 1]))


def test_load_errors(small, mjm, tmp_path):
    with pytest.raises(library.PoseLibraryError, match="not found.*make_pose_library"):
        library.PoseLibrary.load(tmp_path / "nope.npz", mjm)

    bad = tmp_path / "garbage.npz"
    bad.write_bytes(b"this is not a zip file" * 10)
    with pytest.raises(library.PoseLibraryError, match="corrupt.*make_pose_library"):
        library.PoseLibrary.load(bad, mjm)

    good = generator.save_library(small, tmp_path / "good.npz")
    trunc = tmp_path / "trunc.npz"
    trunc.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(library.PoseLibraryError, match="corrupt"):
        library.PoseLibrary.load(trunc, mjm)

    stale = dict(small, meta=dict(small["meta"], generator_version=library.GENERATOR_VERSION - 1))
    with pytest.raises(library.PoseLibraryError, match="stale"):
        library.PoseLibrary.load(generator.save_library(stale, tmp_path / "stale.npz"), mjm)

    other = copy.deepcopy(mjm)
    other.jnt_range[4] = [-1.0, 2.0]  # a knee range changed
    with pytest.raises(library.PoseLibraryError, match="another robot model"):
        library.PoseLibrary.load(good, other)
    heavier = copy.deepcopy(mjm)
    heavier.body_mass[heavier.body("torso_link").id] += 1.0
    with pytest.raises(library.PoseLibraryError, match="another robot model"):
        library.PoseLibrary.load(good, heavier)

    missing_key = tmp_path / "missing.npz"
    arrays = {k: v for k, v in small.items() if k not in ("meta", "standing_qpos")}
    np.savez_compressed(missing_key, meta=np.array(json.dumps(small["meta"])), **arrays)
    with pytest.raises(library.PoseLibraryError, match="corrupt"):
        library.PoseLibrary.load(missing_key, mjm)


# ---------------------------------------------------------------------------------------------------------------
# make_pose_library.py: the shipped library, the output folder, a failed write
# ---------------------------------------------------------------------------------------------------------------


@pytest.fixture
def generator_calls(small, monkeypatch):
    """make_pose_library.py with `generate` replaced by a recorder that returns the small library at once."""
    from sts_gym.tasks.g1_sts.scripts import make_pose_library

    calls = []

    def generate(**kwargs):
        calls.append(kwargs)
        return small

    monkeypatch.setattr(generator, "generate", generate)
    return make_pose_library.main, calls


@pytest.fixture
def shipped(tmp_path, monkeypatch):
    """A stand-in for the shipped library file, so that no test can touch the real one."""
    path = tmp_path / "shipped" / "g1_sts_poses.npz"
    path.parent.mkdir()
    path.write_bytes(b"the released library")
    monkeypatch.setattr(library, "default_library_path", lambda: path)
    return path


def test_make_pose_library_without_out_keeps_the_shipped_library(generator_calls, shipped, capsys):
    main, calls = generator_calls
    with pytest.raises(SystemExit) as e:
        main(["--workers", "1"])
    assert e.value.code == 2 and not calls
    err = capsys.readouterr().err.strip()
    assert (
        err == f"error: {shipped} is the shipped pose library: pass --force to replace it, or --out PATH to write "
        "another file"
    )
    assert shipped.read_bytes() == b"the released library"


def test_make_pose_library_force_replaces_the_shipped_library(generator_calls, shipped, mjm):
    main, calls = generator_calls
    main(["--workers", "1", "--force", "--no-progress"])
    assert len(calls) == 1 and len(library.PoseLibrary.load(shipped, mjm)) == 8
    assert sorted(p.name for p in shipped.parent.iterdir()) == [shipped.name]


def test_make_pose_library_checks_the_output_folder_before_any_work(generator_calls, tmp_path, capsys):
    main, calls = generator_calls
    not_a_folder = tmp_path / "notes.txt"
    not_a_folder.write_text("a file")
    with pytest.raises(SystemExit) as e:
        main(["--out", str(not_a_folder / "poses.npz")])
    assert e.value.code == 2 and not calls
    assert capsys.readouterr().err.strip() == (
        f"error: cannot write the pose library to {not_a_folder / 'poses.npz'}:"
        f" {not_a_folder} is a file, not a folder; pick another --out"
    )
    with pytest.raises(SystemExit) as e:
        main(["--out", str(tmp_path)])
    assert e.value.code == 2 and not calls and "is a folder" in capsys.readouterr().err


class _DiskFullOnWrite:
    """An array entry whose serialisation fails half-way through the npz, as a full disk would."""

    def __reduce__(self):
        raise OSError(28, "No space left on device")


def test_a_failed_save_leaves_the_old_library_and_no_temporary_file(small, tmp_path):
    path = tmp_path / "lib.npz"
    path.write_bytes(b"the previous library")
    with pytest.raises(OSError, match="No space left"):
        generator.save_library(dict(small, seat_load=np.array([_DiskFullOnWrite()], dtype=object)), path)
    assert path.read_bytes() == b"the previous library"
    assert [p.name for p in tmp_path.iterdir()] == ["lib.npz"]


def _with(small: dict, **changes) -> dict:
    """The small library with some arrays replaced (``meta_<key>`` replaces a meta entry)."""
    meta = dict(small["meta"], **{k.removeprefix("meta_"): v for k, v in changes.items() if k.startswith("meta_")})
    return dict(small, **{k: v for k, v in changes.items() if not k.startswith("meta_")}, meta=meta)


def _seat(small: dict, pose: int, value: float) -> np.ndarray:
    seat = small["seat_height"].copy()
    seat[pose] = value
    return seat


@pytest.mark.parametrize(
    "change, fault",
    [
        (
            lambda s: {"seat_height": _seat(s, 2, math.nan)},
            "seat_height holds NaN/inf in 1 of 8 poses (the first: pose 2)",
        ),
        (
            lambda s: {"seat_height": _seat(s, 3, 5.0)},
            "seat_height 5.000 m of pose 3 (1 poses in all) lies outside the plausible 0.12-0.43 m",
        ),
        (
            lambda s: {"head_height_seated": s["head_height_seated"][:7]},
            "head_height_seated has shape (7,), expected (8,) (one row per pose of seated_qpos)",
        ),
        (
            lambda s: {"head_height_standing": np.full(8, 40.0, np.float32)},
            "head_height_standing 40.000 m of pose 0 (8 poses in all) lies outside the plausible 0.00-2.65 m",
        ),
        (lambda s: {"seated_qpos": s["seated_qpos"][:, :35]}, "seated_qpos has shape (8, 35), expected (poses, 36)"),
        (lambda s: {"standing_qpos": s["standing_qpos"][:6]}, "standing_qpos has shape (6, 36), expected (8, 36)"),
        (
            lambda s: {"lane": np.where(s["lane"] == 1, 5, 0)},
            "lane ids span 0..5, outside 0..1 (meta lane_heights has 2",
        ),
        (lambda s: {"lane": np.zeros(8, np.int64)}, "lanes [1] have no poses"),
        (lambda s: {"meta_lane_heights": [0.3053, math.nan]}, "meta lane_heights [0.3053, nan] are not all finite"),
        (lambda s: {"meta_lane_heights": [0.3053, 5.0]}, "meta lane_heights [5.0] lie outside the plausible seat tops"),
    ],
)
def test_load_names_the_file_what_is_wrong_and_how_to_regenerate(small, mjm, tmp_path, change, fault):
    path = generator.save_library(_with(small, **change(small)), tmp_path / "damaged.npz")
    with pytest.raises(library.PoseLibraryError) as e:
        library.PoseLibrary.load(path, mjm)
    message = str(e.value)
    assert message.startswith(f"pose library {path} is corrupt: {fault}")
    assert message.endswith(
        "regenerate it with `python sts_gym/tasks/g1_sts/scripts/make_pose_library.py` "
        "(--force replaces the shipped one)"
    )
