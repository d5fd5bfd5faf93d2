"""Shared utilities: configs and --set overrides, command line, seeding, devices, run folders, task registry,
quaternion math, multi-GPU setup.

Importing this package does not import MuJoCo, Warp or rsl-rl.
"""

from sts_gym.utils.cli import add_common_args, get_args
from sts_gym.utils.configs import class_to_dict, train_cfg_to_rsl_rl, update_class_from_dict
from sts_gym.utils.devices import CPU_DEFAULT_NUM_ENVS, resolve_device
from sts_gym.utils.distributed import (
    DistInfo,
    configure_distributed,
    dist_info_from_env,
    is_main_process,
    rank_seed,
)
from sts_gym.utils.overrides import update_cfg_from_args
from sts_gym.utils.run_folders import DEFAULT_LOG_ROOT, STS_GYM_ROOT_DIR, get_load_path
from sts_gym.utils.seeding import set_seed
from sts_gym.utils.task_registry import TaskRegistry, task_registry

__all__ = [
    "CPU_DEFAULT_NUM_ENVS",
    "DEFAULT_LOG_ROOT",
    "STS_GYM_ROOT_DIR",
    "DistInfo",
    "TaskRegistry",
    "add_common_args",
    "class_to_dict",
    "configure_distributed",
    "dist_info_from_env",
    "get_args",
    "get_load_path",
    "is_main_process",
    "rank_seed",
    "resolve_device",
    "set_seed",
    "task_registry",
    "train_cfg_to_rsl_rl",
    "update_cfg_from_args",
    "update_class_from_dict",
]
