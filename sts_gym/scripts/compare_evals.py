"""Compare two sit-to-stand evaluations of the same trials, paired trial by trial (sts_gym.eval.compare).

    python sts_gym/scripts/compare_evals.py A/evaluation_mujoco.json B/evaluation_mujoco.json
    python sts_gym/scripts/compare_evals.py run/evaluation/evaluation.json run/evaluation/evaluation_mujoco.json
    python sts_gym/scripts/compare_evals.py A.json B.json --out comparison    # also comparison.json / .md

Both files must come from the same --seed, --lanes, --resets, --steps and --seat-heights (then every trial starts
from the same pose in both); the policies, the checkpoints, the simulators (--backend) and the action bound may
differ. Prints success and falls of each, the trials that stand only with A and only with B with the exact
McNemar p (is the difference more than chance?), how many trials end the same way in both (the sim-to-sim figure
for one policy in two simulators), per-lane success, and the paired change of t_stand over the trials both stand in.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from sts_gym.eval.compare import Comparison, NotComparable, compare, load_evaluation


def main(argv: list[str] | None = None) -> Comparison:
    p = argparse.ArgumentParser(prog="compare_evals.py", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("a", type=Path, help="evaluation*.json of A")
    p.add_argument("b", type=Path, help="evaluation*.json of B")
    p.add_argument("--out", type=Path, default=None, help="also write <out>.json and <out>.md")
    args = p.parse_args(argv)
    try:
        result = compare(load_evaluation(args.a), load_evaluation(args.b))
    except NotComparable as e:
        p.error(str(e))
    text = result.markdown()
    print(text, end="")
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.with_suffix(".json").write_text(json.dumps(result.to_json(), indent=1) + "\n")
        args.out.with_suffix(".md").write_text(text)
        print(f"wrote {args.out.with_suffix('.json')} and {args.out.with_suffix('.md')}")
    return result


if __name__ == "__main__":
    main()
