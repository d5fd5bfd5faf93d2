"""plot_curriculum.py: a run's curriculum curves beside the paper's, with the final-condition steps when logged."""

from __future__ import annotations

import csv

import pytest

from sts_gym.scripts import plot_curriculum

BASE = ("Curriculum/f_max", "Curriculum/beta_max", "Curriculum/top_level_fraction")


def _curves(path, tags):
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["iteration", *tags])
        w.writeheader()
        for it in range(5):
            w.writerow({"iteration": it, **{t: 200.0 - 40 * it if "f_max" in t else 0.1 * it for t in tags}})
    return path


def test_the_plot_has_a_panel_for_the_final_condition_steps_only_where_a_run_logs_them(tmp_path, monkeypatch):
    panels = []
    import matplotlib.pyplot as plt

    real_subplots = plt.subplots

    def recording_subplots(rows, cols, **kw):
        panels.append(cols)
        return real_subplots(rows, cols, **kw)

    monkeypatch.setattr(plt, "subplots", recording_subplots)
    old = _curves(tmp_path / "old.csv", BASE)
    new = _curves(tmp_path / "new.csv", (*BASE, plot_curriculum.FINAL_STEPS_TAG))
    out = plot_curriculum.main(["--curves", f"old={old}", "--out", str(tmp_path / "a.png")])
    assert out.is_file() and out.stat().st_size > 0
    plot_curriculum.main(["--curves", f"old={old}", "--curves", f"new={new}", "--out", str(tmp_path / "b.png")])
    assert panels == [3, 4]


def test_a_missing_curves_file_is_one_error(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        plot_curriculum.main(["--curves", f"x={tmp_path / 'none.csv'}", "--out", str(tmp_path / "a.png")])
    assert e.value.code == 2 and "error:" in capsys.readouterr().err
