"""Turning ``--device`` values into concrete torch device strings."""

from __future__ import annotations

import re
import warnings

import torch

from sts_gym.utils.errors import UserError

CPU_DEFAULT_NUM_ENVS: int = 16
"""On CPU, ``env.num_envs`` is capped to ``env.num_envs_cpu`` (this when unset) unless ``--num_envs`` is given."""

DEVICE_RE = re.compile(r"^(cpu|cuda(?::(\d+))?)$")
"""The device strings accepted: ``cpu``, ``cuda``, ``cuda:N``."""


class DeviceError(UserError, ValueError):
    """A ``--device`` that is not a device, or a CUDA device this machine does not have."""


def cuda_device_count() -> int:
    """Visible CUDA devices (0 without CUDA)."""
    return torch.cuda.device_count() if torch.cuda.is_available() else 0


def resolve_device(requested: str | None, device_count: int | None = None) -> str:
    """Turn ``None`` / ``"cpu"`` / ``"cuda"`` / ``"cuda:N"`` into a concrete device string.

    ``None`` picks ``"cuda:0"`` when a GPU is visible, else ``"cpu"`` (with a warning).
    ``device_count`` overrides ``torch.cuda.device_count()`` (for tests).

    Raises:
        DeviceError (a ValueError): unknown device string, or a CUDA device that does not exist.
    """
    count = cuda_device_count() if device_count is None else device_count
    if requested is None:
        if count > 0:
            return "cuda:0"
        warnings.warn(
            "No CUDA device found: running on CPU, which is slow; a small env.num_envs "
            "(env.num_envs_cpu) is used unless --num_envs is given.",
            stacklevel=2,
        )
        return "cpu"
    m = DEVICE_RE.match(requested.strip().lower())
    if m is None:
        raise DeviceError(f"Unknown device {requested!r}; use 'cpu', 'cuda' or 'cuda:N'.")
    if m.group(1) == "cpu":
        return "cpu"
    index = int(m.group(2)) if m.group(2) is not None else 0
    if count == 0:
        raise DeviceError(f"Device {requested!r} requested but CUDA is not available here; use --device cpu.")
    if index >= count:
        raise DeviceError(
            f"Device {requested!r} does not exist: {count} CUDA device(s) visible "
            f"({', '.join(f'cuda:{i}' for i in range(count))})."
        )
    return f"cuda:{index}"
