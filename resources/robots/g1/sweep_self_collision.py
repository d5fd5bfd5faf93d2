"""Which of our G1's body pairs touch, with the model's <exclude>s left out: the sweep behind its excludes.

    python resources/robots/g1/sweep_self_collision.py [--configurations 2000] [--released PATH/g1_smooth.xml]

Over the pose library's seated and standing references and random joint configurations (every joint uniform over
its range, sts_gym.robots.self_collision), prints for each body pair whose collision shapes touch: the share of the
configurations of each set in which they do and their deepest overlap (mm). With --released (the paper's public
model, g1_smooth.xml next to its STL files; not part of this repository), also the share of those configurations
in which the released model's meshes of the same two links touch too, its hands (drawn, not colliding, there)
included: a pair that overlaps in most configurations where the meshes never touch is an exclude candidate
(generate_mjcf.py's SELF_COLLISION_EXCLUDES, each with why). Reads only; writes nothing.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import mujoco
import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[2]))

from sts_gym.robots.self_collision import (  # noqa: E402
    compile_without_excludes,
    random_joint_configurations,
    robot_contacts,
)
from sts_gym.tasks.g1_sts.poses.library import default_library_path, read_library_file  # noqa: E402


def released_model_with_hands(path: Path) -> mujoco.MjModel:
    """The released model with its drawn hand meshes colliding like its other links."""
    spec = mujoco.MjSpec.from_file(str(path))
    for geom in spec.geoms:
        if geom.meshname.endswith("rubber_hand"):
            geom.contype, geom.conaffinity = 1, 1
    return spec.compile()


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scene", type=Path, default=HERE / "scene_sts.xml")
    p.add_argument("--configurations", type=int, default=2000, help="random configurations, and references per set")
    p.add_argument("--released", type=Path, default=None, help="the paper's g1_smooth.xml, to compare with")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)

    ours = compile_without_excludes(args.scene)
    excluded = {tuple(sorted((e.bodyname1, e.bodyname2))) for e in mujoco.MjSpec.from_file(str(args.scene)).excludes}
    arrays, _ = read_library_file(default_library_path())
    rng = np.random.default_rng(args.seed)
    n = args.configurations
    picks = rng.choice(len(arrays["seated_qpos"]), min(n, len(arrays["seated_qpos"])), replace=False)
    sets = {
        "seated": arrays["seated_qpos"][picks].astype(np.float64),
        "standing": arrays["standing_qpos"][picks].astype(np.float64),
        "random": random_joint_configurations(ours, n, rng),
    }
    released = released_model_with_hands(args.released) if args.released else None
    d_ours = mujoco.MjData(ours)
    d_released = mujoco.MjData(released) if released is not None else None
    for label, rows in sets.items():
        touching: dict[tuple[str, str], int] = {}
        deepest: dict[tuple[str, str], float] = {}
        meshes_too: dict[tuple[str, str], int] = {}
        for q in rows:
            contacts = robot_contacts(ours, d_ours, q)
            pairs = {(b1, b2) for b1, b2, _ in contacts}
            for b1, b2, dist in contacts:
                deepest[b1, b2] = min(deepest.get((b1, b2), 0.0), dist)
            real = (
                {(b1, b2) for b1, b2, _ in robot_contacts(released, d_released, q)} if released is not None else set()
            )
            for pair in pairs:
                touching[pair] = touching.get(pair, 0) + 1
                meshes_too[pair] = meshes_too.get(pair, 0) + (pair in real)
        print(
            f"{label}: {len(rows)} configurations; body pairs whose shapes touch (share, deepest overlap"
            f"{', share of those where the released meshes touch too' if released is not None else ''})"
        )
        for pair in sorted(touching, key=lambda k: (-touching[k], k)):
            line = f"  {pair[0]:26s} {pair[1]:26s} {touching[pair] / len(rows):6.3f} {-deepest[pair] * 1e3:6.1f} mm"
            if released is not None:
                line += f"  meshes too {meshes_too[pair] / touching[pair]:5.2f}"
            print(line + ("  (excluded)" if pair in excluded else ""))


if __name__ == "__main__":
    main()
