"""Plot the curriculum (assist force, action bound, share of envs at the final level) against env steps, beside the
paper's own training curves.

    python sts_gym/scripts/plot_curriculum.py \\
        --curves release=resources/policies/g1_sts/from_scratch/2026-12-24_14-18-34_ax03_s3_curves.csv \\
        --curves global_gate=<side_by_side run>/global_gate_curves.csv --out curriculum.png

Each CSV is a run's per-iteration curves (side_by_side.py writes them; sts_gym.utils.curves.write_curves_csv makes
one from any run folder). The paper's curves are the two runs read off its public TensorBoard files (SB3 PPO on
CPU): F_max stays at 200 N until the first gate pass, then reaches 0 N; beta_max reaches 0.6 a little later.
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

# g1_29dof_figures.json, paper_protocol_figures.released_training_curves (millions of env steps, two runs).
PAPER_FIRST_PASS_M = (18.5, 12.9)
PAPER_F_ZERO_M = (36.5, 31.6)
PAPER_BETA_FLOOR_M = (41.1, 35.0)
PAPER_F_INIT, PAPER_BETA_INIT, PAPER_BETA_MIN = 200.0, 1.0, 0.6


FINAL_STEPS_TAG = "Curriculum/final_condition_env_steps"


def has_column(path: Path, tag: str) -> bool:
    with open(path, newline="") as f:
        return tag in (csv.DictReader(f).fieldnames or [])


def read_curve(path: Path, tag: str) -> tuple[list[int], list[float]]:
    with open(path, newline="") as f:
        rows = [r for r in csv.DictReader(f) if r.get(tag)]
    if not rows:
        raise ValueError(f"{path} has no {tag!r} column (or it is empty)")
    return [int(r["iteration"]) for r in rows], [float(r[tag]) for r in rows]


def paper_f_max(run: int) -> tuple[list[float], list[float]]:
    return [0.0, PAPER_FIRST_PASS_M[run], PAPER_F_ZERO_M[run]], [PAPER_F_INIT, PAPER_F_INIT, 0.0]


def paper_beta(run: int) -> tuple[list[float], list[float]]:
    return [0.0, PAPER_FIRST_PASS_M[run], PAPER_BETA_FLOOR_M[run]], [PAPER_BETA_INIT, PAPER_BETA_INIT, PAPER_BETA_MIN]


def main(argv: list[str] | None = None) -> Path:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--curves", action="append", required=True, metavar="NAME=CSV", help="a run's curves (repeatable)")
    p.add_argument(
        "--env_steps_per_iteration",
        type=int,
        default=24 * 4096,
        help="num_steps_per_env x num_envs of the runs (default 24 x 4096)",
    )
    p.add_argument("--out", default="curriculum.png")
    args = p.parse_args(argv)
    runs = []
    for spec in args.curves:
        name, sep, path = spec.partition("=")
        if not sep or not Path(path).is_file():
            p.error(f"--curves {spec!r}: expected NAME=CSV with an existing file")
        runs.append((name, Path(path)))

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [
        ("Curriculum/f_max", "assist F_max (N, mean over envs)", 1.0),
        ("Curriculum/beta_max", "action bound beta_max (mean over envs)", 1.0),
        ("Curriculum/top_level_fraction", "envs at the final level (F = 0, beta = 0.6)", 1.0),
    ]
    if any(has_column(path, FINAL_STEPS_TAG) for _, path in runs):  # runs that log it (since the probes came)
        panels.append((FINAL_STEPS_TAG, "env steps at the final condition (millions, cumulative)", 1e-6))
    fig, axes = plt.subplots(1, len(panels), figsize=(5 * len(panels), 4))
    scale = args.env_steps_per_iteration / 1e6
    for run in (0, 1):
        label = "paper (SB3, CPU)" if run == 0 else None
        axes[0].plot(*paper_f_max(run), color="0.6", ls="--", label=label)
        axes[1].plot(*paper_beta(run), color="0.6", ls="--", label=label)
    for name, path in runs:
        for ax, (tag, _, factor) in zip(axes, panels):
            if not has_column(path, tag):
                continue
            it, v = read_curve(path, tag)
            ax.plot([i * scale for i in it], [x * factor for x in v], label=name)
    for ax, (_, title, _) in zip(axes, panels):
        ax.set_title(title)
        ax.set_xlabel("env steps (millions)")
        ax.grid(alpha=0.3)
        ax.legend()
    fig.tight_layout()
    out = Path(args.out)
    fig.savefig(out, dpi=110)
    print(f"[plot_curriculum] wrote {out}")
    return out


if __name__ == "__main__":
    main()
