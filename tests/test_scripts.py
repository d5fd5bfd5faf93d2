"""train.py / play.py end to end on the CPU with a couple of envs, and their error messages."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

import sts_gym.tasks  # noqa: F401
from sts_gym.scripts import play as play_script
from sts_gym.scripts import train as train_script
from sts_gym.scripts.evaluate import main as evaluate_main
from sts_gym.utils.cli import get_args
from sts_gym.utils.overrides import update_cfg_from_args
from sts_gym.utils.run_folders import STS_GYM_ROOT_DIR, get_load_path, list_checkpoints
from sts_gym.utils.task_registry import task_registry

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")


def _train(logdir: Path, *extra: str) -> Path:
    args = get_args(
        [
            "--task=g1_sts",
            "--num_envs",
            "2",
            "--device",
            "cpu",
            "--max_iterations",
            "1",
            "--headless",
            "--logdir",
            str(logdir),
            *extra,
        ]
    )
    train_script.train(args)
    return Path(get_load_path(str(logdir / "g1_sts")))


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> Path:
    logdir = tmp_path_factory.mktemp("logs")
    _train(logdir, "--run_name", "first")
    return logdir


def test_train_writes_checkpoint_configs_and_events(trained):
    ckpt = Path(get_load_path(str(trained / "g1_sts")))
    run = ckpt.parent
    assert run.name.endswith("_first")
    for name in ("env_cfg.json", "train_cfg.json", "rsl_rl_cfg.json"):
        assert (run / name).is_file()
    assert any(f.name.startswith("events.out.tfevents") for f in run.iterdir())
    env_cfg = json.loads((run / "env_cfg.json").read_text())
    assert env_cfg["env"]["num_envs"] == 2
    state = torch.load(ckpt, weights_only=False)
    cur = state["infos"]["env_state"]["curriculum"]
    assert cur["mode"] == "per_env" and sum(cur["level_counts"]) == 2 and cur["f_of_level"][0] == 200.0
    # On the CPU, train.py trains in MuJoCo C (sim.train_backend_cpu); the saved config says so.
    assert env_cfg["sim"]["backend"] == "mujoco" and env_cfg["sim"]["train_backend_cpu"] == "mujoco"


@pytest.mark.parametrize("override", [None, "sim.backend='warp'", "sim.train_backend_cpu=None"])
def test_cpu_training_uses_mujoco_c_unless_an_override_says_otherwise(override, capsys):
    argv = ["--task=g1_sts", "--num_envs", "2", "--device", "cpu", "--headless"]
    args = get_args(argv + ([] if override is None else ["--set", override]))
    env, env_cfg = task_registry.make_env("g1_sts", args=args, training=True)
    expected = ("mujoco", "MujocoCSim") if override is None else ("warp", "BatchedSim")
    assert (env_cfg.sim.backend, type(env.sim).__name__) == expected
    assert ("sim.train_backend_cpu" in capsys.readouterr().out) == (override is None)
    env, env_cfg = task_registry.make_env("g1_sts", args=args)
    assert env_cfg.sim.backend == "warp", "only an env for training switches: play, evaluation and tests keep it"


def test_resume_continues_the_curriculum(trained, tmp_path):
    ckpt = Path(get_load_path(str(trained / "g1_sts")))
    state = torch.load(ckpt, weights_only=False)
    levels = state["infos"]["env_state"]["curriculum"]["level_counts"]
    state["infos"]["env_state"]["curriculum"]["level_counts"] = [0] * 7 + [2] + [0] * (len(levels) - 8)
    logdir = tmp_path / "logs"
    resumed_run = logdir / "g1_sts" / "2000-01-01_00-00-00_progress"
    resumed_run.mkdir(parents=True)
    torch.save(state, resumed_run / "model_7.pt")
    args = get_args(
        [
            "--task=g1_sts",
            "--num_envs",
            "2",
            "--device",
            "cpu",
            "--resume",
            "--logdir",
            str(logdir),
            "--load_run",
            resumed_run.name,
        ]
    )
    env, _ = task_registry.make_env("g1_sts", args=args)
    runner, _ = task_registry.make_alg_runner(env, name="g1_sts", args=args)
    # Both envs at level 7: F = 200 - 7 * 20 = 60 N, beta = 1 - 7 * 0.04 = 0.72, Table 1's lanes for 40 < F <= 60.
    assert env.curriculum.level.tolist() == [7, 7]
    assert env.curriculum.f_max.tolist() == [60.0, 60.0]
    torch.testing.assert_close(env.beta_max, torch.full((2,), 0.72))
    assert env.curriculum.unlocked_lanes().tolist() == [[True] * 6 + [False] * 2] * 2
    assert runner.current_learning_iteration == state["iter"]


def _play(trained: Path, out: Path, *extra: str) -> dict:
    return play_script.play(
        play_script.parse_args(
            [
                "--task=g1_sts",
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
                "--headless",  # the MP4 path, also where a display exists
                *extra,
            ]
        )
    )


def test_play_exports_the_policy(trained, tmp_path):
    result = _play(trained, tmp_path, "--no-video")
    assert (tmp_path / "policy.pt").is_file() and (tmp_path / "policy.onnx").is_file()
    jit = torch.jit.load(str(tmp_path / "policy.pt"))
    assert jit(torch.zeros(1, 97)).shape == (1, 29)
    assert "video" not in result


def test_play_exports_each_checkpoint_of_a_run_into_its_own_folder(trained, tmp_path):
    """Without --out, <run>/exported/<checkpoint>: playing checkpoint 7 leaves checkpoint 0's exports as they were."""
    run = tmp_path / "logs" / "g1_sts" / "run"
    shutil.copytree(Path(get_load_path(str(trained / "g1_sts"))).parent, run)
    shutil.copy(run / "model_0.pt", run / "model_7.pt")
    for it in (0, 7):
        result = play_script.play(
            play_script.parse_args(
                [
                    "--task=g1_sts",
                    "--load_run",
                    "run",
                    "--checkpoint",
                    str(it),
                    "--logdir",
                    str(tmp_path / "logs"),
                    "--device",
                    "cpu",
                    "--seconds",
                    "0.04",
                    "--no-video",
                ]
            )
        )
        assert result["exported"] == [
            str(run / "exported" / f"model_{it}" / name) for name in ("policy.pt", "policy.onnx")
        ]
    assert all((run / "exported" / f"model_{it}" / "policy.pt").is_file() for it in (0, 7))
    args = play_script.parse_args(["--lane", "7", "--seed", "3"])
    assert play_script.video_name(args) == "rollout_lane7_seed3.mp4"
    assert play_script.video_name(play_script.parse_args([])) == "rollout.mp4"


def test_play_records_video(trained, tmp_path, offscreen_gl):
    result = _play(trained, tmp_path)
    assert Path(result["video"]).stat().st_size > 0


def test_unknown_task_lists_the_registered_ones():
    with pytest.raises(ValueError, match="g1_sts"):
        task_registry.get_cfgs("no_such_task")


def test_missing_checkpoint_names_the_folder(tmp_path):
    args = play_script.parse_args(["--task=g1_sts", "--load_run", "-1", "--logdir", str(tmp_path), "--device", "cpu"])
    with pytest.raises(FileNotFoundError, match=str(tmp_path)):
        play_script.play(args)


@pytest.mark.parametrize("flag", [["--num_envs", "0"], ["--max_iterations", "-3"], ["--device", "gpu"]])
def test_impossible_flag_values_are_rejected(flag, capsys):
    with pytest.raises(SystemExit):
        get_args(["--task=g1_sts", *flag])
    assert "must" in capsys.readouterr().err


def test_a_cuda_device_that_does_not_exist_is_a_clear_error():
    if torch.cuda.is_available():
        pytest.skip("needs a machine without CUDA")
    with pytest.raises((ValueError, RuntimeError), match="(?i)cuda"):
        task_registry.make_env("g1_sts", args=get_args(["--device", "cuda:3", "--num_envs", "1"]))


def test_play_without_flags_uses_the_shipped_policy():
    from sts_gym.utils.policy_io import resolve_checkpoint, shipped_checkpoint

    shipped = shipped_checkpoint("g1_sts")
    if not shipped.is_file():
        pytest.skip("no shipped policy")
    args = play_script.parse_args(["--task=g1_sts"])
    _, train_cfg = task_registry.get_cfgs("g1_sts")
    assert resolve_checkpoint(args, train_cfg) == shipped
    state = torch.load(shipped, map_location="cpu", weights_only=False)
    assert "curriculum" in state["infos"]["env_state"]


def test_the_shipped_chunk_resumes_with_its_curriculum(tmp_path):
    """The next training chunk starts from the repo: the shipped checkpoint's levels, iteration and scaler."""
    from sts_gym.utils.policy_io import shipped_checkpoint

    shipped = shipped_checkpoint("g1_sts")
    state = torch.load(shipped, map_location="cpu", weights_only=False)
    counts = torch.tensor(state["infos"]["env_state"]["curriculum"]["level_counts"], dtype=torch.float)
    run = tmp_path / "logs" / "g1_sts" / "chunk1"
    run.mkdir(parents=True)
    (run / f"model_{state['iter']}.pt").write_bytes(shipped.read_bytes())
    args = get_args(
        [
            "--task=g1_sts",
            "--num_envs",
            "64",
            "--device",
            "cpu",
            "--resume",
            "--logdir",
            str(tmp_path / "logs"),
            "--load_run",
            "chunk1",
        ]
    )
    env, _ = task_registry.make_env("g1_sts", args=args)
    runner, _ = task_registry.make_alg_runner(env, name="g1_sts", args=args)
    assert runner.current_learning_iteration == state["iter"]  # learn() goes on from the next one
    fractions = torch.bincount(env.curriculum.level, minlength=len(counts)).float() / 64
    torch.testing.assert_close(fractions, counts / counts.sum(), atol=1.5 / 64, rtol=0)
    scaler = state["infos"]["env_state"]["reward_scaler"]
    assert float(env.reward_scaler.var) == pytest.approx(scaler["var"])
    levels = env.curriculum.level.clone()
    runner.learn(num_learning_iterations=1, init_at_random_ep_len=True)  # as train.py calls it
    # Episodes the random start cut short move no level: 24 steps end none of the resumed envs' own episodes.
    assert torch.equal(env.curriculum.level, levels)


def test_a_new_task_is_a_config_subclass_an_env_subclass_and_one_register_call(tmp_path):
    from sts_gym.envs.base.rewards import RewardTerm
    from sts_gym.tasks.g1_sts.g1_sts import G1Sts
    from sts_gym.tasks.g1_sts.g1_sts_config import G1StsCfg, G1StsCfgPPO

    class UprightCfg(G1StsCfg):
        class rewards(G1StsCfg.rewards):
            class terms(G1StsCfg.rewards.terms):
                upright = RewardTerm(3.0, stage="standing", params={"k": 1.0})

    class UprightPPO(G1StsCfgPPO):
        class runner(G1StsCfgPPO.runner):
            experiment_name = "upright"

    class Upright(G1Sts):
        def _reward_upright(self, k):
            return torch.exp(-k * self.trunk_tilt**2)

    task_registry.register("upright_test", Upright, UprightCfg(), UprightPPO(), overwrite=True)
    args = get_args(
        [
            "--task=upright_test",
            "--num_envs",
            "2",
            "--device",
            "cpu",
            "--max_iterations",
            "1",
            "--logdir",
            str(tmp_path),
        ]
    )
    train_script.train(args)
    ckpt = Path(get_load_path(str(tmp_path / "upright")))
    assert ckpt.is_file()
    env, _ = task_registry.make_env("upright_test", args=args)
    assert "upright" in env.reward_names and env.reward_weights["upright"] == 3.0
    assert env.reward_stage["upright"] == "standing"


def test_benchmark_stage_profile_times_every_stage_and_restores_the_env():
    from sts_gym.scripts.benchmark import STAGES, stage_profile

    env, _ = task_registry.make_env("g1_sts", args=get_args(["--num_envs", "2", "--device", "cpu"]))
    stages = stage_profile(env, torch.zeros(2, 29), steps=2)
    assert set(stages) == set(STAGES) and all(v > 0 for v in stages.values())
    assert "step" not in vars(env.sim) and "compute_reward" not in vars(env)


def test_benchmark_counts_the_torch_ops_of_every_stage_and_restores_the_env():
    from sts_gym.scripts.benchmark import STAGES, stage_op_counts

    env, _ = task_registry.make_env("g1_sts", args=get_args(["--num_envs", "2", "--device", "cpu"]))
    actions = torch.zeros(2, 29)
    ops = stage_op_counts(env, actions, steps=2)
    assert set(ops) == {"total", *STAGES}
    assert ops["sim.step"] < 20  # the physics is Warp's; torch only tracks the contact buffers' usage
    assert all(ops[k] > 0 for k in ("pre_physics_step", "compute_reward", "compute_observations"))
    # the stages run inside the step, beside its own bookkeeping (reset_idx also runs a compute_derived)
    assert ops["total"] > sum(ops[k] for k in STAGES if k != "reset_idx")
    assert "step" not in vars(env.sim) and "compute_reward" not in vars(env)
    env.compute_reward = lambda _fn=env.compute_reward: (_fn(), torch.ones(3) + 1)[0]  # two more ops a step
    assert stage_op_counts(env, actions, steps=2)["compute_reward"] == ops["compute_reward"] + 2


def test_benchmark_table_marks_each_line_by_what_it_timed():
    from sts_gym.scripts.benchmark import _table

    row = dict(
        num_envs=8,
        bare_steps_per_s=100.0,
        vecenv_steps_per_s=90.0,
        vecenv_eager_steps_per_s=60.0,
        vecenv_over_bare=0.9,
        bare_ppo_steps_per_s=80.0,
        train_steps_per_s=70.0,
        train_eager_steps_per_s=50.0,
        train_over_bare_ppo=0.875,
        gpu_mem_total_mib=None,
    )
    cells = lambda r: _table([r]).splitlines()[-1].split("|")  # noqa: E731
    assert "(eager)" not in "".join(cells({**row, "captured": True, "train_captured": True}))
    partly = cells({**row, "captured": True, "train_captured": False})  # capture failed only during training
    assert "(eager)" not in partly[3] and "(eager)" in partly[7]
    eager = cells({**row, "captured": False, "train_captured": False})
    assert "(eager)" in eager[3] and "(eager)" in eager[7]


# --------------------------------------------------------------------------------------
# train.py flags, signals, and damaged checkpoints given to the scripts
# --------------------------------------------------------------------------------------


def _script(name: str, *argv: str) -> list[str]:
    """Command line of ``python -m sts_gym.scripts.<name>`` on this checkout."""
    return [sys.executable, "-m", f"sts_gym.scripts.{name}", *argv]


SCRIPT_ENV = {**os.environ, "PYTHONPATH": STS_GYM_ROOT_DIR, "PYTHONUNBUFFERED": "1"}


def test_train_flags_max_minutes_and_save_interval_reach_the_runner_config():
    args = train_script.parse_args(["--max_minutes", "0.5", "--save_interval", "3"])
    _, train_cfg = task_registry.get_cfgs("g1_sts")
    update_cfg_from_args(None, train_cfg, args)
    assert train_cfg.runner.max_minutes == 0.5 and train_cfg.runner.save_interval == 3


@pytest.mark.parametrize("flag", [["--load_run", "-1"], ["--checkpoint", "50"]])
def test_train_load_run_or_checkpoint_without_resume_says_to_add_resume(flag, capsys):
    with pytest.raises(SystemExit) as e:
        train_script.parse_args(flag)
    assert e.value.code == 2 and "add --resume" in capsys.readouterr().err


@pytest.mark.parametrize("flag", [["--max_minutes", "0"], ["--max_minutes", "nan"], ["--save_interval", "0"]])
def test_train_rejects_impossible_limits(flag, capsys):
    with pytest.raises(SystemExit) as e:
        train_script.parse_args(flag)
    assert e.value.code == 2 and "must be a positive" in capsys.readouterr().err


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_during_training_saves_a_checkpoint_and_exits_cleanly(tmp_path, sig):
    out, err = tmp_path / "stdout.txt", tmp_path / "stderr.txt"
    cmd = _script(
        "train",
        "--task=g1_sts",
        "--num_envs",
        "2",
        "--device",
        "cpu",
        "--headless",
        "--max_iterations",
        "100000",
        "--save_interval",
        "1",
        "--logdir",
        str(tmp_path / "logs"),
    )
    with open(out, "w") as stdout, open(err, "w") as stderr:
        proc = subprocess.Popen(cmd, stdout=stdout, stderr=stderr, env=SCRIPT_ENV, cwd=STS_GYM_ROOT_DIR)
        try:
            give_up = time.monotonic() + 900  # a guard against a hang, not a timing check
            while not list((tmp_path / "logs" / "g1_sts").glob("*/model_0.pt")):
                assert proc.poll() is None, err.read_text()
                assert time.monotonic() < give_up, "no first checkpoint"
                time.sleep(0.2)
            proc.send_signal(sig)
            returncode = proc.wait(timeout=900)
        finally:
            proc.kill()
    assert returncode == 128 + sig, err.read_text()
    assert "Traceback" not in err.read_text()
    lines = [line for line in out.read_text().splitlines() if "received" in line]
    assert len(lines) == 1 and lines[0].startswith(f"[sts_gym] {sig.name} received: stopped after iteration ")
    run = next((tmp_path / "logs" / "g1_sts").iterdir())
    last = list_checkpoints(str(run))[-1]
    assert lines[0].endswith(f"iteration {last}, saved {run / f'model_{last}.pt'}")
    state = torch.load(run / f"model_{last}.pt", weights_only=False)
    assert state["iter"] == last and "curriculum" in state["infos"]["env_state"]
    assert not [f for f in os.listdir(run) if f.endswith(".tmp")]


def _damaged_copy(trained: Path, logdir: Path, damage: str) -> Path:
    """The trained checkpoint, damaged, as run ``damaged`` checkpoint 5 under ``logdir``."""
    run = logdir / "g1_sts" / "2026-01-01_00-00-00_damaged"
    run.mkdir(parents=True)
    path = run / "model_5.pt"
    source = Path(get_load_path(str(trained / "g1_sts")))
    if damage == "truncated":
        data = source.read_bytes()
        path.write_bytes(data[: len(data) // 3])
    elif damage == "empty":
        path.write_bytes(b"")
    else:
        state = torch.load(source, weights_only=False)
        actor = state["actor_state_dict"]
        if damage == "nan":
            actor["mlp.0.weight"][3, 4] = float("nan")
        else:  # a policy of another task: 50 observations instead of 97
            for name in ("obs_normalizer._mean", "obs_normalizer._var", "obs_normalizer._std", "mlp.0.weight"):
                actor[name] = actor[name][..., :50].clone()
        torch.save(state, path)
    return path


@pytest.mark.parametrize(
    "damage, fault",
    [("truncated", "is corrupt or truncated"), ("empty", "is empty (0 bytes)"), ("nan", "has NaN/inf weights")],
)
def test_play_names_a_damaged_checkpoint_in_one_line(trained, tmp_path, damage, fault):
    path = _damaged_copy(trained, tmp_path, damage)
    proc = subprocess.run(
        _script(
            "play",
            "--task=g1_sts",
            "--device",
            "cpu",
            "--no-video",
            "--logdir",
            str(tmp_path),
            "--load_run",
            path.parent.name,
            "--checkpoint",
            "5",
        ),
        capture_output=True,
        text=True,
        env=SCRIPT_ENV,
        cwd=STS_GYM_ROOT_DIR,
        timeout=900,
    )
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.strip().splitlines()[-1].startswith(f"error: checkpoint {path} {fault}")


@pytest.mark.parametrize(
    "damage, fault",
    [
        ("nan", "has NaN/inf weights (actor mlp.0.weight)"),
        ("other_task", "does not fit the task: actor observation size 50 vs the task's 97"),
    ],
)
def test_evaluate_names_a_checkpoint_it_cannot_use_in_one_line(trained, tmp_path, capsys, damage, fault):
    path = _damaged_copy(trained, tmp_path, damage)
    with pytest.raises(SystemExit) as e:
        evaluate_main(
            [
                "--device",
                "cpu",
                "--lanes",
                "1",
                "--resets",
                "1",
                "--steps",
                "2",
                "--logdir",
                str(tmp_path),
                "--load_run",
                "-1",
            ]
        )
    assert e.value.code == 2
    assert capsys.readouterr().err.strip().splitlines()[-1].startswith(f"error: checkpoint {path} {fault}")
