"""The robot a checkpoint was trained on, against the one a rollout of it is about to use.

`train.py` saves the env config beside every checkpoint (env_cfg.json). The evaluator and play.py build their env
from the task's config and `--set`, so a policy trained with other physics (other foot contacts, gains, joint
friction, time step) would silently be rolled out on the wrong robot: they warn, and say which `--set` matches.
Only fields present in both configs are compared, so a run saved by an older version (without a newer field)
raises no alarm for it. A task's `trained_equivalents` names saved values that roll out as its config does (each
entry: the saved values, all of which must be there, and why they are the same physics): such a difference is
reported as a note, with its reason, and not as another robot.
"""

from __future__ import annotations

import ast
import json
import shlex
import sys
from pathlib import Path
from typing import Any

from sts_gym.utils.actuation import action_scales
from sts_gym.utils.configs import class_to_dict, json_default

SAVED_ENV_CFG = "env_cfg.json"
# The robot and its physics. The rest (rewards, curriculum, episode length, observation noise) is the evaluation
# protocol's to set, or does not change what an action does.
COMPARED = {"asset": None, "control": None, "sim": ("dt", "substeps")}


def saved_env_cfg(checkpoint: Path) -> dict | None:
    """The env config saved beside `checkpoint`, or None if there is none (or it cannot be read, with a warning)."""
    path = Path(checkpoint).parent / SAVED_ENV_CFG
    if not path.is_file():
        return None
    try:
        saved = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        print(
            f"[warning] {path} cannot be read ({e}): not checking the rollout's robot against the training's",
            file=sys.stderr,
        )
        return None
    return saved if isinstance(saved, dict) else None


def _leaves(node: Any, prefix: str) -> dict[str, Any]:
    if isinstance(node, dict):
        out: dict[str, Any] = {}
        for k, v in node.items():
            out.update(_leaves(v, f"{prefix}.{k}"))
        return out
    return {prefix: node}


def _plain(env_cfg: Any) -> dict:
    return json.loads(json.dumps(class_to_dict(env_cfg), default=json_default))


def _effective(cfg: dict) -> dict:
    """`cfg` with control.action_scale_by_joint folded into control.action_scale: the same scales compare equal
    whichever way they were given (a run saved before the field existed has none)."""
    control = dict(cfg.get("control", {}))
    by_joint = control.pop("action_scale_by_joint", None) or {}
    names = cfg.get("asset", {}).get("joint_names")
    if "action_scale" in control and names:
        try:
            control["action_scale"] = action_scales(control["action_scale"], by_joint, names)
        except ValueError:  # not foldable: compare the fields as they are
            control["action_scale_by_joint"] = by_joint
    return {**cfg, "control": control}


def _equivalence_notes(saved: dict, env_cfg: Any) -> dict[str, str]:
    """{key: why} for each field of the task's `trained_equivalents` entries whose saved values `saved` holds, every
    one of them."""
    saved_leaves = {key.removeprefix("."): value for key, value in _leaves(saved, "").items()}
    notes: dict[str, str] = {}
    for entry in getattr(env_cfg, "trained_equivalents", None) or []:
        trained = entry["trained"]
        if all(key in saved_leaves and saved_leaves[key] == value for key, value in trained.items()):
            notes.update(dict.fromkeys(trained, entry["why"]))
    return notes


def trained_config_differences(checkpoint: Path, env_cfg: Any) -> list[dict]:
    """[{"key", "trained", "now"}] for each compared field whose value in the checkpoint's saved env config differs
    from `env_cfg`'s (empty when nothing is saved beside it), with "equivalent": why, where the task's
    `trained_equivalents` says the saved value rolls out as the config's does."""
    saved = saved_env_cfg(checkpoint)
    if saved is None:
        return []
    notes = _equivalence_notes(saved, env_cfg)
    saved, now = _effective(saved), _effective(_plain(env_cfg))
    out = []
    for section, fields in COMPARED.items():
        trained_leaves = _leaves(saved.get(section, {}), section)
        now_leaves = _leaves(now.get(section, {}), section)
        for key in sorted(trained_leaves.keys() & now_leaves.keys()):
            if fields is not None and key.split(".", 1)[1] not in fields:
                continue
            if trained_leaves[key] != now_leaves[key]:
                found = {"key": key, "trained": trained_leaves[key], "now": now_leaves[key]}
                out.append({**found, "equivalent": notes[key]} if key in notes else found)
    return out


def warn_if_trained_differently(checkpoint: Path, env_cfg: Any, tool: str) -> list[dict]:
    """Print a warning listing the differences (and the `--set` flags that match the training), and a note of those
    the task rolls out as trained; returns them all."""
    found = trained_config_differences(checkpoint, env_cfg)
    saved_file = Path(checkpoint).parent / SAVED_ENV_CFG
    equivalent = [d for d in found if "equivalent" in d]
    if equivalent:
        print(
            f"[{tool}] note: {saved_file} names other values than this rollout's that the task rolls out the same "
            f"way:\n" + "\n".join(f"{_difference_line(d)}: {d['equivalent']}" for d in equivalent),
            file=sys.stderr,
        )
    differences = [d for d in found if "equivalent" not in d]
    if differences:
        flags = " ".join(_set_flag(d["key"], d["trained"]) for d in differences)
        if any(d["key"] == "control.action_scale" for d in differences) and env_cfg.control.action_scale_by_joint:
            flags += " " + _set_flag("control.action_scale_by_joint", {})  # the trained scales are the whole list
        print(
            f"[{tool}] WARNING: {saved_file} says this policy was trained on another "
            f"robot than the one it is about to run on:\n"
            + "\n".join(_difference_line(d) for d in differences)
            + f"\n[{tool}] to roll it out as trained, add: {flags}",
            file=sys.stderr,
        )
    return found


def _set_flag(key: str, value: Any) -> str:
    """`--set key=value` as a shell takes it and `--set` reads it back (a string bare unless it reads as another
    literal)."""
    text = repr(value)
    if isinstance(value, str):
        try:
            ast.literal_eval(value)
        except (ValueError, SyntaxError):
            text = value
    return "--set " + shlex.quote(f"{key}={text}")


def _difference_line(d: dict) -> str:
    return f"  {d['key']}: trained with {_short(d['trained'])}, this rollout uses {_short(d['now'])}"


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."
