"""sts_gym: legged_gym-style humanoid whole-body skills on MuJoCo Warp + rsl-rl.

`import sts_gym.tasks` registers the tasks (kept out of this file so that light tools, e.g. the task registry or
the metrics, do not pull in the simulator).
"""

from pathlib import Path

__version__ = "0.1.0"  # the one place it is set: setup.py reads it; CHANGELOG.md has a section for each release

STS_GYM_ROOT = str(Path(__file__).resolve().parents[1])
STS_GYM_ENVS_DIR = str(Path(__file__).resolve().parent / "envs")
