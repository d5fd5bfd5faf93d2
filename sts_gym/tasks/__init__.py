"""The tasks, one folder each: `import sts_gym.tasks` makes every task below available to the task registry.

Each task folder's `__init__.py` registers its tasks (env class, env config, train config) and what the scripts
ask of a task: its play.py flags and its evaluation protocol. A new task is a new folder and one import here.
"""

# isort: off
# In this order: evaluate.py runs the first registered protocol that applies to a task (the sit-to-stand
# protocol before the push sweep, for a task that would take both).
# g1_sts registers g1_sts, g1_sts_unitree, the sit-to-stand protocol and --lane; g1_stand registers g1_stand, the
# push sweep and --push_force.
import sts_gym.tasks.g1_sts
import sts_gym.tasks.g1_stand  # noqa: F401
# isort: on
