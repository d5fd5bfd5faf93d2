"""Finding the checkpoint a script should use, and exporting policies."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from sts_gym.utils.checkpoints import CheckpointNotFoundError, read_checkpoint
from sts_gym.utils.run_folders import DEFAULT_LOG_ROOT, STS_GYM_ROOT_DIR, get_load_path

SHIPPED_POLICIES = Path(STS_GYM_ROOT_DIR) / "resources" / "policies"


def shipped_checkpoint(task: str) -> Path:
    return SHIPPED_POLICIES / task / "model.pt"


def resolve_checkpoint(args: argparse.Namespace, train_cfg) -> Path:
    """The checkpoint named by --load_run/--checkpoint, else the shipped policy, else the latest local run.

    Raises CheckpointNotFoundError (a FileNotFoundError) naming every folder searched, and CheckpointError
    naming the file if it cannot be read or holds NaN/inf weights.
    """
    experiment = args.experiment_name or train_cfg.runner.experiment_name
    experiment_dir = os.path.join(args.logdir or DEFAULT_LOG_ROOT, experiment)
    explicit = args.load_run is not None or args.checkpoint is not None
    shipped = shipped_checkpoint(args.task)
    if not explicit and shipped.is_file():
        checkpoint = shipped
    else:
        try:
            checkpoint = Path(
                get_load_path(
                    experiment_dir,
                    args.load_run if args.load_run is not None else -1,
                    args.checkpoint if args.checkpoint is not None else -1,
                )
            )
        except CheckpointNotFoundError as e:
            where = "" if explicit else f" There is no shipped policy either ({shipped})."
            raise CheckpointNotFoundError(f"{e}{where}") from None
    read_checkpoint(checkpoint, map_location="cpu")  # fail here, before an env is built for it
    return checkpoint


def export_policy(runner, folder: Path) -> list[Path]:
    """TorchScript and ONNX exports of the runner's policy (observation normaliser included)."""
    folder.mkdir(parents=True, exist_ok=True)
    runner.export_policy_to_jit(str(folder), filename="policy.pt")
    runner.export_policy_to_onnx(str(folder), filename="policy.onnx")
    return [folder / "policy.pt", folder / "policy.onnx"]
