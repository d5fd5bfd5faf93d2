"""Task registration: `import sts_gym.envs` makes every task below available to the task registry."""

from sts_gym.envs.g1.g1_stand import G1Stand
from sts_gym.envs.g1.g1_stand_config import G1StandCfg, G1StandCfgPPO
from sts_gym.envs.g1.g1_sts import G1Sts
from sts_gym.envs.g1.g1_sts_config import G1StsCfg, G1StsCfgPPO, G1StsUnitreeCfg
from sts_gym.utils.task_registry import task_registry

task_registry.register("g1_sts", G1Sts, G1StsCfg(), G1StsCfgPPO())
task_registry.register("g1_sts_unitree", G1Sts, G1StsUnitreeCfg(), G1StsCfgPPO())
task_registry.register("g1_stand", G1Stand, G1StandCfg(), G1StandCfgPPO())
