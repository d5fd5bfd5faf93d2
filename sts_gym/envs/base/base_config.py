"""legged_gym-style nested configuration classes."""

from __future__ import annotations

import copy
import dataclasses
import inspect
from typing import Any

from sts_gym.utils.configs import class_to_dict


class BaseConfig:
    """Config whose nested classes become nested instances on construction.

    Write configs as plain classes with nested classes::

        class MyCfg(BaseConfig):
            seed = 1
            class env:
                num_envs = 4096

        class MyDerivedCfg(MyCfg):
            class env(MyCfg.env):      # inherit the parent's fields, override some
                num_envs = 512

    ``MyDerivedCfg().env.num_envs == 512``. Instances own their data: mutable class
    attributes (lists, dicts, sets, dataclass instances such as ``RewardTerm``) are
    deep-copied, so mutating one instance never leaks into the class defaults or into other
    instances.

    Every class-valued attribute is treated as a nested config and instantiated, so refer
    to other classes (runners, env classes) by import string, not by the class object.
    """

    def __init__(self) -> None:
        self.init_member_classes(self)

    @staticmethod
    def init_member_classes(obj: Any) -> None:
        """Recursively replace class attributes of ``obj`` by instances of them."""
        for key in dir(obj):
            if key.startswith("__"):  # __class__ etc.
                continue
            value = getattr(obj, key)
            if inspect.isclass(value):
                instance = value()
                setattr(obj, key, instance)
                BaseConfig.init_member_classes(instance)
            elif isinstance(value, (list, dict, set)) or dataclasses.is_dataclass(value):
                setattr(obj, key, copy.deepcopy(value))

    def to_dict(self) -> dict[str, Any]:
        """Return the config as nested plain dicts (see ``class_to_dict``)."""
        return class_to_dict(self)
