"""Compare two sit-to-stand evaluations of the same trials, paired trial by trial
(sts_gym.tasks.g1_sts.eval.compare).

    python sts_gym/tasks/g1_sts/scripts/compare_evals.py A/evaluation_mujoco.json B/evaluation_mujoco.json
    python sts_gym/tasks/g1_sts/scripts/compare_evals.py run/evaluation/evaluation.json \\
        run/evaluation/evaluation_mujoco.json
    python sts_gym/tasks/g1_sts/scripts/compare_evals.py A.json B.json --out comparison    # also comparison.json / .md

Both files must come from the same --seed, --lanes, --resets, --steps and --seat-heights (then every trial starts
from the same pose in both); the policies, the checkpoints, the simulators (--backend) and the action bound may
differ. Prints success and falls of each, the trials that stand only with A and only with B with the exact
McNemar p (is the difference more than chance?), how many trials end the same way in both (the sim-to-sim figure
for one policy in two simulators), per-lane success, and the paired change of t_stand over the trials both stand in.
Where both files carry the per-trial failure causes (evaluate.py writes them), the trials that stand with only one
are sorted by why they fail with the other (fell before or after the gate, never reached it, unbalanced at the end).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from sts_gym.eval.output import write_report
from sts_gym.tasks.g1_sts.eval.compare import Comparison, NotComparable, compare, load_evaluation


def report_stem(out: Path) -> str:
    """The file name stem `--out` names: the whole name (a stem may hold dots: `beta_0.7_vs_0.6`), less a `.json`
    or `.md` given by habit."""
    return out.stem if out.suffix in (".json", ".md") else out.name


def main(argv: list[str] | None = None) -> Comparison:
    p = argparse.ArgumentParser(
        prog="compare_evals.py", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("a", type=Path, help="evaluation*.json of A")
    p.add_argument("b", type=Path, help="evaluation*.json of B")
    p.add_argument(
        "--out", type=Path, default=None, help="also write <out>.json and <out>.md (a .json or .md ending is dropped)"
    )
    args = p.parse_args(argv)
    try:
        result = compare(load_evaluation(args.a), load_evaluation(args.b))
    except NotComparable as e:
        p.error(str(e))
    text = result.markdown()
    print(text)
    if args.out is not None:
        js, md = write_report(result.to_json(), text, args.out.parent, report_stem(args.out))
        print(f"wrote {js} and {md}")
    return result


if __name__ == "__main__":
    main()
