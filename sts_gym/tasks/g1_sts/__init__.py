"""g1_sts: the paper's sit-to-stand on the G1 (env and config, assist curriculum, the task's figures in
`constants`, the IK pose library in `poses/`, the mirror rules in `symmetry`, the evaluation protocol in `eval/`).

Importing this package registers `g1_sts` and `g1_sts_unitree`, the sit-to-stand protocol (evaluate.py)
and the --lane flag (play.py).
"""

from sts_gym.tasks.g1_sts.eval.protocol import SIT_TO_STAND
from sts_gym.tasks.g1_sts.g1_sts import G1Sts
from sts_gym.tasks.g1_sts.g1_sts_config import G1StsCfg, G1StsCfgPPO, G1StsUnitreeCfg
from sts_gym.tasks.g1_sts.play_flags import LANE
from sts_gym.utils.task_registry import task_registry

task_registry.register("g1_sts", G1Sts, G1StsCfg(), G1StsCfgPPO())
task_registry.register("g1_sts_unitree", G1Sts, G1StsUnitreeCfg(), G1StsCfgPPO())
task_registry.register_evaluation(SIT_TO_STAND)
task_registry.register_play_flag(LANE)
