"""g1_sts's evaluation protocol (the paper's): seated starts from the pose library, timed trials and their
failure causes (`trials`), the evaluator (`evaluator`), its result file and report (`result`), the paired
comparison of two evaluations (`compare`), the figures (`figures`) and the reproducibility record
(`reproducibility`)."""
