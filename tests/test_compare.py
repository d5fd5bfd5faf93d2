"""Paired comparison of two evaluations (sts_gym.tasks.g1_sts.eval.compare, compare_evals.py)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from sts_gym.tasks.g1_sts.eval.compare import NotComparable, compare, load_evaluation, mcnemar_exact_p
from sts_gym.tasks.g1_sts.eval.result import SCHEMA
from sts_gym.tasks.g1_sts.scripts.compare_evals import main as compare_main


def _evaluation(
    path: Path, success, terminated, t_stand, lane=None, pose=None, seed=1, steps=2000, lane_heights=(0.30, 0.40)
) -> Path:
    n = len(success)
    lane = list(lane) if lane is not None else [i % 2 for i in range(n)]
    pose = list(pose) if pose is not None else list(range(n))
    data = {
        "schema": SCHEMA,
        "task": "g1_sts",
        "seed": seed,
        "protocol": {"steps": steps},
        "lane_heights": list(lane_heights),
        "trials": {
            "lane": lane,
            "pose_index": pose,
            "success": list(success),
            "terminated": list(terminated),
            "t_stand_s": list(t_stand),
        },
    }
    path.write_text(json.dumps(data))
    return path


@pytest.mark.parametrize(
    "only_a, only_b, p", [(0, 0, 1.0), (3, 14, 0.012725830078125), (0, 5, 0.0625), (5, 5, 1.0), (10, 22, 0.05010)]
)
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


@pytest.mark.parametrize(
    "change, message",
    [
        ({"pose": [0, 1, 2, 9]}, "1 of 4 trials start from another lane or pose"),
        ({"lane": [1, 0, 0, 1]}, "2 of 4 trials start from another lane or pose"),
        ({"steps": 500}, "same --steps"),
        ({"lane_heights": (0.31, 0.42)}, "the chairs differ"),
    ],
)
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


@pytest.mark.parametrize(
    "content, message",
    [
        (None, "no such file"),
        ("{not json", "not a JSON file"),
        (json.dumps({"schema": "sts_gym.push_sweep/1"}), "not a sit-to-stand evaluation"),
        (json.dumps({"schema": SCHEMA, "trials": {"lane": [0]}}), "lack pose_index, success, terminated, t_stand_s"),
    ],
)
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


@pytest.mark.parametrize(
    "out, written", [("beta_0.7_vs_0.6", "beta_0.7_vs_0.6"), ("cmp.json", "cmp"), ("cmp.md", "cmp")]
)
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
    a = _with_columns(
        _evaluation(tmp_path / "a.json", [1, 0, 0], [0, 1, 0], [3.0, None, 4.0]),
        failure=[None, "fell_before_gate", "unbalanced_final_second"],
        unbalanced_parts=[None, None, ["head_low", "tilted"]],
    )
    c = compare(load_evaluation(a), load_evaluation(a))
    assert c.same_outcome == 3 and c.both_stand == 1


def test_the_trials_that_stand_with_one_only_are_sorted_by_why_the_other_fails(tmp_path, capsys):
    # trial:      0      1                 2                        3                 4
    # A:       stood  stood            stood                    fell_before_gate  stood
    # B:       stood  fell_after_gate  unbalanced_final_second  stood             fell_after_gate
    a = _with_causes(
        _evaluation(tmp_path / "a.json", [1, 1, 1, 0, 1], [0, 0, 0, 1, 0], [3.0, 3.0, 3.0, None, 3.0]),
        [None, None, None, "fell_before_gate", None],
    )
    b = _with_causes(
        _evaluation(tmp_path / "b.json", [1, 0, 0, 1, 0], [0, 1, 0, 0, 1], [3.0, 3.5, 3.0, 3.0, 2.0]),
        [None, "fell_after_gate", "unbalanced_final_second", None, "fell_after_gate"],
    )
    c = compare_main([str(a), str(b), "--out", str(tmp_path / "cmp")])
    assert c.discordant_causes["only_a"] == {
        "fell_before_gate": 0,
        "fell_after_gate": 2,
        "never_reached_gate": 0,
        "unbalanced_final_second": 1,
    }
    assert c.discordant_causes["only_b"] == {
        "fell_before_gate": 1,
        "fell_after_gate": 0,
        "never_reached_gate": 0,
        "unbalanced_final_second": 0,
    }
    printed = capsys.readouterr().out
    assert (
        "Of the 3 trials that stand only with A, with B: 2 fell after it, 1 stood but not balanced through the "
        "final second. Of the 1 trials that stand only with B, with A: 1 fell before the head"
    ) in printed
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


def test_the_pairing_of_several_draws_pools_by_summing_the_discordant_counts(tmp_path):
    """How pairings over several draws of starting poses are pooled: the discordant counts add up, and the pooled
    McNemar p is the exact test on the sums (not a mean of the per-draw p)."""
    draws = [([1, 1, 0, 1], [1, 0, 1, 1]), ([1, 0, 0, 1], [1, 1, 1, 1]), ([0, 1, 1, 1], [1, 1, 1, 0])]
    pooled = []
    for i, (sa, sb) in enumerate(draws):
        fall = lambda s: [1 - x for x in s]  # noqa: E731
        stand = lambda s: [3.0 if x else None for x in s]  # noqa: E731
        a = _evaluation(tmp_path / f"a{i}.json", sa, fall(sa), stand(sa), seed=i + 2)
        b = _evaluation(tmp_path / f"b{i}.json", sb, fall(sb), stand(sb), seed=i + 2)
        pooled.append(compare(load_evaluation(a), load_evaluation(b)))
    for c in pooled:
        assert c.mcnemar_p == mcnemar_exact_p(c.only_a, c.only_b)
        assert c.same_outcome == c.num_trials - c.only_a - c.only_b
    only = (sum(c.only_a for c in pooled), sum(c.only_b for c in pooled))
    assert only == (2, 4)
    assert mcnemar_exact_p(*only) == pytest.approx(0.6875)


def test_the_written_json_is_strict_when_no_trial_stands_in_both(tmp_path):
    a = _evaluation(tmp_path / "a.json", [1, 0], [0, 1], [3.0, None])
    b = _evaluation(tmp_path / "b.json", [0, 1], [1, 0], [None, 3.0])
    compare_main([str(a), str(b), "--out", str(tmp_path / "cmp")])
    saved = json.loads((tmp_path / "cmp.json").read_text(), parse_constant=lambda c: pytest.fail(f"{c} in JSON"))
    assert saved["t_stand_both"] == 0 and saved["t_stand_paired_median_change_s"] is None
