"""The tasks, one folder each: `import sts_gym.tasks` makes every task below available to the task registry.

Each task folder's `__init__.py` registers its tasks (env class, env config, train config) and what the scripts
ask of a task: its play flags and its evaluation protocol. A new task is a new folder and one import here.
"""

from sts_gym.tasks import g1_stand, g1_sts  # noqa: F401  (each registers its tasks on import)
