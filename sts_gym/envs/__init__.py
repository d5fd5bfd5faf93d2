"""The env layer: `base/` (the rsl-rl `VecEnv` and `Humanoid`, which name no robot and no task) and `mdp/` (the
humanoid pieces the tasks share). The tasks themselves live in `sts_gym/tasks/`; `import sts_gym.tasks` registers
them."""
