"""Multi-GPU (torchrun) setup on top of rsl-rl's built-in distributed PPO.

rsl-rl's ``OnPolicyRunner`` reads ``WORLD_SIZE`` / ``RANK`` / ``LOCAL_RANK`` itself,
initialises NCCL, broadcasts parameters from rank 0, averages gradients and logs/saves
only on rank 0. This module validates that environment up front, picks the per-rank
device (``cuda:LOCAL_RANK``, which rsl-rl requires) and a per-rank seed.

Launch: ``torchrun --nproc_per_node=N sts_gym/scripts/train.py --distributed ...``
"""

from __future__ import annotations

import argparse
import os
import warnings
from collections.abc import Mapping
from dataclasses import dataclass

from sts_gym.utils.devices import DeviceError, cuda_device_count, resolve_device
from sts_gym.utils.errors import UserError
from sts_gym.utils.seeding import random_seed

TORCHRUN_HINT = "launch with: torchrun --nproc_per_node=N sts_gym/scripts/train.py --distributed ..."


@dataclass(frozen=True)
class DistInfo:
    """Process layout of a (possibly) distributed run."""

    world_size: int = 1
    rank: int = 0
    local_rank: int = 0

    @property
    def is_distributed(self) -> bool:
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def _read_int(env: Mapping[str, str], name: str, default: int) -> int:
    raw = env.get(name)
    if raw is None or raw.strip() == "":
        return default
    try:
        return int(raw)
    except ValueError:
        raise ValueError(f"Environment variable {name}={raw!r} is not an integer; {TORCHRUN_HINT}") from None


def dist_info_from_env(env: Mapping[str, str] | None = None) -> DistInfo:
    """Read ``WORLD_SIZE`` / ``RANK`` / ``LOCAL_RANK`` (defaults 1 / 0 / 0) and validate them."""
    env = os.environ if env is None else env
    world_size = _read_int(env, "WORLD_SIZE", 1)
    if world_size < 1:
        raise ValueError(f"WORLD_SIZE={world_size} must be >= 1.")
    if world_size > 1:
        missing = [k for k in ("RANK", "LOCAL_RANK") if not env.get(k, "").strip()]
        if missing:
            raise ValueError(f"WORLD_SIZE={world_size} but {' and '.join(missing)} not set; {TORCHRUN_HINT}")
    rank = _read_int(env, "RANK", 0)
    local_rank = _read_int(env, "LOCAL_RANK", 0)
    if not 0 <= rank < world_size:
        raise ValueError(f"RANK={rank} must be in [0, WORLD_SIZE={world_size}).")
    if not 0 <= local_rank < world_size:
        raise ValueError(f"LOCAL_RANK={local_rank} must be in [0, WORLD_SIZE={world_size}).")
    return DistInfo(world_size=world_size, rank=rank, local_rank=local_rank)


class LaunchError(UserError, RuntimeError):
    """A launch that does not match its flags (--distributed without torchrun, or torchrun without it)."""


def is_main_process(info: DistInfo | None = None) -> bool:
    """True on the process that writes logs, configs and checkpoints (rank 0)."""
    return (dist_info_from_env() if info is None else info).is_main


def rank_seed(base_seed: int, rank: int) -> int:
    """Per-rank seed: ``base_seed + rank``; ``-1`` first draws a random base."""
    if base_seed == -1:
        base_seed = random_seed()
    return base_seed + rank


def _disable_nvls() -> None:
    # NVLink SHARP / multicast must stay off on the lent machines.
    os.environ.setdefault("NCCL_NVLS_ENABLE", "0")
    if os.environ["NCCL_NVLS_ENABLE"] != "0":
        warnings.warn(
            f"NCCL_NVLS_ENABLE={os.environ['NCCL_NVLS_ENABLE']!r} enables NVLink multicast; set it to 0.",
            stacklevel=3,
        )


def configure_distributed(
    args: argparse.Namespace,
    info: DistInfo | None = None,
    base_seed: int | None = None,
    device_count: int | None = None,
) -> tuple[str, int | None]:
    """Validate the launch mode and return ``(device, seed)`` for this process.

    Args:
        args: Parsed flags; uses ``distributed``, ``device`` and ``seed``.
        info: Process layout; default ``dist_info_from_env()``.
        base_seed: Seed used when ``args.seed`` is ``None`` (normally the config's seed).
        device_count: Visible CUDA devices; default ``torch.cuda.device_count()`` (for tests).

    Always sets ``NCCL_NVLS_ENABLE=0`` unless already set (NVLink multicast stays off).

    Returns:
        ``device``: ``cuda:LOCAL_RANK`` when distributed, else ``resolve_device(args.device)``.
        ``seed``: ``(args.seed or base_seed) + rank`` (``-1`` resolved to a random base);
        ``None`` if neither is given.

    Raises:
        LaunchError (a RuntimeError): ``--distributed`` without torchrun, torchrun without ``--distributed``,
            no CUDA, or fewer GPUs than ``LOCAL_RANK`` needs.
        DeviceError (a ValueError): ``--device`` conflicts with the per-rank device, or names no device here.
    """
    info = dist_info_from_env() if info is None else info
    distributed = bool(getattr(args, "distributed", False))
    requested = getattr(args, "device", None)
    seed = getattr(args, "seed", None)
    seed = base_seed if seed is None else seed
    _disable_nvls()

    if not distributed:
        if info.is_distributed:
            raise LaunchError(
                f"WORLD_SIZE={info.world_size} (torchrun) but --distributed was not passed; add --distributed, "
                "or run without torchrun for a single GPU."
            )
        return resolve_device(requested, device_count), seed if seed is None else rank_seed(seed, 0)

    if not info.is_distributed:
        raise LaunchError(
            f"--distributed needs WORLD_SIZE > 1 set by torchrun (got WORLD_SIZE={info.world_size}); "
            f"{TORCHRUN_HINT}. For one GPU, drop --distributed."
        )
    count = cuda_device_count() if device_count is None else device_count
    if count == 0:
        raise LaunchError("--distributed needs CUDA GPUs (NCCL backend), but no CUDA device is available.")
    if info.local_rank >= count:
        raise LaunchError(
            f"LOCAL_RANK={info.local_rank} needs cuda:{info.local_rank}, but only {count} GPU(s) are visible; "
            f"use --nproc_per_node <= {count}."
        )
    device = f"cuda:{info.local_rank}"
    if requested is not None and requested not in ("cuda", device):
        raise DeviceError(
            f"--device {requested!r} conflicts with distributed training: rank {info.rank} must use {device} "
            "(LOCAL_RANK); drop --device or pass --device cuda."
        )
    return device, seed if seed is None else rank_seed(seed, info.rank)
