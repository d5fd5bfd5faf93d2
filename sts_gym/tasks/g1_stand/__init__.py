"""g1_stand: the G1 standing under pelvis pushes (env and config, the push curriculum in `g1_stand`, the push
sweep evaluation in `push_sweep`).

Importing this package registers `g1_stand`, the push sweep (evaluate.py) and the --push_force flag
(play.py).
"""

from sts_gym.tasks.g1_stand.evaluation import PUSH_SWEEP
from sts_gym.tasks.g1_stand.g1_stand import G1Stand
from sts_gym.tasks.g1_stand.g1_stand_config import G1StandCfg, G1StandCfgPPO
from sts_gym.tasks.g1_stand.play_flags import PUSH_FORCE
from sts_gym.utils.task_registry import task_registry

task_registry.register("g1_stand", G1Stand, G1StandCfg(), G1StandCfgPPO())
task_registry.register_evaluation(PUSH_SWEEP)
task_registry.register_play_flag(PUSH_FORCE)
