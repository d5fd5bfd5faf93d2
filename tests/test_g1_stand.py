"""The g1_stand env on Warp's CPU device: stepping, resets at standing references, pushes, the push curriculum,
the actuation holding a standing reference without assist, a 2-iteration training run, and play.py (export, video,
the evaluation mode's fixed pushes, one force per env) and evaluate.py's push sweep on it."""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch

import sts_gym.tasks  # noqa: F401
from sts_gym import STS_GYM_ROOT
from sts_gym.envs.base.humanoid import Humanoid
from sts_gym.envs.base.rollout_checks import UnsupportedEvaluationOption
from sts_gym.scripts import play as play_script
from sts_gym.scripts import train as train_script
from sts_gym.scripts.evaluate import main as evaluate_main
from sts_gym.tasks.g1_stand.g1_stand import PushCurriculum
from sts_gym.tasks.g1_stand.push_sweep import SCHEMA as PUSH_SCHEMA
from sts_gym.utils.checkpoints import file_sha256
from sts_gym.utils.cli import get_args
from sts_gym.utils.run_folders import get_load_path
from sts_gym.utils.task_registry import task_registry

N = 4


def make_env(n: int = N, **push):
    cfg, _ = task_registry.get_cfgs("g1_stand")
    for key, value in push.items():
        setattr(cfg.push, key, value)
    env, _ = task_registry.make_env("g1_stand", args=get_args(["--num_envs", str(n), "--device", "cpu"]), env_cfg=cfg)
    return env


@pytest.fixture(scope="module")
def env():
    return make_env()


def test_steps_with_finite_observations_and_rewards(env):
    env.reset()
    env.cfg.env.log_interval = 1
    for _ in range(3):
        obs, rew, _, extras = env.step(torch.zeros(N, env.num_actions))
    assert obs["policy"].shape == (N, 96) and obs["critic"].shape[1] > 96  # beta_max is fixed: not observed
    assert torch.isfinite(obs["policy"]).all() and torch.isfinite(obs["critic"]).all() and torch.isfinite(rew).all()
    assert {"Curriculum/push_force_p50", "Curriculum/survived_push_mean"} <= set(extras["log"])
    assert {f"Episode/rew_{k}" for k in env.reward_names} <= set(extras["log"])
    torch.testing.assert_close(env.beta_max, torch.full((N,), 0.6))
    env.cfg.env.log_interval = 24


def test_resets_start_at_standing_references(env):
    env.reset()
    ref = env.poses.standing_qpos[env.pose_idx]
    base = torch.ones(ref.shape[1], dtype=torch.bool)
    base[env.qpos_idx] = False
    torch.testing.assert_close(env.sim.qpos[:, base], ref[:, base])  # the floating base exactly
    assert (env.dof_pos - ref[:, env.qpos_idx]).abs().max() <= env.cfg.init.joint_noise + 1e-6
    torch.testing.assert_close(env.q_ref, ref[:, env.qpos_idx])
    assert (env.head_height - env.head_ref).abs().max() < 0.05


def test_the_scene_is_a_bare_floor(env):
    m = env.mj_model
    names = [m.body(i).name for i in range(m.nbody)] + [m.geom(i).name for i in range(m.ngeom)]
    assert not [n for n in names + [m.sensor(i).name for i in range(m.nsensor)] if "seat" in n or "chair" in n]
    robot = m.body_rootid == m.body_rootid[env.root_body]
    world = [m.geom(g).name for g in range(m.ngeom) if not robot[m.geom_bodyid[g]]]
    assert world == ["floor"]  # the only thing besides the robot
    assert env.cfg.asset.scene_xml.endswith("resources/robots/g1/scene_floor.xml")


def test_the_task_folder_imports_no_other_tasks_config():
    folder = Path(STS_GYM_ROOT) / "sts_gym" / "tasks" / "g1_stand"
    imported = []
    for path in sorted(folder.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom):
                imported.append(node.module or "")
            elif isinstance(node, ast.Import):
                imported += [a.name for a in node.names]
    others = [n for n in imported if n.startswith("sts_gym.tasks.") and not n.startswith("sts_gym.tasks.g1_stand")]
    assert not [n for n in others if n.endswith("_config")], others


def test_a_push_acts_on_the_pelvis_with_its_levels_force_for_its_duration(env):
    env.reset()
    env.push_curriculum.level.fill_(5)
    env.push_countdown.fill_(0)  # due now
    actions = torch.zeros(N, env.num_actions)
    env.step(actions)
    force = env.sim.xfrc_applied[:, env.root_body]
    torch.testing.assert_close(torch.linalg.vector_norm(force[:, :2], dim=1), torch.full((N,), 100.0))
    assert (force[:, 2:] == 0).all()
    others = torch.ones(env.mj_model.nbody, dtype=torch.bool)
    others[env.root_body] = False
    assert (env.sim.xfrc_applied[:, others] == 0).all()
    for _ in range(env.push_duration - 1):
        env.step(actions)
        assert env.push_acting.all()
    env.step(actions)
    assert not env.push_acting.any()
    assert (env.push_countdown > 0).all()  # the next push is drawn, not due yet
    torch.testing.assert_close(env.episode_max_push, torch.full((N,), 100.0))


def test_the_curriculum_moves_up_after_a_survived_episode_and_down_after_a_fall(env):
    cur = PushCurriculum(3, "cpu", force_step=20.0, num_levels=3)
    cur.update(torch.tensor([True, True, False]), torch.tensor([False, False, True]))
    assert cur.level.tolist() == [1, 1, 0]  # level 0 is the floor
    cur.update(torch.tensor([True, False, False]), torch.tensor([False, True, False]))
    assert cur.level.tolist() == [2, 0, 0]
    cur.update(torch.tensor([True, False, False]), torch.tensor([False, False, False]))
    assert cur.level.tolist() == [2, 0, 0] and cur.force.tolist() == [40.0, 0.0, 0.0]  # the top is the ceiling

    env.reset()  # in the env: a time-out is one up, a fall one down
    env.push_curriculum.level.fill_(3)
    env.episode_length_buf.fill_(env.max_episode_length - 1)
    fallen = env.sim.qpos.clone()
    fallen[0, 3:7] = torch.tensor([0.7071, 0.7071, 0.0, 0.0])  # world 0 lies on its side, in the air
    env.sim.qpos.copy_(fallen)
    env.step(torch.zeros(N, env.num_actions))
    assert env.push_curriculum.level.tolist() == [2, 4, 4, 4]
    assert (env.episode_length_buf == 0).all()


def test_the_servos_hold_standing_references_up_without_pushes_or_assist():
    """The actuation check: position servos aimed at a standing reference (the paper's kp 200 and damping, the
    G1's torque limits, no policy, no assist, no pushes) bear the robot's weight without sagging.

    Passive, the hold is only marginally stable: of these 16 references, 2 tip over between 1.8 and 2 s (5 by
    2.4 s, on Warp and MuJoCo C alike; with kp 400 none do), so standing longer is the policy's balance to learn.
    """
    cfg, _ = task_registry.get_cfgs("g1_stand")
    cfg.push.enabled, cfg.init.joint_noise = False, 0.0
    env, _ = task_registry.make_env("g1_stand", args=get_args(["--num_envs", "16", "--device", "cpu"]), env_cfg=cfg)
    torch.manual_seed(0)
    env.reset()
    up = torch.ones(16, dtype=torch.bool)
    for step in range(int(2.0 / env.dt)):
        env.sim.ctrl.copy_(env.q_ref)  # the servos aim at the reference: what a PD hold of it is
        env.sim.step()
        env.post_physics_step()
        up &= ~env.terminated_buf
        if step + 1 == int(0.5 / env.dt):  # no joint sags under the load (later, the tipping ones lean)
            assert (env.head_height - env.head_ref).abs().max() < 0.02
        if step + 1 == int(1.5 / env.dt):
            assert up.all(), "the PD servos let the robot fall within 1.5 s at a standing reference"
    assert int(up.sum()) >= 12
    assert (env.sim.xfrc_applied == 0).all()


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> Path:
    logdir = tmp_path_factory.mktemp("stand_logs")
    args = train_script.parse_args(
        [
            "--task=g1_stand",
            "--device",
            "cpu",
            "--num_envs",
            "4",
            "--max_iterations",
            "2",
            "--headless",
            "--logdir",
            str(logdir),
        ]
    )
    train_script.train(args)
    return logdir


def test_train_two_iterations_on_the_cpu_writes_a_checkpoint(trained):
    ckpt = Path(get_load_path(str(trained / "g1_stand")))
    assert ckpt.is_file()
    state = torch.load(ckpt, weights_only=False)
    assert len(state["infos"]["env_state"]["push_curriculum"]["level"]) == 4


def _play(trained: Path, out: Path, *extra: str) -> dict:
    return play_script.play(
        play_script.parse_args(
            [
                "--task=g1_stand",
                "--load_run",
                "-1",
                "--logdir",
                str(trained),
                "--device",
                "cpu",
                "--seconds",
                "0.1",
                "--out",
                str(out),
                *extra,
            ]
        )
    )


def test_play_exports_the_policy(trained, tmp_path, capsys, env):
    result = _play(trained, tmp_path, "--no-video")
    assert (tmp_path / "policy.pt").is_file() and (tmp_path / "policy.onnx").is_file()
    jit = torch.jit.load(str(tmp_path / "policy.pt"))
    width = env.policy_observations().shape[1]
    assert jit(torch.zeros(1, width)).shape == (1, env.num_actions)
    assert len(result["head_height"]) == 5 and "video" not in result
    assert "[play] no pushes: head" in capsys.readouterr().out


def test_play_records_video(trained, tmp_path, offscreen_gl):
    result = _play(trained, tmp_path, "--push_force", "50")
    assert Path(result["video"]).stat().st_size > 0


def _pelvis_push_forces(env, seconds: float = 0.3) -> torch.Tensor:
    """(T, N) the horizontal force on every env's pelvis at each step of a zero-action rollout from a reset."""
    env.reset()
    forces = []
    with torch.inference_mode():
        for _ in range(int(seconds / env.dt)):
            env.step(torch.zeros(env.num_envs, env.num_actions))
            forces.append(torch.linalg.vector_norm(env.sim.xfrc_applied[:, env.root_body, :2], dim=1))
    return torch.stack(forces)


def test_evaluation_mode_pushes_with_the_fixed_force_and_freezes_the_curriculum():
    env = make_env(interval_s=(0.1, 0.1), duration_s=0.04)
    env.push_curriculum.level.fill_(3)
    env.set_evaluation_mode(push_force=70.0)
    assert env.evaluation and not env.cfg.noise.add_noise
    acting = _pelvis_push_forces(env)
    assert (acting > 0).any()
    torch.testing.assert_close(acting[acting > 0], torch.full_like(acting[acting > 0], 70.0))
    assert env.push_curriculum.level.tolist() == [3] * N
    assert "70 N" in env.evaluation_label(0)


def test_evaluation_mode_without_a_force_pushes_nothing():
    env = make_env(interval_s=(0.1, 0.1), duration_s=0.04)
    env.push_curriculum.level.fill_(5)
    env.set_evaluation_mode()
    env.reset()
    with torch.inference_mode():
        for _ in range(int(0.3 / env.dt)):
            env.step(torch.zeros(env.num_envs, env.num_actions))
            assert (env.sim.xfrc_applied == 0).all()
    assert env.evaluation_label(0) == "no pushes"


def test_evaluation_options_of_another_task_are_a_clear_error(env):
    with pytest.raises(UnsupportedEvaluationOption, match="lanes"):
        Humanoid.set_evaluation_mode(env, lanes=torch.zeros(N, dtype=torch.long))
    with pytest.raises(ValueError, match="push_force"):
        env.set_evaluation_mode(push_force=-1.0)


@pytest.mark.parametrize(
    "task,flag,applies_to", [("g1_stand", ["--lane", "3"], "g1_sts"), ("g1_sts", ["--push_force", "50"], "g1_stand")]
)
def test_play_rejects_a_flag_of_another_task_before_building_anything(tmp_path, task, flag, applies_to):
    args = play_script.parse_args(
        [f"--task={task}", "--load_run", "-1", "--logdir", str(tmp_path), "--device", "cpu", "--no-video", *flag]
    )
    message = f"{flag[0]} does not apply to --task={task}.*{applies_to}"
    with pytest.raises(UnsupportedEvaluationOption, match=message):
        play_script.play(args)


def test_play_script_names_a_flag_of_another_task_in_one_line(tmp_path):
    r = subprocess.run(
        [
            sys.executable,
            str(Path(play_script.__file__)),
            "--task=g1_stand",
            "--lane",
            "2",
            "--device",
            "cpu",
            "--no-video",
            "--logdir",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 2, r.stderr
    assert r.stderr.strip().splitlines()[-1].startswith("error: --lane does not apply to --task=g1_stand")


def test_evaluation_mode_gives_every_env_its_own_force():
    """A sequence of forces is cycled over the envs; every push of env i has env i's magnitude, and only its."""
    env = make_env(interval_s=(0.1, 0.1), duration_s=0.04)
    env.set_evaluation_mode(push_force=[0.0, 30.0, 60.0])  # 4 envs: 0, 30, 60, 0 N
    torch.testing.assert_close(env.push_magnitude, torch.tensor([0.0, 30.0, 60.0, 0.0]))
    acting = _pelvis_push_forces(env)
    assert (acting[:, [0, 3]] == 0).all()
    for i, force in ((1, 30.0), (2, 60.0)):
        pushed = acting[:, i][acting[:, i] > 0]
        assert pushed.numel() >= 2 * env.push_duration  # two pushes at least in 0.3 s
        torch.testing.assert_close(pushed, torch.full_like(pushed, force))
    assert "60 N" in env.evaluation_label(2) and env.evaluation_label(3) == "no pushes"

    env.set_evaluation_mode(push_force=torch.tensor([5.0, 6.0, 7.0, 8.0]))  # one per env
    assert env.push_magnitude.tolist() == [5.0, 6.0, 7.0, 8.0]
    env.set_evaluation_mode(push_force=40)  # play.py's scalar form
    assert env.push_magnitude.tolist() == [40.0] * N
    for bad, message in (
        ([10.0, -5.0], r"got \[-5.0\]"),
        ([], "shape"),
        ([[1.0], [2.0]], "1-D"),
        ([1.0, float("nan")], "finite"),
    ):
        with pytest.raises(ValueError, match=message):
            env.set_evaluation_mode(push_force=bad)


def _sweep(trained: Path, out: Path, *extra: str) -> dict:
    """Two forces x 1 trial for 0.3 s, a push every 0.1 s (so that pushes come within it)."""
    return evaluate_main(
        [
            "--task=g1_stand",
            "--load_run",
            "-1",
            "--logdir",
            str(trained),
            "--device",
            "cpu",
            "--forces",
            "0",
            "200",
            "--resets",
            "1",
            "--seconds",
            "0.3",
            "--out",
            str(out),
            "--set",
            "push.interval_s=(0.1, 0.1)",
            "--set",
            "push.duration_s=0.04",
            *extra,
        ]
    )


@pytest.mark.parametrize("backend", ["warp", "mujoco"])
def test_evaluate_sweeps_pushes_and_writes_the_table(trained, tmp_path, backend):
    data = _sweep(trained, tmp_path, "--backend", backend)
    ckpt = Path(data["checkpoint"]).stem  # the run's latest model_<it>.pt; 1 trial per force, 2 forces, 0.3 s
    stem = f"evaluation_push_{ckpt}{'' if backend == 'warp' else '_mujoco'}_resets1_forces_0_200_seconds0.3"
    assert data["files"]["json"] == str(tmp_path / f"{stem}.json")
    assert data["schema"] == PUSH_SCHEMA and data["task"] == "g1_stand" and data["backend"] == backend
    proto = data["protocol"]
    assert proto["forces_N"] == [0.0, 200.0] and proto["resets_per_force"] == 1 and proto["num_trials"] == 2
    assert proto["steps"] == 15 and proto["seconds"] == pytest.approx(0.3) and proto["observation_noise"] is False
    assert proto["deterministic_policy"] is True and proto["beta_max"] == pytest.approx(0.6)
    trials = data["trials"]
    assert trials["force_N"] == [0.0, 200.0]
    assert trials["pushes"][0] == 0 and trials["pushes"][1] >= 1  # 0 N pushes nothing
    for survived, fall, steps, tilt in zip(
        trials["survived"], trials["fall_time_s"], trials["steps"], trials["max_tilt_rad"]
    ):
        assert 1 <= steps <= 15 and 0 < tilt < 3.2
        assert steps == 15 if survived else fall == pytest.approx(steps * 0.02)
        assert (fall is None) == survived
    rows = data["summary"]["forces"]
    assert [r["force_N"] for r in rows] == [0.0, 200.0] and [r["trials"] for r in rows] == [1, 1]
    for row, survived in zip(rows, trials["survived"]):
        assert row["survival_pct"] == 100.0 * survived and row["survived"] == int(survived)
    overall = data["summary"]["overall"]
    assert {"max_force_survived_90", "max_force_survived_50", "survival_pct", "trials"} <= set(overall)
    md = (tmp_path / f"{stem}.md").read_text()
    assert md.startswith("| Force (N) | Trials | Survived (%) | Mean fall time (s) |") and "| 200 | 1 |" in md
    json.loads((tmp_path / f"{stem}.json").read_text())  # strict JSON (NaN written as null)


def test_evaluate_rejects_sit_to_stand_flags_for_g1_stand(trained, tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        _sweep(trained, tmp_path, "--lanes", "2", "--figures")
    assert e.value.code == 2
    line = capsys.readouterr().err.strip()
    assert line == (
        "error: --lanes, --figures do not apply to --task=g1_stand, whose evaluation is the push sweep: "
        "they are the sit-to-stand protocol's"
    )
    assert not tmp_path.joinpath("evaluation_push.json").exists()


def test_the_shipped_policy_stands_through_50_newton_pushes(tmp_path):
    """resources/policies/g1_stand (the default checkpoint without --load_run): 3 s, a 50 N push every second."""
    data = evaluate_main(
        [
            "--task=g1_stand",
            "--device",
            "cpu",
            "--forces",
            "50",
            "--resets",
            "2",
            "--seconds",
            "3",
            "--out",
            str(tmp_path),
            "--set",
            "push.interval_s=(1.0, 1.0)",
        ]
    )
    assert data["checkpoint"] == "resources/policies/g1_stand/model.pt"  # repo-relative: no home folder recorded
    assert data["checkpoint_sha256"] == file_sha256(Path(STS_GYM_ROOT) / data["checkpoint"])
    assert data["trials"]["pushes"] == [2, 2] and data["trials"]["survived"] == [True, True]
