"""The record of from-scratch runs: pooled figures of a final checkpoint's evaluations, one entry per run."""

from __future__ import annotations

import json
import math

import pytest

from sts_gym.tasks.g1_sts.eval.reproducibility import RecordError, add_entry, pooled_figures, run_entry
from sts_gym.tasks.g1_sts.scripts import record_run


def _evaluation(seed, success, terminated, t_stand, sha="abc", iteration=499, lanes=(0, 0, 1, 1), backend="warp"):
    n = len(lanes)
    return {
        "backend": backend,
        "device_name": "NVIDIA H200" if backend == "warp" else "cpu",
        "checkpoint_sha256": sha,
        "checkpoint_iteration": iteration,
        "seed": seed,
        "lane_heights": [0.3, 0.4],
        "trials": {
            "lane": list(lanes),
            "terminated": terminated,
            "success": success,
            "t_stand_s": t_stand,
            "energy_J": [100.0] * n,
            "S_q": [1.0] * n,
            "action_jitter": [0.1 * (i + 1) for i in range(n)],
            "dof_jitter": [0.01] * n,
            "S_tau": [1.0] * n,
        },
        "summary": {"overall": {"success_pct": 100.0 * sum(success) / n}},
    }


def _run(tmp_path, iteration=499):
    run = tmp_path / "2026-12-24_01-00-00_s1"
    run.mkdir()
    (run / "env_cfg.json").write_text(json.dumps({"env": {"num_envs": 4096}, "seed": 7}))
    (run / "train_cfg.json").write_text(json.dumps({"seed": 7, "runner": {"num_steps_per_env": 24}}))
    for it in (450, iteration):
        (run / f"model_{it}.pt").write_bytes(b"")
    return run


def _write(tmp_path, name, data):
    path = tmp_path / name
    path.write_text(json.dumps(data))
    return path


def test_pooling_is_one_evaluation_of_all_the_trials():
    nan = math.nan
    a = _evaluation(2, [True, True, True, False], [False, False, False, True], [3.0, 3.2, 2.0, nan])
    b = _evaluation(3, [True, False, True, True], [False, False, False, False], [3.4, None, 2.2, 2.4])  # as in JSON
    fig = pooled_figures([a, b])
    assert fig["trials"] == 8
    assert fig["success_pct"] == pytest.approx(75.0) and fig["falls_pct"] == pytest.approx(12.5)
    # per lane over the trials not terminated (lane 0: 3.0, 3.2, 3.4; lane 1: 2.0, 2.2, 2.4), then over the lanes
    assert fig["t_stand_s"] == pytest.approx((3.2 + 2.2) / 2)


def test_evaluations_of_other_checkpoints_are_refused(tmp_path):
    a = _evaluation(2, [True] * 4, [False] * 4, [3.0] * 4)
    with pytest.raises(RecordError, match="different checkpoints"):
        pooled_figures([a, _evaluation(3, [True] * 4, [False] * 4, [3.0] * 4, sha="def")])
    run = _run(tmp_path)
    old = _write(tmp_path, "old.json", _evaluation(2, [True] * 4, [False] * 4, [3.0] * 4, iteration=450))
    with pytest.raises(RecordError, match="final checkpoint is 499"):
        run_entry(run, [old], card="H100", commit="c0ffee", wall_minutes=9.0)


def test_an_entry_holds_the_run_and_its_figures_and_replaces_its_older_self(tmp_path):
    run = _run(tmp_path)
    ev = _write(tmp_path, "e2.json", _evaluation(2, [True, True, True, False], [False] * 3 + [True], [3.0] * 4))
    c = _write(tmp_path, "c.json", _evaluation(1, [True] * 4, [False] * 4, [3.0] * 4))
    entry = run_entry(run, [ev], card="NVIDIA H100", commit="c0ffee", wall_minutes=9.44, c_evaluation=c)
    assert (entry["seed"], entry["num_envs"], entry["iterations"], entry["env_steps"]) == (7, 4096, 500, 49_152_000)
    assert entry["success_pct"] == 75.0 and entry["falls_pct"] == 25.0 and entry["c_success_pct"] == 100.0
    assert entry["trials"] == 4 and entry["evaluation_seeds"] == [2] and entry["card"] == "NVIDIA H100"
    record = tmp_path / "record" / "reproducibility.json"
    add_entry(record, entry)
    add_entry(record, {**entry, "success_pct": 80.0})
    runs = json.loads(record.read_text())["runs"]
    assert len(runs) == 1 and runs[0]["success_pct"] == 80.0


def test_the_script_adds_the_entry_and_rejects_bad_input_with_exit_2(tmp_path, capsys):
    run = _run(tmp_path)
    ev = _write(tmp_path, "e2.json", _evaluation(2, [True] * 4, [False] * 4, [3.0] * 4))
    record = tmp_path / "r.json"
    base = [str(run), "--evaluations", str(ev), "--card", "H200", "--commit", "abc", "--record", str(record)]
    record_run.main([*base, "--wall-minutes", "8.5"])
    assert json.loads(record.read_text())["runs"][0]["wall_minutes"] == 8.5
    for bad in (
        ["--wall-minutes", "0"],
        ["--wall-minutes", "5", "--runs-on-card", "0"],
        ["--wall-minutes", "5", "--c-evaluation", str(tmp_path / "none.json")],
    ):
        with pytest.raises(SystemExit) as e:
            record_run.main([*base, *bad])
        assert e.value.code == 2
    assert "error:" in capsys.readouterr().err


def test_a_run_where_no_trial_stands_is_recorded_too(tmp_path):
    run = _run(tmp_path)
    ev = _write(tmp_path, "e.json", _evaluation(2, [False] * 4, [True] * 4, [None] * 4))
    entry = run_entry(run, [ev], card="H200", commit="abc", wall_minutes=9.0)
    assert entry["success_pct"] == 0.0 and entry["falls_pct"] == 100.0 and entry["t_stand_s"] is None
    assert entry["c_success_pct"] is None
    add_entry(tmp_path / "r.json", entry)  # strict JSON: no NaN
    assert json.loads((tmp_path / "r.json").read_text())["runs"][0]["t_stand_s"] is None


def test_an_entry_says_how_the_run_was_launched_and_whether_it_had_the_card_alone(tmp_path):
    run = _run(tmp_path)
    ev = _write(tmp_path, "e.json", _evaluation(2, [True] * 4, [False] * 4, [3.0] * 4))
    entry = run_entry(run, [ev], card="H200", commit="abc", wall_minutes=9.0)
    assert entry["overrides"] is None and entry["runs_on_card"] == 1  # no args.json: the launch is unknown
    (run / "args.json").write_text(json.dumps({"seed": 7, "overrides": ["rewards.terms.action_excess.weight=-0.3"]}))
    entry = run_entry(run, [ev], card="H200", commit="abc", wall_minutes=17.8, runs_on_card=3)
    assert entry["overrides"] == ["rewards.terms.action_excess.weight=-0.3"] and entry["runs_on_card"] == 3
    (run / "args.json").write_text(json.dumps({"seed": 7, "overrides": []}))
    assert run_entry(run, [ev], card="H200", commit="abc", wall_minutes=9.0)["overrides"] == []
    with pytest.raises(RecordError, match="runs_on_card"):
        run_entry(run, [ev], card="H200", commit="abc", wall_minutes=9.0, runs_on_card=0)


def test_an_entry_names_the_simulator_of_its_evaluations_and_never_pools_two(tmp_path):
    run = _run(tmp_path)
    warp = _write(tmp_path, "w.json", _evaluation(2, [True] * 4, [False] * 4, [3.0] * 4))
    c = _write(tmp_path, "c.json", _evaluation(3, [True] * 4, [False] * 4, [3.0] * 4, backend="mujoco"))
    entry = run_entry(run, [warp], card="H200", commit="abc", wall_minutes=9.0)
    assert (entry["evaluation_backend"], entry["evaluation_device"]) == ("warp", "NVIDIA H200")
    assert run_entry(run, [c], card="H200", commit="abc", wall_minutes=9.0)["evaluation_backend"] == "mujoco"
    with pytest.raises(RecordError, match="different simulators"):
        run_entry(run, [warp, c], card="H200", commit="abc", wall_minutes=9.0)


def test_pooled_figures_carry_the_jitters_and_torque_safety_over_trials_not_terminated():
    # action_jitter 0.1, 0.2, 0.3, 0.4 by trial; trial 3 (lane 1) fell: lane 0 -> 0.15, lane 1 -> 0.3
    e = _evaluation(2, [True, True, True, False], [False, False, False, True], [3.0] * 4)
    fig = pooled_figures([e])
    assert fig["action_jitter"] == pytest.approx((0.15 + 0.3) / 2)
    assert fig["dof_jitter"] == pytest.approx(0.01) and fig["S_tau"] == pytest.approx(1.0)
    del e["trials"]["S_tau"]
    with pytest.raises(RecordError, match="lack S_tau"):
        pooled_figures([e])


def test_an_ablation_run_is_recorded_under_its_variant_in_its_own_record(tmp_path, capsys):
    from sts_gym.tasks.g1_sts.scripts import record_ablation

    run = _run(tmp_path)
    ev = _write(tmp_path, "e.json", _evaluation(2, [True] * 4, [False] * 4, [3.0] * 4))
    record = tmp_path / "table3.json"
    base = [str(run), "--evaluations", str(ev), "--card", "H200", "--commit", "abc", "--wall-minutes", "17.8"]
    (run / "args.json").write_text(json.dumps({"ablation": "cop_off", "overrides": []}))
    entry = record_ablation.main([*base, "--runs-on-card", "3", "--record", str(record)])
    assert entry["ablation"] == "cop_off" and entry["runs_on_card"] == 3 and entry["action_jitter"] > 0
    assert {"dof_jitter", "S_tau", "S_q", "energy_J", "t_stand_s", "env_steps", "c_success_pct"} <= entry.keys()
    (run / "args.json").write_text(json.dumps({"ablation": None, "overrides": []}))
    assert record_ablation.main([*base, "--record", str(record)])["ablation"] == "full"  # replaces the entry
    assert [r["ablation"] for r in json.loads(record.read_text())["runs"]] == ["full"]
    assert json.loads(record.read_text())["schema"] == record_ablation.SCHEMA
    (run / "args.json").unlink()
    assert record_ablation.main([*base, "--ablation", "omega_off", "--record", str(record)])["ablation"] == "omega_off"
    recipe_record = tmp_path / "reproducibility.json"
    add_entry(recipe_record, {"run": "x"})
    (run / "args.json").write_text(json.dumps({"ablation": "mystery"}))
    for bad, said in (
        (["--record", str(record)], "not one of full"),  # args.json names no known variant
        (["--ablation", "cop_off", "--record", str(recipe_record)], "not 'sts_gym.table3/1'"),  # another record
    ):
        with pytest.raises(SystemExit) as e:
            record_ablation.main([*base, *bad])
        assert e.value.code == 2 and said in capsys.readouterr().err
    (run / "args.json").unlink()
    with pytest.raises(SystemExit):
        record_ablation.main([*base, "--record", str(record)])
    assert "name it with --ablation" in capsys.readouterr().err
