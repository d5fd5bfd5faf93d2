"""Generate the G1 sit-to-stand IK pose library (seated starts + paired standing references).

    python sts_gym/tasks/g1_sts/scripts/make_pose_library.py --force   # the shipped library: 8 lanes x 3658 poses
    python sts_gym/tasks/g1_sts/scripts/make_pose_library.py --seat-heights 0.31 0.42 --poses-per-lane 256 \\
        --out /tmp/eval.npz

Deterministic: the same seed and arguments give bitwise-identical arrays whatever --workers is. Without --out
the shipped library is the output, and it is only replaced with --force. The output folder is checked before
any work; the file is written atomically (a failed run leaves the old one and no temporary file).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[4]))  # the repository root

from sts_gym.tasks.g1_sts.constants import LANE0_SEAT_TOP, LANE_OFFSETS
from sts_gym.tasks.g1_sts.poses import generator, library
from sts_gym.utils.cli import exit_on_user_error
from sts_gym.utils.errors import UserError


def output_path(out: Path | None, force: bool) -> Path:
    """Where the library goes: ``out``, else the shipped library, which an existing file there only gets replaced
    by with ``force``. Raises UserError, before hours of generation, if the file cannot be written there."""
    shipped = library.default_library_path()
    path = shipped if out is None else out
    if path.resolve() == shipped.resolve() and path.exists() and not force:
        raise UserError(
            f"{path} is the shipped pose library: pass --force to replace it, or --out PATH to write another file"
        )
    if path.is_dir():
        raise UserError(f"--out {path} is a folder: give a file name, e.g. {path / 'poses.npz'}")
    nearest = next(folder for folder in path.absolute().parents if folder.exists())
    if not nearest.is_dir():
        raise UserError(
            f"cannot write the pose library to {path}: {nearest} is a file, not a folder; pick another --out"
        )
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=path.parent):
            pass
    except OSError as e:
        raise UserError(f"cannot write the pose library to {path}: {e.strerror or e}; pick another --out") from None
    return path


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument(
        "--seat-heights",
        type=float,
        nargs="+",
        default=None,
        help=f"nominal seat tops (m), one lane each; default: fitted lane 0 ({LANE0_SEAT_TOP}) + the paper's "
        f"offsets {list(LANE_OFFSETS)}",
    )
    p.add_argument("--poses-per-lane", type=int, default=generator.DEFAULT_POSES_PER_LANE)
    p.add_argument("--seed", type=int, default=generator.DEFAULT_SEED)
    p.add_argument(
        "--seat-jitter", type=float, default=generator.SEAT_JITTER, help="+- seat-height jitter per pose (m)"
    )
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        help=f"output file (default: the shipped library, {library.default_library_path()})",
    )
    p.add_argument("--force", action="store_true", help="replace the shipped library")
    p.add_argument("--workers", type=int, default=2, help="processes (default 2: both cores of the dev machine)")
    p.add_argument(
        "--no-progress", action="store_true", help="no progress bar (there is none unless stdout is a terminal)"
    )
    args = p.parse_args(argv)
    with exit_on_user_error():
        out = output_path(args.out, args.force)

    t0 = time.time()
    with exit_on_user_error():
        try:
            lib = generator.generate(
                seat_heights=args.seat_heights,
                poses_per_lane=args.poses_per_lane,
                seed=args.seed,
                workers=args.workers,
                progress=False if args.no_progress else None,
                seat_jitter=args.seat_jitter,
            )
        except ValueError as e:  # arguments the generator cannot use (a seat the robot cannot sit on), found first
            raise UserError(str(e)) from None
        path = generator.save_library(lib, out)
    meta = lib["meta"]
    print(f"wrote {path} ({path.stat().st_size / 1e6:.2f} MB) in {time.time() - t0:.0f} s: {meta['total']} poses")
    print(f"rejections (all lanes): {json.dumps(meta['rejections'])}")
    print(" lane  seat top  poses  attempts  head rise (min-max, mean)   seat load")
    for d in meta["lanes"]:
        print(
            f"  {d['lane']:>3}  {d['seat_top_nominal']:.4f}  {d['count']:>5}  {d['attempts']:>8}  "
            f"{d['head_rise_min']:.3f}-{d['head_rise_max']:.3f} ({d['head_rise_mean']:.3f})       "
            f"{d['seat_load_mean']:.2f}"
        )


if __name__ == "__main__":
    main()
