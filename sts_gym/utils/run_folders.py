"""Where runs live: the log root, run folder names, and finding the checkpoint to load in them."""

from __future__ import annotations

import os
import re
import tempfile
import warnings
from pathlib import Path

from sts_gym import STS_GYM_ROOT
from sts_gym.utils.checkpoints import (
    CheckpointError,
    CheckpointNotFoundError,
    checkpoint_problem,
    load_checkpoint_file,
    remove_stale_temporaries,
)
from sts_gym.utils.errors import UserError

STS_GYM_ROOT_DIR: str = STS_GYM_ROOT
"""Repository root (the folder holding ``sts_gym/``, ``logs/``, ``resources/``); ``sts_gym.STS_GYM_ROOT``."""

DEFAULT_LOG_ROOT: str = os.path.join(STS_GYM_ROOT_DIR, "logs")
"""Default root of ``<log_root>/<experiment_name>/<timestamp>_<run_name>`` run folders."""

RUN_TIMESTAMP_FORMAT: str = "%Y-%m-%d_%H-%M-%S"

_CHECKPOINT_RE = re.compile(r"^model_(\d+)\.pt$")


class OutputFolderError(UserError, OSError):
    """A folder that outputs cannot be written to."""


def require_writable_folder(folder: str | os.PathLike, flag: str) -> None:
    """Before any work: files can be created in ``folder`` (or, where it does not exist yet, in the nearest folder
    above it that does, which makes it). OutputFolderError naming ``flag``, the option that picks it, if not.
    Creates nothing."""
    folder = Path(folder).expanduser().absolute()
    nearest = next(p for p in (folder, *folder.parents) if p.exists())
    if not nearest.is_dir():
        raise OutputFolderError(f"cannot write to {folder}: {nearest} is a file, not a folder; pick another {flag}")
    try:
        with tempfile.TemporaryFile(dir=nearest):
            pass
    except OSError as e:
        raise OutputFolderError(
            f"cannot write to {folder}: {e.strerror or e} ({nearest}); pick another {flag}"
        ) from None


def list_runs(root: str) -> list[str]:
    """Run folder names under an experiment folder, sorted by name (oldest first)."""
    return sorted(e.name for e in os.scandir(root) if e.is_dir() and e.name != "exported")


def list_checkpoints(run_dir: str) -> list[int]:
    """Iterations of the ``model_<it>.pt`` files in ``run_dir``, ascending (numeric)."""
    its = []
    for name in os.listdir(run_dir):
        m = _CHECKPOINT_RE.match(name)
        if m and os.path.isfile(os.path.join(run_dir, name)):
            its.append(int(m.group(1)))
    return sorted(its)


def _as_run_index(load_run: str | int) -> int | None:
    if isinstance(load_run, bool):
        return None
    if isinstance(load_run, int):
        return load_run
    if isinstance(load_run, str) and re.fullmatch(r"-?\d+", load_run.strip()):
        return int(load_run)
    return None


def get_load_path(root: str, load_run: str | int | None = -1, checkpoint: int | None = -1) -> str:
    """Path of the checkpoint to load from the experiment folder ``root``.

    Args:
        root: Experiment folder whose subfolders are runs (``<timestamp>_<run_name>``).
        load_run: ``-1`` (or ``None`` / ``""``) = latest run that has a checkpoint; another int = index into the
            runs sorted by name (``-2`` = the one before the latest); a string = a run
            folder name inside ``root`` or an absolute path to a run folder.
        checkpoint: ``-1`` (or ``None``) = the highest ``model_<it>.pt`` of the run that can be read: an empty
            or torn one is skipped with a warning, to the run's previous checkpoint (never into another run);
            otherwise ``model_<checkpoint>.pt``, which must be readable.

    Raises:
        CheckpointNotFoundError (a FileNotFoundError): ``root`` missing or without runs, run missing, or
            checkpoint missing.
        CheckpointError: the checkpoint asked for by number cannot be read, or none of the run's can.
    """
    root = os.path.abspath(os.path.expanduser(str(root)))
    if load_run is None or load_run == "":
        load_run = -1
    run_dir = _run_to_search(root, load_run)
    remove_stale_temporaries(run_dir)  # what a save that was killed left
    its = list_checkpoints(run_dir)
    if checkpoint is None or checkpoint == -1:
        if not its:
            # A release folder (resources/policies/<task>/) holds model.pt, which the scripts load when no run is named.
            release = (
                " It holds model.pt, a released policy: leave out --load_run and --checkpoint to use the task's own, "
                "or copy it into a run folder as model_<it>.pt."
                if os.path.isfile(os.path.join(run_dir, "model.pt"))
                else " Pick another run with --load_run."
            )
            raise CheckpointNotFoundError(
                f"Run folder {run_dir!r} has no model_<it>.pt checkpoint (contents: {sorted(os.listdir(run_dir))})."
                + release
            )
        problems = []
        for it in reversed(its):
            path = os.path.join(run_dir, f"model_{it}.pt")
            problem = checkpoint_problem(path)
            if problem is None:
                return path
            problems.append(problem)
            if it != its[0]:
                warnings.warn(f"skipping {problem}; trying the previous checkpoint", stacklevel=2)
        # Another run's checkpoint is never taken in its place: resuming it would continue some other training.
        others = [r for r in list_runs(os.path.dirname(run_dir)) if r != os.path.basename(run_dir)]
        listed = f" (the others: {', '.join(others[-3:])})" if others else ""
        raise CheckpointError(
            f"{problems[0]}; run {run_dir} has no other readable checkpoint, and another run's is not taken in its "
            f"place: pick the run to load with --load_run <run folder>{listed}"
        )
    if checkpoint not in its:
        raise CheckpointNotFoundError(
            f"Checkpoint model_{checkpoint}.pt not found in {run_dir!r}. Available iterations: {its or 'none'}; "
            "use --checkpoint -1 for the latest."
        )
    path = os.path.join(run_dir, f"model_{checkpoint}.pt")
    load_checkpoint_file(path, map_location="cpu")  # raises, naming the file, if it cannot be read
    return path


def _run_to_search(root: str, load_run: str | int) -> str:
    """The run folder that ``load_run`` selects; for ``-1`` the newest run that has a checkpoint."""
    if isinstance(load_run, (str, os.PathLike)) and os.path.isdir(os.path.join(root, os.fspath(load_run))):
        return os.path.join(root, os.fspath(load_run))  # also covers absolute paths
    if not os.path.isdir(root):
        raise CheckpointNotFoundError(
            f"Experiment folder {root!r} does not exist. Check --experiment_name / --logdir, "
            "or train first (runs are saved under <logdir>/<experiment_name>/)."
        )
    runs = list_runs(root)
    index = _as_run_index(load_run)
    if index is None:
        raise CheckpointNotFoundError(
            f"Run {load_run!r} not found in {root!r}. Available runs: {runs or 'none'}. "
            "Pass --load_run <run folder name>, an absolute run path, or -1 for the latest."
        )
    if not runs:
        raise CheckpointNotFoundError(f"No runs in experiment folder {root!r}; train first or fix --experiment_name.")
    if index == -1:
        with_ckpt = [r for r in runs if list_checkpoints(os.path.join(root, r))]
        if not with_ckpt:
            raise CheckpointNotFoundError(f"No run in {root!r} has a model_<it>.pt checkpoint (runs found: {runs}).")
        if with_ckpt[-1] != runs[-1]:
            print(f"[get_load_path] Latest run {runs[-1]!r} has no checkpoint; using {with_ckpt[-1]!r}.")
        return os.path.join(root, with_ckpt[-1])
    if not -len(runs) <= index < len(runs):
        raise CheckpointNotFoundError(f"Run index {index} out of range: {root!r} has {len(runs)} runs: {runs}.")
    return os.path.join(root, runs[index])
