"""g1_sts: the paper's sit-to-stand on the G1 (env and config, assist curriculum, the task's figures in
`constants`, the IK pose library in `poses/`, the mirror rules in `symmetry`, the evaluation protocol in `eval/`).

Importing this package registers `g1_sts` and `g1_sts_unitree`, the sit-to-stand protocol (evaluate.py), the
--lane flag (play.py) and the --set checks of the curriculum's fields.
"""

from sts_gym.tasks.g1_sts.curriculum import MODES
from sts_gym.tasks.g1_sts.eval.protocol import SIT_TO_STAND
from sts_gym.tasks.g1_sts.g1_sts import G1Sts
from sts_gym.tasks.g1_sts.g1_sts_config import G1StsCfg, G1StsCfgPPO, G1StsUnitreeCfg
from sts_gym.tasks.g1_sts.play_flags import LANE
from sts_gym.utils.overrides import FieldRule, add_field_rules
from sts_gym.utils.task_registry import task_registry

task_registry.register("g1_sts", G1Sts, G1StsCfg(), G1StsCfgPPO())
task_registry.register("g1_sts_unitree", G1Sts, G1StsUnitreeCfg(), G1StsCfgPPO())
task_registry.register_evaluation(SIT_TO_STAND)
task_registry.register_play_flag(LANE)
# What --set may give the assist curriculum's fields.
add_field_rules(
    {
        "curriculum.mode": FieldRule(lambda v: v in MODES, "one of the curriculum modes (per_env, global)"),
        "curriculum.final_condition_share": FieldRule(lambda v: 0 <= v <= 1, "a share in [0, 1] of the episodes"),
    }
)
