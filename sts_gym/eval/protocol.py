"""What evaluate.py asks of a task: its evaluation protocol, which the task's folder registers
(`task_registry.register_evaluation`), so that the script names no task and a new protocol touches only its
task's folder.

A protocol applies to every registered task whose env takes its `set_evaluation_mode` options (G1Sts's `lanes`
and `poses`: the sit-to-stand protocol, also for a variation of g1_sts; G1Stand's `push_force`: the push sweep);
evaluate.py runs the first one registered that applies.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class EvaluationProtocol:
    """A task's evaluation as evaluate.py runs it."""

    name: str  # as the messages name it: "sit-to-stand protocol"
    needs: str  # what a task must have for it, as the messages say it: "chair lanes"
    options: frozenset[str]  # the `set_evaluation_mode` options a task's env must take for it to apply
    flags: Mapping[str, str]  # argparse dest -> spelling of the flags only this protocol takes
    add_args: Callable[[argparse.ArgumentParser], None]  # adds those flags to evaluate.py's parser
    run: Callable[[argparse.Namespace, Any, int], dict]  # (args, train_cfg, seed) -> the JSON written + "files"
    # parser.error for values of its flags it cannot use, when the arguments are parsed (None: it checks them
    # when it runs).
    check_args: Callable[[argparse.ArgumentParser, argparse.Namespace], None] | None = None

    def applies_to(self, task_class: type) -> bool:
        return self.options <= set(getattr(task_class, "evaluation_options", ()))
