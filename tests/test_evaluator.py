"""The evaluator on CPU: CLI end to end on a 2-iteration policy, repeatability, streaming vs metrics.py, the MuJoCo C
backend against MuJoCo Warp, figures, and bad input."""

from __future__ import annotations

import hashlib
import json
import math
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

import sts_gym.tasks  # noqa: F401
from sts_gym import STS_GYM_ROOT
from sts_gym.envs.mdp import metrics
from sts_gym.envs.mdp.cop import capture_point, point_in_support_polygon
from sts_gym.eval.rollout import recorded_path
from sts_gym.scripts.evaluate import main as evaluate_main
from sts_gym.scripts.train import train
from sts_gym.sim.mujoco_c import MujocoCSim
from sts_gym.sim.warp import BatchedSim
from sts_gym.tasks.g1_sts.eval.evaluator import EvalRequest, assign_poses, evaluate
from sts_gym.tasks.g1_sts.eval.result import SCHEMA
from sts_gym.tasks.g1_sts.eval.trials import Protocol, failure_causes, released_test_failures, released_tilt
from sts_gym.tasks.g1_sts.poses.generator import save_library
from sts_gym.tasks.g1_sts.poses.library import read_library_file
from sts_gym.utils.checkpoints import file_sha256
from sts_gym.utils.cli import get_args
from sts_gym.utils.run_folders import get_load_path
from sts_gym.utils.seeding import MAX_SEED
from sts_gym.utils.task_registry import task_registry

STEPS = 30
SMALL = ["--device", "cpu", "--lanes", "2", "--resets", "1", "--steps", str(STEPS), "--seed", "5"]


@pytest.fixture(scope="module")
def logdir(tmp_path_factory):
    """A run of g1_sts trained for 2 PPO iterations on CPU with 4 envs (train.py's code path)."""
    root = tmp_path_factory.mktemp("logs")
    train(
        get_args(
            [
                "--task",
                "g1_sts",
                "--num_envs",
                "4",
                "--max_iterations",
                "2",
                "--seed",
                "3",
                "--device",
                "cpu",
                "--headless",
                "--logdir",
                str(root),
            ]
        )
    )
    return root


@pytest.fixture(scope="module")
def cli_runs(logdir, tmp_path_factory):
    """The same small evaluation through the CLI, twice."""
    outs = [tmp_path_factory.mktemp(f"eval{i}") for i in range(2)]
    return [evaluate_main([*SMALL, "--logdir", str(logdir), "--load_run", "-1", "--out", str(o)]) for o in outs]


def test_cli_writes_table3_json(cli_runs):
    data = cli_runs[0]
    assert data["schema"] == SCHEMA
    proto = data["protocol"]
    assert proto["lanes"] == 2 and proto["resets_per_lane"] == 1 and proto["num_trials"] == 2
    assert proto["steps"] == STEPS and proto["assist_force_N"] == 0.0 and proto["observation_noise"] is False
    assert proto["head_gate"] == pytest.approx(1.2706) and proto["final_window_steps"] == STEPS
    assert proto["energy_window_steps"] == 200 and proto["deterministic_policy"] is True
    assert proto["deterministic_action"] == "expected clipped action E[clip(a)]"  # g1_sts's distribution
    assert proto["curriculum_state_in_checkpoint"] is True and 0.0 < proto["beta_max"] <= 1.0
    assert data["backend"] == "warp" and data["env_step"] == "eager" and data["device"] == "cpu"
    assert data["steps_run"] <= STEPS
    assert set(data["summary"]["lanes"]) == {"0", "1"}
    for row in (*data["summary"]["lanes"].values(), data["summary"]["overall"]):
        assert set(metrics.METRIC_KEYS) <= set(row)
    assert data["summary"]["lanes"]["0"]["n_trials"] == 1
    trials = data["trials"]
    assert trials["lane"] == [0, 1]
    for key in (
        "pose_index",
        "seat_height",
        "terminated",
        "success",
        "steps",
        *metrics.METRIC_KEYS[2:],
        "t_rise_start_s",
        "rise_s",
    ):
        assert len(trials[key]) == 2, key
    assert all(1 <= n <= STEPS for n in trials["steps"])
    assert data["trials"]["success"] == [False, False]  # 1 s of an untrained policy cannot stand
    assert data["wall_time_s"]["rollout"] > 0 and data["notes"]
    md = data["table_markdown"]
    assert md.splitlines()[0].startswith("| Run | Success (%) | Fall (%) | Act. jit. |")
    assert "| Full |" in md and "lane 1 (seat" in md
    assert ("Steps past the joint's range" in md) == bool(data["joints_past_range"])
    assert data["summary"]["overall"]["success_released_test_pct"] == 0.0
    assert data["joints_at_clip_rising"] == {}  # no trial reached the gate: no rise to describe
    assert data["joints_at_edge_standing"] == {} and data["edge_rad"] > 0  # nor standing steps to describe
    assert "Success by the paper's released evaluator's test" in md
    assert (
        sum(
            data["failures"][c]
            for c in ("fell_before_gate", "fell_after_gate", "never_reached_gate", "unbalanced_final_second")
        )
        == 2
    )
    assert len(trials["failure"]) == 2 and None not in trials["failure"]
    assert "Why the 2 trials that are not successes fail:" in md
    with open(data["files"]["json"]) as f:
        json.load(f)  # strict JSON (NaN written as null)
    assert open(data["files"]["markdown"]).read().strip() == md


def test_same_checkpoint_seed_device_give_the_same_table(cli_runs):
    a, b = cli_runs
    assert a["table_markdown"] == b["table_markdown"]
    assert a["summary"] == b["summary"] and a["trials"] == b["trials"]


def test_checkpoints_are_recorded_relative_to_the_repository_when_inside_it(cli_runs, tmp_path):
    """A shipped evaluation file names resources/..., not the home folder of whoever ran it; others stay absolute."""
    inside = Path(STS_GYM_ROOT) / "resources" / "policies" / "g1_sts" / "model.pt"
    assert recorded_path(inside) == "resources/policies/g1_sts/model.pt"
    assert recorded_path(Path(STS_GYM_ROOT) / "logs" / ".." / "logs" / "run" / "model_5.pt") == "logs/run/model_5.pt"
    assert recorded_path(tmp_path / "model.pt") == str((tmp_path / "model.pt").resolve())
    assert Path(cli_runs[0]["checkpoint"]).is_absolute() and Path(cli_runs[0]["checkpoint"]).is_file()


def test_the_checkpoint_is_recorded_by_its_content_too(cli_runs, tmp_path):
    """checkpoint_sha256 is the hash of the file's bytes: it still names the policy once the file is moved."""
    ckpt = Path(cli_runs[0]["checkpoint"])
    assert cli_runs[0]["checkpoint_sha256"] == hashlib.sha256(ckpt.read_bytes()).hexdigest()
    assert cli_runs[1]["checkpoint_sha256"] == cli_runs[0]["checkpoint_sha256"]
    other = tmp_path / "model_2.pt"
    other.write_bytes(ckpt.read_bytes() + b"\0")
    assert file_sha256(other) == hashlib.sha256(other.read_bytes()).hexdigest() != cli_runs[0]["checkpoint_sha256"]


def test_the_release_readme_names_every_shipped_checkpoint_by_its_content():
    """Its SHA-256 table is what ties the older evaluation files (path only) to a file; a swapped model.pt fails."""
    release = Path(STS_GYM_ROOT) / "resources" / "policies" / "g1_sts"
    rows = re.findall(r"^\| `([^`]+\.pt)` \| (\d+) \| `([0-9a-f]{64})` \|$", (release / "README.md").read_text(), re.M)
    shipped = {p.relative_to(release).as_posix() for p in release.rglob("model*.pt")}
    assert shipped and {path for path, _, _ in rows} == shipped
    for path, iteration, sha in rows:
        assert file_sha256(release / path) == sha, path
        assert torch.load(release / path, map_location="cpu", weights_only=False)["iter"] == int(iteration), path


def test_beta_max_runs_the_same_trials_at_another_bound_beside_the_protocols_files(cli_runs, logdir):
    """--beta-max: the env runs at that bound, the file says it is off the protocol and does not replace
    evaluation.json in the same folder."""
    protocol_run = cli_runs[0]
    out = Path(protocol_run["files"]["json"]).parent
    before = Path(protocol_run["files"]["json"]).read_bytes()
    beta = 0.35
    data = evaluate_main(
        [*SMALL, "--logdir", str(logdir), "--load_run", "-1", "--out", str(out), "--beta-max", str(beta)]
    )
    assert Path(data["files"]["json"]).name == "evaluation_model_1_beta_0.35_seed5_lanes2_resets1_steps30.json"
    assert Path(protocol_run["files"]["json"]).read_bytes() == before
    assert protocol_run["protocol"]["beta_max_from"] == "checkpoint"
    assert protocol_run["protocol"]["beta_max"] != pytest.approx(beta)
    assert data["protocol"]["beta_max"] == pytest.approx(beta)
    assert data["protocol"]["beta_max_from"] == "request (off the protocol)"
    assert data["trials"]["pose_index"] == protocol_run["trials"]["pose_index"]
    assert data["trials"]["dof_jitter"] != protocol_run["trials"]["dof_jitter"]  # the bound scales every step
    assert "| Full at beta_max 0.35 |" in data["table_markdown"]


def test_evaluations_of_two_checkpoints_of_a_run_keep_both_files(logdir, capsys):
    """The files' names carry the checkpoint and the flags off the protocol (both used to be evaluation.json)."""
    small = [
        "--device",
        "cpu",
        "--lanes",
        "1",
        "--resets",
        "1",
        "--steps",
        "3",
        "--logdir",
        str(logdir),
        "--load_run",
        "-1",
    ]
    first = evaluate_main([*small, "--checkpoint", "1"])
    second = evaluate_main([*small, "--checkpoint", "0", "--seed", "4"])
    assert Path(first["files"]["json"]).name == "evaluation_model_1_lanes1_resets1_steps3.json"
    assert Path(second["files"]["json"]).name == "evaluation_model_0_seed4_lanes1_resets1_steps3.json"
    assert Path(first["files"]["json"]).parent == Path(second["files"]["json"]).parent
    assert json.loads(Path(first["files"]["json"]).read_text())["checkpoint_iteration"] == 1
    assert json.loads(Path(second["files"]["json"]).read_text())["checkpoint_iteration"] == 0
    again = evaluate_main([*small, "--checkpoint", "1"])  # the same evaluation again replaces its own file
    assert again["files"] == first["files"] and again["trials"] == first["trials"]


def test_an_evaluation_that_would_replace_another_checkpoints_file_stops_first(logdir, tmp_path, capsys, monkeypatch):
    """Two runs' model_1.pt evaluated into one --out (or other --set overrides): the file there is kept."""
    from sts_gym.tasks.g1_sts.eval import evaluator

    run = Path(get_load_path(str(logdir / "g1_sts"))).parent
    other = tmp_path / "logs" / "g1_sts" / "other_run"
    other.mkdir(parents=True)
    (other / "model_1.pt").write_bytes((run / "model_0.pt").read_bytes())  # another policy, the same file name
    out = tmp_path / "eval"
    small = ["--device", "cpu", "--lanes", "1", "--resets", "1", "--steps", "3", "--out", str(out)]
    kept = evaluate_main([*small, "--logdir", str(logdir), "--load_run", "-1", "--checkpoint", "1"])
    before = Path(kept["files"]["json"]).read_bytes()
    monkeypatch.setattr(evaluator, "evaluate", lambda *a, **k: pytest.fail("evaluated anyway"))
    for flags in (
        ["--logdir", str(tmp_path / "logs"), "--load_run", "other_run", "--checkpoint", "1"],
        ["--logdir", str(logdir), "--load_run", "-1", "--checkpoint", "1", "--set", "sim.nconmax=60"],
    ):
        with pytest.raises(SystemExit) as e:
            evaluate_main([*small, *flags])
        assert e.value.code == 2
        line = capsys.readouterr().err.strip().splitlines()[-1]
        assert line.startswith(f"error: {kept['files']['json']} holds another evaluation (")
        assert line.endswith(
            "is kept: pass --out <another folder> to write this one beside it, or remove that file to replace it"
        )
        assert Path(kept["files"]["json"]).read_bytes() == before


TRACE_STEPS = 60  # long enough for an untrained policy to fall: the per-trial masks are exercised


@pytest.fixture(scope="module")
def traced(cli_runs):
    ckpt = cli_runs[0]["checkpoint"]
    return evaluate(ckpt, lanes=2, resets=1, protocol=Protocol(steps=TRACE_STEPS), device="cpu", seed=5, trace="all")


def test_streaming_sums_match_metrics_on_the_full_trajectory(traced):
    """The on-device running sums equal metrics.py's functions applied to the recorded (T, N, ...) trajectories."""
    r, tr = traced, traced.trace
    alive = tr["alive"]
    assert alive.shape == (r.meta["steps_run"], 2)
    torch.testing.assert_close(alive.sum(dim=0), r.steps)
    dt, p = 0.02, Protocol(steps=TRACE_STEPS)
    expected = {
        "action_jitter": metrics.action_jitter(tr["actions"], alive),
        "S_q": metrics.joint_safety(tr["dof_pos"], *_limits(r), alive),
        "S_tau": metrics.torque_safety(tr["torques_cmd"], r.env_info["torque_limits"], alive),
        "energy_J": metrics.energy(tr["applied_torques"], tr["dof_vel"], dt, 200, alive),
        "t_stand_s": metrics.t_stand(tr["head_height"], p.head_gate, dt, alive),
    }
    cp = torch.stack([capture_point(tr["com"][t], tr["com_vel"][t]) for t in range(len(alive))])
    inside = torch.stack(
        [
            point_in_support_polygon(cp[t], tr["touch_pos"][t, :, :8, :2], tr["foot_corner_contact"][t])
            for t in range(len(alive))
        ]
    )
    expected["capture_inside"] = metrics.capture_point_inside_fraction(inside, alive)
    for k, v in expected.items():
        torch.testing.assert_close(r.per_trial[k], v.float(), equal_nan=True, msg=k)
    low, high = _limits(r)
    past = ((tr["dof_pos"] < low) | (tr["dof_pos"] > high)) & alive.bool()[..., None]  # (T, N, J)
    shares = past.sum(dim=(0, 1)).float() / alive.sum()
    expected_joints = {j: float(v) for j, v in zip(r.env_info["joint_names"], shares) if v > 0}
    assert r.joints_past_range.keys() == expected_joints.keys()
    for j, v in expected_joints.items():
        assert r.joints_past_range[j] == pytest.approx(v, rel=1e-5), j
    assert list(r.joints_past_range.values()) == sorted(r.joints_past_range.values(), reverse=True)
    # DoF jitter: q_{-1} is the seated start (the pose library row of each trial).
    seated = _seated_dof(r)
    torch.testing.assert_close(r.per_trial["dof_jitter"], metrics.dof_jitter(tr["dof_pos"], alive, seated))
    success = metrics.balanced_success(
        tr["head_height"], tr["com_vel"][..., :2], tr["trunk_tilt"], r.terminated, p.head_gate, 50
    )
    assert torch.equal(success, r.success)


def test_final_second_figures_match_the_trajectory(traced):
    """The released test's parts over the protocol's final second, per trial, against the recorded trajectory:
    the largest pelvis tilt and the capture point's share inside, NaN for a trial that did not live through it."""
    r, tr = traced, traced.trace
    alive, final = tr["alive"].bool(), r.meta["protocol"]["final_window_steps"]
    start = TRACE_STEPS - final
    window = alive[start:]
    whole = (window.sum(dim=0) == final) if len(alive) == TRACE_STEPS else torch.zeros(2, dtype=torch.bool)
    tilt = torch.stack([released_tilt(tr["pelvis_quat"][t]) for t in range(start, len(alive))])
    cp = torch.stack([capture_point(tr["com"][t], tr["com_vel"][t]) for t in range(start, len(alive))])
    inside = torch.stack(
        [
            point_in_support_polygon(cp[i], tr["touch_pos"][start + i, :, :8, :2], tr["foot_corner_contact"][start + i])
            for i in range(len(cp))
        ]
    )
    nan = torch.full((2,), math.nan)
    torch.testing.assert_close(
        r.per_trial["released_tilt_final_max"], torch.where(whole, tilt.max(dim=0).values, nan), equal_nan=True
    )
    torch.testing.assert_close(
        r.per_trial["capture_inside_final"], torch.where(whole, inside.float().mean(dim=0), nan), equal_nan=True
    )
    assert r.released_test["our_successes"] == int(r.success.sum()) == 0
    assert r.released_test["pelvis_tilt_final_max_of_ours_rad"] is None


def test_released_test_failures_say_which_part_fails():
    success = torch.tensor([True, True, True, False, True])
    released = torch.tensor([False, False, True, False, False])
    tilt = torch.tensor([0.52, 0.45, 0.10, 0.90, 0.30])
    capture = torch.tensor([1.0, 0.98, 1.0, 0.0, 0.5])
    out = released_test_failures(success, released, tilt, capture, 0.4)
    assert out["our_successes"] == 4 and out["released_successes"] == 1
    assert out["ours_failing_tilt"] == 2 and out["ours_failing_capture_point"] == 2
    assert out["pelvis_tilt_final_max_of_ours_rad"] == pytest.approx({"min": 0.10, "median": 0.375, "max": 0.52})


def test_failure_causes_say_why_each_trial_is_not_a_success():
    success = torch.tensor([True, False, False, False, False, False])
    terminated = torch.tensor([False, True, True, False, False, False])
    reached = torch.tensor([True, False, True, False, True, True])
    steps = {
        "head_low": torch.tensor([0, 3, 0, 50, 2, 0]),
        "com_fast": torch.tensor([0, 0, 9, 0, 1, 4]),
        "tilted": torch.tensor([0, 0, 0, 50, 0, 4]),
    }
    codes, parts, counts = failure_causes(success, terminated, reached, steps)
    assert codes == [
        None,
        "fell_before_gate",
        "fell_after_gate",
        "never_reached_gate",
        "unbalanced_final_second",
        "unbalanced_final_second",
    ]
    assert parts == [None, None, None, None, ["head_low", "com_fast"], ["com_fast", "tilted"]]
    assert counts == {
        "fell_before_gate": 1,
        "fell_after_gate": 1,
        "never_reached_gate": 1,
        "unbalanced_final_second": 2,
        "unbalanced_parts": {"head_low": 1, "com_fast": 2, "tilted": 1},
    }


def test_the_accumulator_counts_the_final_second_steps_that_break_the_balanced_test():
    """Scripted states on a real env, 6 steps with a final window of 2: trial 0 stands, then its COM moves too fast
    in the last step; trial 1 stays below the gate, tilted, to the end."""
    from sts_gym.tasks.g1_sts.eval.trials import TrialAccumulator

    env = _make_env("mujoco")
    p = Protocol(steps=6, final_window_s=0.04)
    env.reset_buf[:] = False
    env.terminated_buf[:] = False
    acc = TrialAccumulator(env, p)
    for t in range(p.steps):
        env.head_height = torch.tensor([1.3 if t >= 2 else 1.0, 1.0])
        env.com_vel = torch.zeros(2, 3)
        env.com_vel[0, 0] = 0.5 if t == 5 else 0.0
        env.trunk_tilt = torch.tensor([0.0, 0.6])
        last = t == p.steps - 1
        env.time_out_buf[:] = last
        env.reset_buf[:] = last
        acc.record(env)
    codes, parts, counts = acc.failure_causes()
    assert codes == ["unbalanced_final_second", "never_reached_gate"]
    assert parts == [["com_fast"], None]
    assert {k: v.tolist() for k, v in acc.final_failing_steps.items()} == {
        "head_low": [0.0, 2.0],
        "com_fast": [1.0, 0.0],
        "tilted": [0.0, 2.0],
    }
    assert counts["unbalanced_parts"] == {"head_low": 0, "com_fast": 1, "tilted": 0}


def _result_without_trials(**fields):
    """An EvalResult of two trials whose per-trial tensors are zeros: for what its markdown makes of `fields`."""
    from sts_gym.tasks.g1_sts.eval.result import EvalResult

    empty = torch.zeros(2)
    columns = dict(lane=empty, pose_index=empty, seat_height=empty, terminated=empty, success=empty, steps=empty)
    return EvalResult(per_trial={}, **columns, **fields)


def test_the_markdown_says_why_the_failed_trials_fail():
    row = {**{k: 1.0 for k in metrics.METRIC_KEYS}, "n_trials": 1.0}
    failures = {
        "fell_before_gate": 3,
        "fell_after_gate": 2,
        "never_reached_gate": 0,
        "unbalanced_final_second": 4,
        "unbalanced_parts": {"head_low": 1, "com_fast": 3, "tilted": 2},
    }
    result = _result_without_trials(
        summary={"lanes": {"0": row}, "overall": row},
        lane_heights=[0.3],
        failure=[None, "fell_before_gate"],
        unbalanced_parts=[None, None],
        failures=failures,
        meta={"protocol": {"com_speed_max": 0.15, "trunk_tilt_max": 0.4}},
    )
    assert (
        "Why the 9 trials that are not successes fail: 5 fell (3 before their head first reached the gate, 2 "
        "after), 0 ran to the end without reaching it, 4 stood but were not balanced through the final second "
        "(head at or below the gate in 1, COM speed at or above 0.15 m/s in 3, trunk tilt at or above 0.4 rad in 2 "
        "at some step of it; a trial can count under several)"
    ) in result.markdown()
    data = result.to_json()
    assert data["failures"] == failures and data["trials"]["failure"] == [None, "fell_before_gate"]
    result.failures = {
        **failures,
        "fell_before_gate": 0,
        "fell_after_gate": 0,
        "unbalanced_final_second": 0,
        "unbalanced_parts": {"head_low": 0, "com_fast": 0, "tilted": 0},
    }
    assert "Every trial is a success." in result.markdown()


def test_released_tilt_is_the_larger_of_pelvis_roll_and_pitch():
    half = lambda a: (math.cos(a / 2), math.sin(a / 2))  # noqa: E731
    quats = torch.tensor(
        [[1.0, 0.0, 0.0, 0.0], [half(0.3)[0], 0.0, half(0.3)[1], 0.0], [half(-0.2)[0], half(-0.2)[1], 0.0, 0.0]]
    )
    torch.testing.assert_close(released_tilt(quats), torch.tensor([0.0, 0.3, 0.2]))


def _limits(r):
    mjm = r.env_info["mj_model"]
    names = r.env_info["joint_names"]
    rng = np.array([mjm.joint(n).range for n in names])
    return torch.tensor(rng[:, 0], dtype=torch.float32), torch.tensor(rng[:, 1], dtype=torch.float32)


def _seated_dof(r):
    return r.env_info["seated_qpos"][:, r.env_info["qpos_idx"]]


def test_figures_of_a_rollout(traced, tmp_path, offscreen_gl):
    from sts_gym.tasks.g1_sts.eval import figures

    paths = figures.make_figures(traced, tmp_path, video=True, frames=3, video_seconds=0.2)
    for name in ("pitch_joints", "cop_locus", "stop_motion", "video"):
        assert (tmp_path / paths[name].rsplit("/", 1)[-1]).stat().st_size > 1000, name
    assert paths["trial"]["lane"] in (0, 1)


# ------------------------------------------------------------------------------------------ MuJoCo C backend
def _make_env(backend: str, seed: int = 11):
    env_cfg, _ = task_registry.get_cfgs("g1_sts")
    env_cfg.sim.backend = backend
    # Joint friction is a constraint the two solvers converge on differently (6e-4 rad apart after 10 steps, where
    # everything else agrees to 1e-6): leave it out, so this compares the models, not the friction solvers.
    env_cfg.control.joint_frictionloss = None
    env, _ = task_registry.make_env(
        "g1_sts", args=get_args(["--num_envs", "2", "--device", "cpu", "--seed", str(seed)]), env_cfg=env_cfg
    )
    lanes = torch.tensor([0, 7])
    env.set_evaluation_mode(lanes=lanes, poses=assign_poses(env.poses, lanes, seed=seed))
    env.reset()
    return env


def test_t_stand_splits_into_the_wait_and_the_rise_with_the_joints_at_the_clip_while_rising():
    """A scripted head height and action per step on a real env: the rise starts once the head is rise_start_m above
    its seated start, the rising steps run from there up to the gate, and a joint counts when its action is at the
    clip."""
    from sts_gym.tasks.g1_sts.eval.trials import TrialAccumulator

    env = _make_env("mujoco")
    p = Protocol(steps=10, rise_start_m=0.01)
    clip = float(env.cfg.control.clip_actions)
    env.head_height = torch.tensor([1.0, 1.0])
    env.reset_buf[:] = False  # as after a step in which no trial ended
    acc = TrialAccumulator(env, p)
    heads = [(1.0, 1.0), (1.005, 0.99), (1.02, 0.98), (1.1, 0.98), (1.3, 0.98), (1.3, 0.98)]
    for t, h in enumerate(heads):
        env.head_height = torch.tensor(h)
        a = torch.full_like(env.actions, 0.5 * clip)
        if t in (2, 3):
            a[0, 0] = clip  # trial 0, joint 0: at the clip in both rising steps
        if t == 3:
            a[0, 1] = -clip  # joint 1: in one of the two
        if t == 4:
            a[0, 2] = clip  # the step the gate is reached no longer counts as rising
        a[1] = clip  # trial 1 never rises: its steps at the clip count for nothing
        env.actions.copy_(a)
        acc.record(env)
    out = acc.per_trial()
    assert out["t_rise_start_s"][0].item() == pytest.approx(3 * 0.02)
    assert out["t_stand_s"][0].item() == pytest.approx(5 * 0.02)
    assert out["rise_s"][0].item() == pytest.approx(2 * 0.02)
    assert math.isnan(out["t_rise_start_s"][1].item()) and math.isnan(out["rise_s"][1].item())
    share = acc.joints_at_clip_rising(acc.first_stand >= 0)
    expected = torch.zeros(env.num_actions)
    expected[0], expected[1] = 1.0, 0.5
    torch.testing.assert_close(share, expected)
    torch.testing.assert_close(acc.joints_at_clip_rising(), expected)  # trial 1 has no rising step to add
    assert acc.joints_at_clip_rising(torch.tensor([False, True])).isnan().all()


def test_joints_at_the_edge_of_their_reach_are_counted_over_the_standing_steps_only():
    """A scripted head height and joint position per step on a real env: from the step the head first reaches the
    gate, a joint counts when it is within the PD-target margin plus EDGE_TOLERANCE of either stop."""
    from sts_gym.tasks.g1_sts.eval.trials import EDGE_TOLERANCE, TrialAccumulator

    env = _make_env("mujoco")
    p = Protocol(steps=10)
    env.reset_buf[:] = False
    acc = TrialAccumulator(env, p)
    assert acc.edge == pytest.approx(env.cfg.control.target_limit_margin + EDGE_TOLERANCE)
    mid = 0.5 * (env.q_low + env.q_high)
    for t, h in enumerate([(1.0, 1.0), (1.3, 1.0), (1.3, 1.0), (1.2, 1.0)]):
        env.head_height = torch.tensor(h)
        q = mid.expand(2, -1).clone()
        q[:, 0] = env.q_low[0] + 0.5 * acc.edge  # joint 0 at its lower edge throughout
        if t in (1, 3):
            q[:, 1] = env.q_high[1] - 0.5 * acc.edge  # joint 1 at its upper edge in two standing steps
        q[:, 2] = env.q_high[2] - 2.0 * acc.edge  # joint 2 near, but not at, its edge
        env.sim.qpos[:, env.qpos_idx] = q
        assert torch.equal(env.dof_pos, q)
        acc.record(env)
    # trial 0 stands from step 1 (three standing steps, below the gate again at step 3 included); trial 1 never
    share = acc.joints_at_edge_standing()
    expected = torch.zeros(env.num_actions)
    expected[0], expected[1] = 1.0, 2.0 / 3.0
    torch.testing.assert_close(share, expected)
    acc_none = TrialAccumulator(env, p)
    acc_none.record(env)  # the heads are below the gate: no standing step
    assert acc_none.joints_at_edge_standing().isnan().all()


def test_the_markdown_names_the_joints_mostly_at_the_edge_of_their_reach_while_standing():
    row = {**{k: 1.0 for k in metrics.METRIC_KEYS}, "n_trials": 1.0}
    result = _result_without_trials(
        summary={"lanes": {"0": row}, "overall": row},
        lane_heights=[0.3],
        joints_at_edge_standing={"right_elbow_joint": 1.0, "left_wrist_pitch_joint": 0.91, "waist": 0.04},
        edge_rad=0.1,
    )
    note = result.markdown().split("\n\n")[-1]
    assert note.startswith("Standing (from the head's first pass of the gate), joints at the edge of their reach")
    assert "within 0.10 rad of a stop" in note
    assert note.endswith("right_elbow_joint 100%, left_wrist_pitch_joint 91%")  # waist, below 5%, left out
    assert result.to_json()["joints_at_edge_standing"]["waist"] == 0.04
    result.joints_at_edge_standing = {}
    assert "edge of their reach" not in result.markdown()


def test_the_markdown_names_the_two_parts_of_t_stand_and_the_joints_mostly_at_the_clip():
    def row(start, rise):
        return {**{k: 1.0 for k in metrics.METRIC_KEYS}, "n_trials": 1.0, "t_rise_start_s": start, "rise_s": rise}

    result = _result_without_trials(
        summary={"lanes": {"0": row(1.2, 4.4), "1": row(0.8, 1.8)}, "overall": row(1.0, 3.1)},
        lane_heights=[0.3, 0.4],
        joints_at_clip_rising={"knee": 0.93, "hip": 0.25, "ankle": 0.24},
        meta={"protocol": {"rise_start_m": 0.02}},
    )
    note = result.markdown().split("\n\n")[-1]
    assert note.startswith(
        "t_stand in two parts (means, seconds): until the head is 2 cm above its seated start 1.00, "
        "then to the gate 3.10 (per lane: 1.20 + 4.40 / 0.80 + 1.80)"
    )
    assert note.endswith("in this share of the steps: knee 93%, hip 25%")  # ankle, below a quarter, left out
    result.summary["overall"]["rise_s"] = math.nan  # no trial rose to the gate: no note
    assert "t_stand in two parts" not in result.markdown()


def test_mujoco_c_and_warp_give_the_same_trajectory():
    """10 control steps from the same seated starts (lowest and highest chair), the same actions.

    Warp runs in float32, MuJoCo C in float64, and mujoco_warp's Newton solver stops on its own tolerance, so the
    two drift apart slowly. Measured on CPU: about 1e-6 rad after 10 steps (100 substeps from contact-rich seated
    starts); atol=1e-4 leaves room for other platforms and Warp versions while catching any real mismatch
    (a wrong seat height, gain or substep count moves the joints by 1e-2 or more within 10 steps).
    """
    envs = [_make_env("warp"), _make_env("mujoco")]
    assert isinstance(envs[0].sim, BatchedSim) and isinstance(envs[1].sim, MujocoCSim)
    torch.testing.assert_close(envs[0].sim.qpos, envs[1].sim.qpos, atol=0, rtol=0)
    gen = torch.Generator().manual_seed(0)
    worst = 0.0
    for _ in range(10):
        a = 0.5 * torch.randn(2, 29, generator=gen)
        for env in envs:
            env.step(a)
        d = (envs[0].sim.qpos - envs[1].sim.qpos).abs().max().item()
        worst = max(worst, d)
        assert not envs[0].reset_buf.any() and not envs[1].reset_buf.any()
    assert worst < 1e-4, f"warp vs mujoco qpos differ by {worst:.2e}"
    torch.testing.assert_close(envs[0].head_height, envs[1].head_height, atol=1e-4, rtol=0)
    torch.testing.assert_close(envs[0].touch_force, envs[1].touch_force, atol=5.0, rtol=0.05)


def test_mujoco_c_sim_has_the_batched_sim_interface():
    import mujoco

    from sts_gym.sim.ids import geom_id
    from sts_gym.tasks.g1_sts.poses.library import default_model_path

    mjm = mujoco.MjModel.from_xml_path(str(default_model_path()))
    a, b = BatchedSim(mjm, 3, "cpu"), MujocoCSim(mjm, 3, "cpu", num_threads=2)
    names = (
        "qpos qvel ctrl qacc qacc_warmstart qfrc_applied xfrc_applied xpos xquat xipos site_xpos site_xmat "
        "geom_xpos subtree_com cvel sensordata actuator_force time nacon nefc overflow contact_geom "
        "contact_worldid contact_dist"
    ).split()
    for n in names:
        assert getattr(a, n).shape == getattr(b, n).shape and getattr(a, n).dtype == getattr(b, n).dtype, n
    assert a.model_fields["geom_pos"].shape == b.model_fields["geom_pos"].shape
    # masked reset + a moved seat, then kinematics: only world 1 changes, the seat moves where asked
    seat = geom_id(mjm, "seat")
    before = b.qpos.clone()
    q = b.qpos.clone()
    q[:, 2] += 0.1
    mask = torch.tensor([False, True, False])
    b.reset_worlds(mask, q)
    pos = b.model_fields["geom_pos"][:, seat].clone()
    pos[:, 2] = torch.tensor([-0.5, 0.1, 0.2])
    b.set_static_geom_pos(seat, pos)
    b.kinematics()
    assert torch.equal(b.qpos[[0, 2]], before[[0, 2]]) and b.qpos[1, 2] == pytest.approx(float(before[1, 2]) + 0.1)
    torch.testing.assert_close(b.geom_xpos[:, seat], pos)
    b.ctrl.copy_(b.qpos[:, 7:])
    b.step()
    assert b.buffer_usage()["max_contacts_total"] >= 0
    b.check_overflow()
    b.close()


# ------------------------------------------------------------------------------------------ bad input
def test_missing_checkpoint_names_the_folder_searched(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        evaluate_main([*SMALL, "--logdir", str(tmp_path), "--load_run", "-1"])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and str(tmp_path / "g1_sts") in err


@pytest.mark.parametrize(
    "flags, message",
    [
        (["--lanes", "0"], "--lanes must be >= 1"),
        (["--resets", "-2"], "--resets must be >= 1"),
        (["--steps", "0"], "--steps must be >= 1"),
        (["--lanes", "3", "--seat-heights", "0.31", "0.42"], "conflicts with 2 --seat-heights"),
        (["--num_envs", "8"], "the batch is --lanes x --resets"),
        (["--beta-max", "0"], "--beta-max must be a positive number"),
        (["--beta-max", "nan"], "--beta-max must be a positive number"),
    ],
)
def test_bad_protocol_flags_are_rejected(flags, message, capsys):
    with pytest.raises(SystemExit) as e:
        evaluate_main(["--device", "cpu", *flags])
    assert e.value.code == 2
    assert message in capsys.readouterr().err


def test_more_lanes_than_the_library_has(logdir, capsys):
    env_cfg, _ = task_registry.get_cfgs("g1_sts")
    library = np.load(env_cfg.asset.pose_library.format(STS_GYM_ROOT=STS_GYM_ROOT))
    n = len(json.loads(str(library["meta"]))["lane_heights"])
    with pytest.raises(SystemExit) as e:
        evaluate_main(
            ["--device", "cpu", "--lanes", str(n + 1), "--resets", "1", "--logdir", str(logdir), "--load_run", "-1"]
        )
    assert e.value.code == 2
    assert capsys.readouterr().err.strip().splitlines()[-1] == (
        f"error: --lanes must be in 1..{n} (the pose library's lanes), got {n + 1}"
    )


@pytest.mark.parametrize(
    "damage, fault",
    [("garbage", "is corrupt or unreadable"), ("nan_seat", "is corrupt: seat_height holds NaN/inf in 1 of")],
)
def test_a_corrupt_pose_library_is_one_error_line(logdir, tmp_path, capsys, damage, fault):
    env_cfg, _ = task_registry.get_cfgs("g1_sts")
    path = tmp_path / "poses.npz"
    if damage == "garbage":
        path.write_bytes(b"not a zip archive" * 10)
    else:
        arrays, meta = read_library_file(env_cfg.asset.pose_library.format(STS_GYM_ROOT=STS_GYM_ROOT))
        arrays["seat_height"][5] = np.nan
        save_library({**arrays, "meta": meta}, path)
    with pytest.raises(SystemExit) as e:
        evaluate_main(
            [
                *SMALL,
                "--logdir",
                str(logdir),
                "--load_run",
                "-1",
                "--out",
                str(tmp_path / "eval"),
                "--set",
                f"asset.pose_library={path}",
            ]
        )
    assert e.value.code == 2
    line = capsys.readouterr().err.strip().splitlines()[-1]
    assert line.startswith(f"error: pose library {path} {fault}") and "make_pose_library.py" in line
    assert not (tmp_path / "eval").exists()


def test_ablate_tables_given_runs(cli_runs, tmp_path):
    from sts_gym.tasks.g1_sts.scripts.ablate import main as ablate_main

    ckpt = cli_runs[0]["checkpoint"]
    run = str(Path(ckpt).parent)
    data = ablate_main(
        [
            "--device",
            "cpu",
            "--variants",
            "full",
            "cop_off",
            "--runs",
            f"full={run}",
            f"cop_off={ckpt}",
            "--lanes",
            "1",
            "--resets",
            "1",
            "--steps",
            "10",
            "--out",
            str(tmp_path),
        ]
    )
    assert list(data["variants"]) == ["full", "cop_off"]
    ((cop_off,), (full,)) = data["variants"]["cop_off"], data["variants"]["full"]
    assert cop_off["checkpoint"] == ckpt and full["checkpoint"] == ckpt
    assert (
        cop_off["training_seed"]
        == full["training_seed"]
        == json.loads((Path(run) / "train_cfg.json").read_text())["seed"]
    )
    lines = (tmp_path / "ablation.md").read_text().splitlines()
    assert lines[2].startswith("| Full |") and lines[3].startswith("| COP-off (no measured-COP shaping) |")
    # the same checkpoint on the same trials: no trial stands with only one of them
    (pair,) = data["paired"]
    assert (pair["variant"], pair["only_full"], pair["only_variant"], pair["mcnemar_p"]) == ("cop_off", 0, 0, 1.0)
    assert pair["full_run"] == run and pair["trials"] == 1
    assert "| COP-off | " in lines[-1] and lines[-1].endswith("| 0 | 0 | 1 |")
    with pytest.raises(SystemExit):
        ablate_main(["--variants", "full", "omega_off", "--runs", f"full={run}"])  # omega_off: no run, no --train


def test_ablate_tables_several_runs_a_variant_each_paired_with_the_full_run_of_its_seed(cli_runs, tmp_path):
    from sts_gym.tasks.g1_sts.scripts.ablate import main as ablate_main

    ckpt = Path(cli_runs[0]["checkpoint"])
    seeds = {}
    for name, seed in (("full_s1", 1), ("full_s2", 2), ("omega_s2", 2)):
        run = tmp_path / name
        run.mkdir()
        shutil.copy(ckpt, run / ckpt.name)
        (run / "train_cfg.json").write_text(json.dumps({"seed": seed}))
        seeds[name] = str(run)
    base = ["--device", "cpu", "--lanes", "1", "--resets", "1", "--steps", "10", "--no-progress"]
    runs = ["--runs", f"full={seeds['full_s1']}", f"full={seeds['full_s2']}", f"omega_off={seeds['omega_s2']}"]
    data = ablate_main([*base, "--variants", "full", "omega_off", *runs, "--out", str(tmp_path / "out")])
    assert [e["training_seed"] for e in data["variants"]["full"]] == [1, 2]
    (pair,) = data["paired"]
    assert pair["training_seed"] == pair["full_training_seed"] == 2 and pair["full_run"] == seeds["full_s2"]
    md = (tmp_path / "out" / "ablation.md").read_text()
    assert "| Full, seed 1 |" in md and "| Full, seed 2 |" in md and "| Omega-off (no sagittal pitch-momentum) |" in md
    twice = ["--runs", f"full={seeds['full_s2']}", f"full={seeds['full_s2']}"]
    at_2ms = ["--set", "sim.dt=0.002", "--set", "sim.substeps=10"]  # --set applies to the evaluated env
    data = ablate_main([*base, *at_2ms, "--variants", "full", *twice, "--out", str(tmp_path / "out2")])
    assert data["paired"] == []  # nothing but the full method: nothing to pair
    assert data["variants"]["full"][0]["protocol"]["config_overrides"] == ["sim.dt=0.002", "sim.substeps=10"]
    md = (tmp_path / "out2" / "ablation.md").read_text()
    assert "| Full, run 1 |" in md and "| Full, run 2 |" in md  # one seed twice: told apart by their order


def test_ablate_train_seeds_need_train_and_differ(capsys):
    from sts_gym.tasks.g1_sts.scripts.ablate import main as ablate_main

    for bad, said in (
        (["--train-seeds", "1", "2", "--runs", "full=x", "--variants", "full"], "--train-seeds is for --train"),
        (["--train", "--train-seeds", "1", "1"], "--train-seeds repeats a seed"),
    ):
        with pytest.raises(SystemExit) as e:
            ablate_main(bad)
        assert e.value.code == 2 and said in capsys.readouterr().err


def test_bad_backend_is_rejected(capsys):
    with pytest.raises(SystemExit):
        evaluate_main(["--backend", "bullet"])
    assert "invalid choice" in capsys.readouterr().err


def test_eval_request_checks_its_arguments(tmp_path):
    """evaluate()'s first step: bad arguments fail before any config, library or env is built."""
    ckpt = tmp_path / "model_0.pt"
    ckpt.write_bytes(b"")
    ok = {"checkpoint": str(ckpt), "device": "cpu"}
    request = EvalRequest(**ok, seed=-1, overrides=("control.joint_frictionloss=0",))
    assert request.checkpoint == ckpt and request.device == "cpu" and 0 <= request.seed <= MAX_SEED
    assert request.overrides == ["control.joint_frictionloss=0"] and request.protocol == Protocol()
    for bad, message in [
        ({"resets": 0}, "resets must be >= 1"),
        ({"backend": "bullet"}, "backend must be 'warp' or 'mujoco'"),
        ({"trace": "some"}, "trace must be 'none', 'lanes' or 'all'"),
        ({"checkpoint": tmp_path / "missing.pt"}, "checkpoint not found"),
        ({"lanes": 2, "seat_heights": [0.3]}, "--lanes 2 conflicts with 1 --seat-heights"),
        ({"seat_heights": []}, "seat_heights is empty"),
        ({"seed": -2}, r"seed must be -1 \(random\)"),
        ({"device": "tpu"}, "Unknown device"),
        ({"beta_max": -0.6}, "beta_max must be a positive number"),
    ]:
        with pytest.raises((ValueError, FileNotFoundError), match=message):
            EvalRequest(**{**ok, **bad})


def test_ablate_trains_each_missing_variant_once_a_seed_with_its_ablation_flag(tmp_path, monkeypatch):
    """train_variant's child command (train.py is not run: the folder it would write is made in its place)."""
    from sts_gym.tasks.g1_sts.scripts import ablate

    calls = []

    def fake_run(cmd, check):
        calls.append(cmd)
        name = cmd[cmd.index("--run_name") + 1]
        (tmp_path / "g1_sts" / f"2026-01-01_00-00-0{len(calls)}_{name}").mkdir(parents=True)

    monkeypatch.setattr(ablate.subprocess, "run", fake_run)
    args = ablate.parse_args(["--train", "--train-seeds", "3", "4", "--variants", "cop_off", "--logdir", str(tmp_path)])
    runs = [ablate.train_variant("cop_off", args, s) for s in args.train_seeds]
    assert [r.name for r in runs] == ["2026-01-01_00-00-01_cop_off_s3", "2026-01-01_00-00-02_cop_off_s4"]
    for cmd, seed in zip(calls, (3, 4)):
        assert cmd[cmd.index("--ablation") + 1] == "cop_off" and cmd[cmd.index("--seed") + 1] == str(seed)
    assert ablate.train_variant("full", args, None).name == "2026-01-01_00-00-03_full"  # the task's own seed
    assert "--ablation" not in calls[-1] and "--seed" not in calls[-1]
