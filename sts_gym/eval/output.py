"""Where an evaluation's files go and what they are called, for every protocol evaluate.py runs: the names carry
what sets the trials apart (so that evaluations of a run never replace each other), and a file of that name from
another evaluation is kept (the evaluation stops before any work, saying so). `write_report` writes any report's
.json and .md together."""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from sts_gym.eval.rollout import recorded_path
from sts_gym.utils.checkpoints import file_sha256, write_texts_atomically
from sts_gym.utils.errors import UserError
from sts_gym.utils.policy_io import resolve_checkpoint
from sts_gym.utils.run_folders import require_writable_folder

PROTOCOL_RESETS = 50  # trials per lane (per force) of the paper's protocol; a file's name says when it ran fewer


def output_stem(
    args: argparse.Namespace,
    checkpoint: Path,
    seed: int,
    default_seed: int,
    resets: int,
    stem: str = "evaluation",
    *,
    before_seed: Sequence[str] = (),
    before_resets: Sequence[str] = (),
    after_resets: Sequence[str] = (),
) -> str:
    """The name (without .json / .md) of an evaluation's files: `stem` plus whatever sets its trials apart from the
    protocol's run of a release's model.pt: the checkpoint, the backend, then the protocol's own parts
    (`before_seed`), a seed other than the config's, `before_resets`, resets other than the protocol's 50 and
    `after_resets` (evaluate.py's docstring lists them)."""
    if checkpoint.stem != "model":
        stem += f"_{checkpoint.stem}"
    if args.backend != "warp":
        stem += f"_{args.backend}"
    stem += "".join(before_seed)
    if seed != default_seed:
        stem += f"_seed{seed}"
    stem += "".join(before_resets)
    if resets != PROTOCOL_RESETS:
        stem += f"_resets{resets}"
    return stem + "".join(after_resets)


class EvaluationWouldReplaceError(UserError, FileExistsError):
    """The evaluation's file name already holds the evaluation of another checkpoint or other overrides."""


def check_not_replacing(out: Path, stem: str, checkpoint: Path, overrides: list[str]) -> None:
    """Before any work: `<out>/<stem>.json` may be replaced only by the same evaluation again (same checkpoint,
    by content, and the same --set overrides: the name says the rest); else EvaluationWouldReplaceError, which
    says how to keep both. A file that is not an evaluation's JSON (torn, empty) holds nothing to keep."""
    path = out / f"{stem}.json"
    try:
        previous = json.loads(path.read_text())
    except (OSError, ValueError):
        return
    if not isinstance(previous, dict):
        return
    differs = []
    sha = previous.get("checkpoint_sha256")
    if sha is not None and sha != file_sha256(checkpoint):
        differs.append(f"checkpoint {previous.get('checkpoint')}")
    elif sha is None and previous.get("checkpoint") not in (None, recorded_path(checkpoint)):
        differs.append(f"checkpoint {previous.get('checkpoint')}")
    before = (previous.get("protocol") or {}).get("config_overrides", [])
    if sorted(before) != sorted(overrides):
        differs.append(f"--set {' '.join(before) or '(none)'}")
    if differs:
        raise EvaluationWouldReplaceError(
            f"{path} holds another evaluation ({', '.join(differs)}) and is kept: pass --out <another folder> to "
            f"write this one beside it, or remove that file to replace it"
        )


def output_place(args: argparse.Namespace, ckpt: Path, stem: str) -> Path:
    """The folder of the evaluation's files (--out, else <run>/evaluation), checked before any work, with `stem`
    (from `output_stem`) not holding another evaluation."""
    out = Path(args.out) if args.out else ckpt.parent / "evaluation"
    require_writable_folder(out, "--out")
    check_not_replacing(out, stem, ckpt, args.overrides)
    return out


def checkpoint_and_files(
    args: argparse.Namespace, train_cfg: Any, seed: int, resets: int, stem: str = "evaluation", **parts: Sequence[str]
) -> tuple[Path, Path, str]:
    """The checkpoint the flags name (printed), then the folder and the name of the evaluation's files
    (`output_stem` with the protocol's `parts`, `output_place`), all checked before any work."""
    ckpt = resolve_checkpoint(args, train_cfg)
    print(f"[evaluate] checkpoint: {ckpt}")
    stem = output_stem(args, ckpt, seed, int(train_cfg.seed), resets, stem, **parts)
    return ckpt, output_place(args, ckpt, stem), stem


def written(js: Path, md: Path, files: dict[str, Any]) -> dict:
    """What evaluate.py returns: the JSON written, with the output paths under "files"."""
    print(f"[evaluate] wrote {js} and {md}")
    data = json.loads(js.read_text())
    data["files"] = files
    return data


def json_safe(x: Any) -> Any:
    """NaN/inf -> None (strict JSON), numpy/tensors -> Python."""
    if isinstance(x, dict):
        return {str(k): json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_safe(v) for v in x]
    if isinstance(x, (torch.Tensor, np.ndarray)):
        return json_safe(x.tolist())
    if isinstance(x, np.generic):
        return json_safe(x.item())
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def write_report(data: dict, markdown: str, out_dir: str | Path, stem: str) -> tuple[Path, Path]:
    """`<out>/<stem>.json` (strict JSON: NaN/inf written as null) and `<out>/<stem>.md`, written together
    atomically: a kill or a full disk never leaves a torn file, or one file of a new report beside the other of
    an old one."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    js, md = out / f"{stem}.json", out / f"{stem}.md"
    write_texts_atomically({js: json.dumps(json_safe(data), indent=2, allow_nan=False), md: markdown + "\n"})
    return js, md
