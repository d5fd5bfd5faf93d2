"""Checkpoint files: atomic writes, and reading them with one-line errors that name the file.

Imports torch only (not rsl-rl, MuJoCo or Warp).
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import os
import re
import shutil
import socket
import time
import uuid
from collections.abc import Iterator, Mapping
from typing import IO, Any

import torch

from sts_gym.utils.errors import UserError

NETWORK_KEYS = ("actor_state_dict", "critic_state_dict")
"""The networks of an rsl-rl PPO checkpoint."""


class CheckpointError(UserError):
    """A checkpoint that cannot be used as asked; the message is one line that names the file."""


class CheckpointNotFoundError(CheckpointError, FileNotFoundError):
    """No checkpoint where one was asked for."""


class CheckpointUnreadableError(CheckpointError):
    """A checkpoint that may be whole but cannot be read here and now (no permission, an I/O error, no memory):
    never skipped for an older one, unlike a damaged file."""


# torch.load failures that say nothing about the file's content; any other means the file is damaged.
_NOT_DAMAGE = (errno.EACCES, errno.EPERM, errno.EIO, errno.ENOMEM)


def file_sha256(path: str | os.PathLike) -> str:
    """Hex SHA-256 of a file's bytes: names a checkpoint by content, so a record of it survives the file moving."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


class DiskFullError(UserError, OSError):
    """A file could not be written for want of space; what was there before is kept."""


_DISK_FULL = (errno.ENOSPC, errno.EDQUOT)


def _disk_full_error(path: str, error: OSError) -> DiskFullError:
    folder = os.path.dirname(path)
    try:
        free = f"{shutil.disk_usage(folder).free / 2**20:.0f} MiB free there"
    except OSError:
        free = "free space unknown"
    full = DiskFullError(
        f"cannot write {path}: {error.strerror} ({free}); the file it would replace is kept as it "
        "was: free some space and run again (a training goes on from its last checkpoint with "
        "--resume)"
    )
    full.errno = error.errno
    return full


# Temporary files are hidden and not named model_<it>.pt, so nothing lists one as a checkpoint while it is
# written; their names say which process on which host writes them, so that one a killed process left behind can
# be told from one being written and removed (`remove_stale_temporaries`).
_HOST = hashlib.sha256(socket.gethostname().encode()).hexdigest()[:8]
_TEMPORARY = re.compile(r"^\..+\.(?P<host>[0-9a-f]{8})-(?P<pid>\d+)\.[0-9a-f]{8}\.tmp$")
_OLD_TEMPORARY = re.compile(r"^\..+\.[0-9a-f]{8}\.tmp$")  # before the names carried the writer
OLD_TEMPORARY_AGE_S = 3600.0  # such a file this old is no write in progress


def _temporary_path(path: str) -> str:
    folder, name = os.path.split(os.path.abspath(path))
    return os.path.join(folder, f".{name}.{_HOST}-{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")


def _process_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's, alive
        return True
    return True


def remove_stale_temporaries(folder: str | os.PathLike) -> list[str]:
    """Remove the temporary files that writers killed mid-write left in ``folder``: those of processes of this host
    that are gone, and those without a writer in their name older than an hour. Returns the names removed."""
    removed = []
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return removed
    now = time.time()
    for entry in entries:
        m = _TEMPORARY.match(entry.name)
        if m is not None:
            stale = m["host"] == _HOST and not _process_alive(int(m["pid"]))
        else:
            stale = _OLD_TEMPORARY.match(entry.name) is not None and _age(entry, now) > OLD_TEMPORARY_AGE_S
        if stale and entry.is_file(follow_symlinks=False):
            with contextlib.suppress(FileNotFoundError):
                os.remove(entry.path)
                removed.append(entry.name)
    return removed


def _age(entry: os.DirEntry, now: float) -> float:
    try:
        return now - entry.stat(follow_symlinks=False).st_mtime
    except OSError:
        return 0.0


def _after_failed_write(temporaries: list[str], path: str, error: BaseException) -> None:
    """The temporary files removed; a full disk while writing ``path`` turned into DiskFullError."""
    for tmp in temporaries:
        with contextlib.suppress(FileNotFoundError):
            os.remove(tmp)
    if isinstance(error, OSError) and not isinstance(error, UserError) and error.errno in _DISK_FULL:
        raise _disk_full_error(path, error) from None


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike, text: bool = False) -> Iterator[IO[Any]]:
    """Open a temporary file next to ``path`` for writing (binary, or UTF-8 text); on success it replaces
    ``path`` in one step.

    Readers see the old file or the complete new one, never a torn one (a run killed mid-save, a full disk).
    On error the temporary file is removed and ``path`` is left as it was; a full disk (or quota) is a
    DiskFullError, a UserError that says so. Temporaries that killed writers left in the folder are removed first.
    """
    path = os.fspath(path)
    remove_stale_temporaries(os.path.dirname(os.path.abspath(path)))
    tmp = _temporary_path(path)
    try:
        with open(tmp, "x" if text else "xb", encoding="utf-8" if text else None) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())  # the data is on disk before the name points at it
        os.replace(tmp, path)
    except BaseException as e:
        _after_failed_write([tmp], path, e)
        raise


def write_texts_atomically(texts: Mapping[str | os.PathLike, str]) -> None:
    """Write several UTF-8 files that belong together (a report's JSON and Markdown): all are written in full to
    temporary files first, then renamed into place one after the other, so that a kill or a full disk while
    writing leaves every old file as it was (only a kill between the renames, microseconds, could part them)."""
    written: list[tuple[str, str]] = []
    try:
        for path, text in texts.items():
            path = os.fspath(path)
            remove_stale_temporaries(os.path.dirname(os.path.abspath(path)))
            tmp = _temporary_path(path)
            written.append((tmp, path))
            with open(tmp, "x", encoding="utf-8") as f:
                f.write(text)
                f.flush()
                os.fsync(f.fileno())
        for tmp, path in written:
            os.replace(tmp, path)
    except BaseException as e:
        _after_failed_write([tmp for tmp, _ in written], written[-1][1] if written else "", e)
        raise


def _corrupt(path: str, size: int) -> CheckpointError:
    return CheckpointError(f"checkpoint {path} is corrupt or truncated ({size} bytes): it cannot be read")


def load_checkpoint_file(path: str | os.PathLike, map_location: str | None = None) -> dict[str, Any]:
    """``torch.load`` of an rsl-rl training checkpoint; an empty, torn or foreign file raises ``CheckpointError``."""
    path = os.fspath(path)
    try:
        size = os.path.getsize(path)
    except FileNotFoundError:
        raise CheckpointNotFoundError(f"checkpoint {path} does not exist") from None
    if size == 0:
        raise CheckpointError(f"checkpoint {path} is empty (0 bytes)")
    if map_location is None and not torch.cuda.is_available():
        map_location = "cpu"  # a checkpoint saved on a GPU would otherwise not load here at all
    try:
        loaded = torch.load(path, map_location=map_location, weights_only=False)
    except MemoryError:
        raise CheckpointUnreadableError(
            f"checkpoint {path} ({size} bytes) could not be loaded: out of memory; free some and run again"
        ) from None
    except OSError as e:
        if e.errno not in _NOT_DAMAGE:  # a truncated zip can fail as EINVAL, say
            raise _corrupt(path, size) from None
        raise CheckpointUnreadableError(
            f"checkpoint {path} cannot be read here: {e.strerror or e} (the file may be whole: fix that and run again)"
        ) from None
    except Exception:  # torch.load fails in many ways (zip, pickle, EOF) on a damaged file; all mean the same here
        raise _corrupt(path, size) from None
    if not isinstance(loaded, dict) or NETWORK_KEYS[0] not in loaded:
        raise CheckpointError(
            f"checkpoint {path} is not an rsl-rl training checkpoint (no {NETWORK_KEYS[0]}; "
            "policy.pt / policy.onnx are exports, not checkpoints)"
        )
    return loaded


def checkpoint_problem(path: str | os.PathLike) -> str | None:
    """Why ``path`` is damaged (empty, torn, not a checkpoint), or ``None`` if it loads; a checkpoint that cannot be
    read for another reason (CheckpointUnreadableError) is raised, not reported, so that no caller skips it."""
    try:
        load_checkpoint_file(path, map_location="cpu")
    except CheckpointUnreadableError:
        raise
    except CheckpointError as e:
        return str(e)
    return None


def non_finite_tensors(loaded: Mapping[str, Any]) -> list[str]:
    """``"<network> <tensor>"`` for every network tensor of a checkpoint holding NaN or inf."""
    bad = []
    for key in NETWORK_KEYS:
        for name, tensor in (loaded.get(key) or {}).items():
            if torch.is_tensor(tensor) and tensor.is_floating_point() and not bool(torch.isfinite(tensor).all()):
                bad.append(f"{key.removesuffix('_state_dict')} {name}")
    return bad


def read_checkpoint(path: str | os.PathLike, map_location: str | None = None) -> dict[str, Any]:
    """A readable rsl-rl checkpoint with finite weights, else ``CheckpointError`` naming the file and the fault."""
    loaded = load_checkpoint_file(path, map_location)
    bad = non_finite_tensors(loaded)
    if bad:
        shown = ", ".join(bad[:3]) + (f" and {len(bad) - 3} more" if len(bad) > 3 else "")
        raise CheckpointError(
            f"checkpoint {os.fspath(path)} has NaN/inf weights ({shown}): training had diverged; "
            "pick an earlier one with --checkpoint"
        )
    return loaded


def state_mismatch(
    saved: Mapping[str, torch.Tensor], expected: Mapping[str, torch.Tensor], sizes: Mapping[str, int | None]
) -> str | None:
    """How a saved network state differs from the model built for the task, or ``None`` if it fits.

    ``sizes`` names the task's sizes (``{"observation": 97, "action": 29}``): a shape that differs where the
    model has one of them is reported as that size, e.g. ``observation size 50 vs the task's 97``.
    """
    missing, unexpected = sorted(expected.keys() - saved.keys()), sorted(saved.keys() - expected.keys())
    if missing or unexpected:
        return f"a different network (missing {missing[:3]}, unexpected {unexpected[:3]})"
    for name, tensor in expected.items():
        got, want = tuple(saved[name].shape), tuple(tensor.shape)
        if got == want:
            continue
        if len(got) == len(want):
            for g, w in zip(got, want):
                named = [what for what, size in sizes.items() if g != w and w == size]
                if named:
                    return f"{named[0]} size {g} vs the task's {w}"
        return f"{name} has shape {got} vs the task's {want}"
    return None
