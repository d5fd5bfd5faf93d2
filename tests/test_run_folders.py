"""Tests for sts_gym.utils.run_folders: finding the checkpoint to load in an experiment's run folders."""

from __future__ import annotations

import pytest
import torch

from sts_gym.utils.run_folders import get_load_path

# --------------------------------------------------------------------------------------
# get_load_path
# --------------------------------------------------------------------------------------


def _make_run(root, name, its=()):
    run = root / name
    run.mkdir(parents=True)
    for it in its:
        torch.save({"actor_state_dict": {}, "iter": it}, run / f"model_{it}.pt")
    return run


def test_get_load_path_latest_run_numeric_checkpoint(tmp_path):
    _make_run(tmp_path, "2026-01-01_10-00-00_a", [0, 50])
    latest = _make_run(tmp_path, "2026-01-02_10-00-00_b", [0, 20, 100, 9])
    (latest / "model_999.pt.tmp").write_bytes(b"")
    (latest / "notes_model.txt").write_bytes(b"")
    (tmp_path / "exported").mkdir()
    (tmp_path / "zzz_file.txt").write_text("not a run")
    assert get_load_path(str(tmp_path)) == str(latest / "model_100.pt")
    assert get_load_path(str(tmp_path), load_run="-1") == str(latest / "model_100.pt")
    assert get_load_path(str(tmp_path), load_run="", checkpoint=None) == str(latest / "model_100.pt")
    assert get_load_path(str(tmp_path), checkpoint=20) == str(latest / "model_20.pt")


def test_get_load_path_named_absolute_and_indexed_runs(tmp_path):
    first = _make_run(tmp_path, "2026-01-01_10-00-00_a", [5])
    _make_run(tmp_path, "2026-01-02_10-00-00_b", [7])
    assert get_load_path(str(tmp_path), load_run="2026-01-01_10-00-00_a") == str(first / "model_5.pt")
    assert get_load_path("/nonexistent/ignored", load_run=str(first)) == str(first / "model_5.pt")
    assert get_load_path(str(tmp_path), load_run=-2) == str(first / "model_5.pt")


def test_get_load_path_skips_latest_run_without_checkpoint(tmp_path):
    good = _make_run(tmp_path, "2026-01-01_10-00-00_a", [3])
    _make_run(tmp_path, "2026-01-02_10-00-00_crashed")
    assert get_load_path(str(tmp_path)) == str(good / "model_3.pt")


def test_get_load_path_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist.*--experiment_name"):
        get_load_path(str(tmp_path / "missing"))
    with pytest.raises(FileNotFoundError, match="No runs in experiment folder"):
        get_load_path(str(tmp_path))
    _make_run(tmp_path, "2026-01-01_10-00-00_empty")
    with pytest.raises(FileNotFoundError, match="No run in .* has a model_"):
        get_load_path(str(tmp_path))
    with pytest.raises(FileNotFoundError, match="has no model_<it>.pt checkpoint.*Pick another run"):
        get_load_path(str(tmp_path), load_run="2026-01-01_10-00-00_empty")
    release = tmp_path / "release"  # a folder like resources/policies/<task>/, named by path
    release.mkdir()
    (release / "model.pt").write_bytes(b"")
    with pytest.raises(FileNotFoundError, match="holds model.pt, a released policy: leave out --load_run"):
        get_load_path(str(tmp_path), load_run=str(release))
    _make_run(tmp_path, "2026-01-02_10-00-00_b", [1, 2])
    with pytest.raises(FileNotFoundError, match=r"model_3.pt not found.*Available iterations: \[1, 2\]"):
        get_load_path(str(tmp_path), checkpoint=3)
    with pytest.raises(FileNotFoundError, match="Run 'nope' not found.*2026-01-02_10-00-00_b"):
        get_load_path(str(tmp_path), load_run="nope")
    with pytest.raises(FileNotFoundError, match="out of range"):
        get_load_path(str(tmp_path), load_run=5)
