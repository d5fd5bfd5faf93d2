"""Paired comparison of two evaluations (sts_gym.eval.compare, compare_evals.py)."""

from __future__ import annotations

import functools
import json
from pathlib import Path

import pytest

from sts_gym.eval.compare import NotComparable, compare, load_evaluation, mcnemar_exact_p
from sts_gym.eval.result import SCHEMA
from sts_gym.scripts.compare_evals import main as compare_main
from sts_gym.utils.run_folders import STS_GYM_ROOT_DIR

RELEASE = Path(STS_GYM_ROOT_DIR) / "resources" / "policies" / "g1_sts"


def _evaluation(path: Path, success, terminated, t_stand, lane=None, pose=None, seed=1, steps=2000,
                lane_heights=(0.30, 0.40)) -> Path:
    n = len(success)
    lane = list(lane) if lane is not None else [i % 2 for i in range(n)]
    pose = list(pose) if pose is not None else list(range(n))
    data = {
        "schema": SCHEMA, "task": "g1_sts", "seed": seed, "protocol": {"steps": steps},
        "lane_heights": list(lane_heights),
        "trials": {"lane": lane, "pose_index": pose, "success": list(success), "terminated": list(terminated),
                   "t_stand_s": list(t_stand)},
    }
    path.write_text(json.dumps(data))
    return path


@pytest.mark.parametrize("only_a, only_b, p", [(0, 0, 1.0), (3, 14, 0.012725830078125), (0, 5, 0.0625),
                                               (5, 5, 1.0), (10, 22, 0.05010)])
def test_mcnemar_exact_p_is_the_two_sided_binomial_tail(only_a, only_b, p):
    assert mcnemar_exact_p(only_a, only_b) == pytest.approx(p, abs=5e-5)
    assert mcnemar_exact_p(only_b, only_a) == mcnemar_exact_p(only_a, only_b)


def test_mcnemar_rejects_negative_counts():
    with pytest.raises(ValueError, match=">= 0"):
        mcnemar_exact_p(-1, 3)


def test_compare_counts_each_kind_of_pair_and_the_paired_t_stand(tmp_path):
    # trial:        0      1      2      3      4      5
    # A:         stood  stood  fell   stood  neither stood
    # B:         stood  fell   stood  stood  neither stood
    a = _evaluation(tmp_path / "a.json", [1, 1, 0, 1, 0, 1], [0, 0, 1, 0, 0, 0], [3.0, 4.0, None, 5.0, None, 4.0])
    b = _evaluation(tmp_path / "b.json", [1, 0, 1, 1, 0, 1], [0, 1, 0, 0, 0, 0], [2.5, None, 3.0, 4.0, None, 4.5])
    c = compare(load_evaluation(a), load_evaluation(b))
    assert (c.num_trials, c.both_stand, c.only_a, c.only_b, c.neither_stands) == (6, 3, 1, 1, 1)
    assert c.mcnemar_p == 1.0
    assert c.same_outcome == 4
    assert c.outcome_table == [[3, 1, 0], [1, 0, 0], [0, 0, 1]]
    assert c.success_pct == pytest.approx((100 * 4 / 6, 100 * 4 / 6))
    assert c.fall_pct == pytest.approx((100 / 6, 100 / 6))
    # both stand in trials 0, 3 and 5: changes -0.5, -1.0, +0.5
    assert c.t_stand_both == 3
    assert c.t_stand_paired_median_change_s == pytest.approx(-0.5)
    assert c.t_stand_median_s == pytest.approx((4.0, 4.0))
    lanes = {lane["lane"]: lane for lane in c.lanes}
    assert (lanes[0]["only_a"], lanes[0]["only_b"], lanes[1]["only_a"], lanes[1]["only_b"]) == (0, 1, 1, 0)
    assert lanes[1]["seat_height"] == pytest.approx(0.40)


@pytest.mark.parametrize("change, message", [
    ({"pose": [0, 1, 2, 9]}, "1 of 4 trials start from another lane or pose"),
    ({"lane": [1, 0, 0, 1]}, "2 of 4 trials start from another lane or pose"),
    ({"steps": 500}, "same --steps"),
    ({"lane_heights": (0.31, 0.42)}, "the chairs differ"),
])
def test_trials_that_are_not_the_same_are_refused_with_what_to_do(tmp_path, change, message):
    a = _evaluation(tmp_path / "a.json", [1, 1, 0, 0], [0, 0, 1, 1], [3.0, 3.0, None, None])
    b = _evaluation(tmp_path / "b.json", [1, 1, 0, 0], [0, 0, 1, 1], [3.0, 3.0, None, None], **change)
    with pytest.raises(NotComparable, match=message):
        compare(load_evaluation(a), load_evaluation(b))


def test_a_different_number_of_trials_is_refused(tmp_path):
    a = _evaluation(tmp_path / "a.json", [1, 0], [0, 1], [3.0, None])
    b = _evaluation(tmp_path / "b.json", [1, 0, 1], [0, 1, 0], [3.0, None, 2.0])
    with pytest.raises(NotComparable, match="--lanes and --resets"):
        compare(load_evaluation(a), load_evaluation(b))


@pytest.mark.parametrize("content, message", [
    (None, "no such file"),
    ("{not json", "not a JSON file"),
    (json.dumps({"schema": "sts_gym.push_sweep/1"}), "not a sit-to-stand evaluation"),
    (json.dumps({"schema": SCHEMA, "trials": {"lane": [0]}}), "lack pose_index, success, terminated, t_stand_s"),
])
def test_a_file_that_is_not_an_evaluation_is_one_error_line(tmp_path, capsys, content, message):
    bad = tmp_path / "bad.json"
    if content is not None:
        bad.write_text(content)
    good = _evaluation(tmp_path / "good.json", [1], [0], [3.0])
    with pytest.raises(SystemExit) as e:
        compare_main([str(good), str(bad)])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("compare_evals.py: error:") and message in err[-1]


def test_the_cli_prints_and_writes_the_comparison(tmp_path, capsys):
    a = _evaluation(tmp_path / "a.json", [1, 0, 0, 0, 0], [0, 1, 1, 1, 1], [3.0, None, None, None, None])
    b = _evaluation(tmp_path / "b.json", [1, 1, 1, 1, 1], [0, 0, 0, 0, 0], [3.5, 3.0, 3.0, 3.0, 3.0])
    compare_main([str(a), str(b), "--out", str(tmp_path / "out" / "cmp")])
    printed = capsys.readouterr().out
    assert "1 stand in both, 0 only with A, 4 only with B" in printed and "McNemar p 0.125" in printed
    saved = json.loads((tmp_path / "out" / "cmp.json").read_text())
    assert saved["only_b"] == 4 and saved["t_stand_paired_median_change_s"] == pytest.approx(0.5)
    assert (tmp_path / "out" / "cmp.md").read_text() in printed


@pytest.mark.parametrize("out, written", [("beta_0.7_vs_0.6", "beta_0.7_vs_0.6"), ("cmp.json", "cmp"),
                                           ("cmp.md", "cmp")])
def test_the_out_stem_keeps_its_dots_and_drops_a_json_or_md_ending(tmp_path, capsys, out, written):
    a = _evaluation(tmp_path / "a.json", [1, 0], [0, 1], [3.0, None])
    compare_main([str(a), str(a), "--out", str(tmp_path / out)])
    assert sorted(f.name for f in tmp_path.iterdir()) == sorted(["a.json", f"{written}.json", f"{written}.md"])


def _with_columns(path: Path, **columns) -> Path:
    """The evaluation file at `path` with more per-trial columns (as evaluate.py writes `failure` and
    `unbalanced_parts`)."""
    data = json.loads(path.read_text())
    data["trials"].update({k: list(v) for k, v in columns.items()})
    path.write_text(json.dumps(data))
    return path


def _with_causes(path: Path, causes) -> Path:
    return _with_columns(path, failure=causes)


def test_columns_the_pairing_does_not_read_may_be_ragged(tmp_path):
    a = _with_columns(_evaluation(tmp_path / "a.json", [1, 0, 0], [0, 1, 0], [3.0, None, 4.0]),
                      failure=[None, "fell_before_gate", "unbalanced_final_second"],
                      unbalanced_parts=[None, None, ["head_low", "tilted"]])
    c = compare(load_evaluation(a), load_evaluation(a))
    assert c.same_outcome == 3 and c.both_stand == 1


def test_the_trials_that_stand_with_one_only_are_sorted_by_why_the_other_fails(tmp_path, capsys):
    # trial:      0      1                 2                        3                 4
    # A:       stood  stood            stood                    fell_before_gate  stood
    # B:       stood  fell_after_gate  unbalanced_final_second  stood             fell_after_gate
    a = _with_causes(_evaluation(tmp_path / "a.json", [1, 1, 1, 0, 1], [0, 0, 0, 1, 0], [3.0, 3.0, 3.0, None, 3.0]),
                     [None, None, None, "fell_before_gate", None])
    b = _with_causes(_evaluation(tmp_path / "b.json", [1, 0, 0, 1, 0], [0, 1, 0, 0, 1], [3.0, 3.5, 3.0, 3.0, 2.0]),
                     [None, "fell_after_gate", "unbalanced_final_second", None, "fell_after_gate"])
    c = compare_main([str(a), str(b), "--out", str(tmp_path / "cmp")])
    assert c.discordant_causes["only_a"] == {"fell_before_gate": 0, "fell_after_gate": 2, "never_reached_gate": 0,
                                             "unbalanced_final_second": 1}
    assert c.discordant_causes["only_b"] == {"fell_before_gate": 1, "fell_after_gate": 0, "never_reached_gate": 0,
                                             "unbalanced_final_second": 0}
    printed = capsys.readouterr().out
    assert ("Of the 3 trials that stand only with A, with B: 2 fell after it, 1 stood but not balanced through the "
            "final second. Of the 1 trials that stand only with B, with A: 1 fell before the head") in printed
    assert json.loads((tmp_path / "cmp.json").read_text())["discordant_causes"] == c.discordant_causes


def test_without_causes_in_both_files_the_discordant_trials_are_not_sorted(tmp_path, capsys):
    a = _with_causes(_evaluation(tmp_path / "a.json", [1, 0], [0, 1], [3.0, None]), [None, "fell_before_gate"])
    b = _evaluation(tmp_path / "b.json", [0, 1], [1, 0], [None, 3.0])
    c = compare_main([str(a), str(b)])
    assert c.discordant_causes is None and "stand only with A, with B" not in capsys.readouterr().out


@pytest.mark.parametrize("causes, message", [([None], "length 1"), ([None, "fell_sideways"], "fell_sideways")])
def test_a_cause_column_that_does_not_fit_the_trials_is_refused(tmp_path, causes, message):
    a = _with_causes(_evaluation(tmp_path / "a.json", [1, 0], [0, 1], [3.0, None]), causes)
    with pytest.raises(NotComparable, match=message):
        load_evaluation(a)


@functools.cache
def _shipped(relative: str) -> dict:
    return load_evaluation(RELEASE / relative)


@functools.cache
def _paired(a: str, b: str):
    """Two shipped evaluations paired, once per pair however many tests read it."""
    return compare(_shipped(a), _shipped(b))


FROM_2166, FROM_2655 = "cpu_chunks_from_2166/", "cpu_chunks_from_2655/"
C_2655, GPU_2655 = "evaluation_mujoco{}.json", "evaluation{}.json"
C_2664, GPU_2664 = "iteration_2664/evaluation_mujoco{}.json", "iteration_2664/evaluation{}.json"
C_2816, GPU_2816 = FROM_2655 + "seed28_2816_evaluation_mujoco{}.json", FROM_2655 + "seed28_2816_evaluation{}.json"
FRESH_DRAWS = ("_seed2", "_seed3", "_seed4", "_seed5")

# The READMEs' pairings: A, B and what they say of them (trials standing only with A / only with B, the McNemar p
# as they round it, trials ending the same way, each file's success %). GPU files are MuJoCo Warp on an H200.
PUBLISHED_PAIRINGS = {
    "2166 against 1900, C": ("iteration_1900/evaluation_mujoco.json", "iteration_2166/evaluation_mujoco.json",
                             dict(only=(3, 14), p="0.013")),
    "2166, Warp (CPU) and C": ("iteration_2166/evaluation.json", "iteration_2166/evaluation_mujoco.json",
                               dict(same=395, success=(98.5, 98.75))),
    "2443, C and Warp (CPU)": (FROM_2166 + "beta_min_0.7_2443_evaluation_mujoco.json",
                               FROM_2166 + "beta_min_0.7_2443_evaluation.json", dict(only=(2, 0), same=397)),
    "2664 against 2443, C": (FROM_2166 + "beta_min_0.7_2443_evaluation_mujoco.json", C_2664.format(""),
                             dict(only=(3, 7), p="0.34")),
    "2664, C and Warp (CPU)": (C_2664.format(""), "iteration_2664/evaluation_warp_cpu.json",
                               dict(only=(2, 1), same=397, success=(98.75, 98.5))),
    "2664, C and GPU": (C_2664.format(""), GPU_2664.format(""), dict(only=(2, 4), same=394, success=(98.75, 99.25))),
    "2655 against 2664, C": (C_2655.format(""), C_2664.format(""), dict(only=(5, 0), p="0.062")),
    "2655 against 2664, GPU": (GPU_2655.format(""), GPU_2664.format(""), dict(only=(3, 6), p="0.51")),
    "2655, C and Warp (CPU)": (C_2655.format(""), "evaluation_warp_cpu.json", dict(same=400, success=(100.0, 100.0))),
    "2655, C and GPU": (C_2655.format(""), GPU_2655.format(""),
                        dict(only=(6, 0), p="0.031", same=394, success=(100.0, 98.5))),
    "2677 against 2655, C": (C_2655.format(""), FROM_2166 + "pose_4.0_seed26_2677_evaluation_mujoco.json",
                             dict(only=(8, 0))),
    "2690 against 2655, C": (C_2655.format(""), FROM_2166 + "pose_2.0_seed25_2690_evaluation_mujoco.json",
                             dict(only=(11, 0))),
    "2813 against 2655, C seed2": (C_2655.format("_seed2"), FROM_2655 + "seed27_2813_evaluation_mujoco_seed2.json",
                                   dict(only=(22, 6), p="0.004")),
    "2816 against 2655, C": (C_2655.format(""), C_2816.format(""), dict(same=400)),
    "2816 against 2655, GPU": (GPU_2655.format(""), GPU_2816.format(""),
                               dict(only=(1, 6), p="0.125", success=(98.5, 99.75))),
    "2816, C and GPU": (C_2816.format(""), GPU_2816.format(""), dict(only=(1, 0), same=399, success=(100.0, 99.75))),
}
# The same on each fresh draw: label, A and B as templates, what is said of each draw in FRESH_DRAWS' order.
FRESH_DRAW_PAIRINGS = (
    ("2655 against 2664, C", C_2655, C_2664, (dict(only=(5, 8), success=(97.75, 98.5), p="0.58"),
                                               dict(only=(1, 5), success=(98.5, 99.5), p="0.22"),
                                               dict(only=(7, 5), success=(98.75, 98.25), p="0.77"),
                                               dict(only=(3, 3), success=(98.75, 98.75), p="1.0"))),
    ("2816 against 2655, C", C_2655, C_2816, (dict(only=(3, 6), success=(97.75, 98.5)),
                                               dict(only=(4, 6), success=(98.5, 99.0)),
                                               dict(only=(5, 5), success=(98.75, 98.75)),
                                               dict(only=(2, 3), success=(98.75, 99.0)))),
    ("2816 against 2655, GPU", GPU_2655, GPU_2816, (dict(only=(7, 3), success=(99.25, 98.25)),
                                                     dict(only=(1, 6), success=(98.5, 99.75)),
                                                     dict(only=(3, 7), success=(98.25, 99.25)),
                                                     dict(only=(6, 3), success=(98.75, 98.0)))),
)
for label, a, b, per_draw in FRESH_DRAW_PAIRINGS:
    for draw, said in zip(FRESH_DRAWS, per_draw, strict=True):
        PUBLISHED_PAIRINGS[f"{label}{draw}"] = (a.format(draw), b.format(draw), said)


@pytest.mark.parametrize("a, b, said", PUBLISHED_PAIRINGS.values(), ids=PUBLISHED_PAIRINGS)
def test_each_published_pairing_follows_from_its_files(a, b, said):
    paired = _paired(a, b)
    if "only" in said:
        assert (paired.only_a, paired.only_b) == said["only"]
    if "p" in said:
        assert round(paired.mcnemar_p, len(said["p"]) - 2) == float(said["p"])
    if "same" in said:
        assert paired.same_outcome == said["same"]
    if "success" in said:
        assert paired.success_pct == said["success"]


@pytest.mark.parametrize("a, b, only, p, same", [
    (C_2655, C_2664, (16, 21), "0.51", None),
    (C_2655, C_2816, (14, 20), "0.39", None),
    (GPU_2655, GPU_2816, (17, 19), "0.87", None),
    (C_2655, GPU_2655, (16, 20), "0.62", 1564),
], ids=["2655 against 2664, C", "2655 against 2816, C", "2655 against 2816, GPU", "2655, C and GPU"])
def test_the_published_pairings_pooled_over_the_four_fresh_draws(a, b, only, p, same):
    pooled = [_paired(a.format(draw), b.format(draw)) for draw in FRESH_DRAWS]
    assert (sum(c.only_a for c in pooled), sum(c.only_b for c in pooled)) == only
    assert round(mcnemar_exact_p(*only), 2) == float(p)
    if same is not None:
        assert sum(c.same_outcome for c in pooled) == same


def test_over_every_draw_in_both_simulators_2816_and_2655_are_one_policy_by_success():
    """The READMEs: over all 4000 trials of each, 2816 stands in 3961 and 2655 in 3948, paired 45 to 32 (p 0.17)."""
    pooled = [_paired(a.format(draw), b.format(draw))
              for a, b in ((C_2655, C_2816), (GPU_2655, GPU_2816)) for draw in ("", *FRESH_DRAWS)]
    assert sum(c.num_trials for c in pooled) == 4000
    stands = (sum(c.both_stand + c.only_a for c in pooled), sum(c.both_stand + c.only_b for c in pooled))
    assert stands == (3948, 3961)
    only = (sum(c.only_a for c in pooled), sum(c.only_b for c in pooled))
    assert only == (32, 45) and round(mcnemar_exact_p(*only), 2) == 0.17


def test_the_published_causes_of_the_trials_2443_and_2664_lose_follow_from_their_files():
    """2443's C file carries the per-trial failure causes, ragged columns included."""
    paired = _paired(FROM_2166 + "beta_min_0.7_2443_evaluation_mujoco.json", C_2664.format(""))
    assert paired.discordant_causes["only_b"]["unbalanced_final_second"] == 4
    assert paired.discordant_causes["only_a"]["fell_before_gate"] == 3


def test_the_written_json_is_strict_when_no_trial_stands_in_both(tmp_path):
    a = _evaluation(tmp_path / "a.json", [1, 0], [0, 1], [3.0, None])
    b = _evaluation(tmp_path / "b.json", [0, 1], [1, 0], [None, 3.0])
    compare_main([str(a), str(b), "--out", str(tmp_path / "cmp")])
    saved = json.loads((tmp_path / "cmp.json").read_text(), parse_constant=lambda c: pytest.fail(f"{c} in JSON"))
    assert saved["t_stand_both"] == 0 and saved["t_stand_paired_median_change_s"] is None
