"""g1_sts's own command-line tools: the ablation table, the paired comparison of two evaluations, the pose
library generator, the reproducibility record and the ablation record (each run as
`python sts_gym/tasks/g1_sts/scripts/<tool>.py`)."""
