"""What every evaluation protocol shares, whatever the task: the rollout of a checkpoint (`rollout`), the
protocol a task registers for evaluate.py (`protocol`) and the files an evaluation writes (`output`). The protocols
themselves live in their tasks' folders (sts_gym/tasks/<task>/)."""
