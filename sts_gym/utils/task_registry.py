"""legged_gym-style task registry: named (env class, env config, train config) triples.

Kept light: importing this module pulls in neither MuJoCo/Warp nor rsl-rl; rsl-rl is
imported when a runner is built.
"""

from __future__ import annotations

import argparse
import copy
import importlib
import inspect
import json
import os
import shutil
from collections.abc import Mapping
from datetime import datetime
from typing import Any

from sts_gym.utils.checkpoints import atomic_write
from sts_gym.utils.cli import get_args
from sts_gym.utils.configs import class_to_dict, json_default, train_cfg_to_rsl_rl
from sts_gym.utils.devices import CPU_DEFAULT_NUM_ENVS
from sts_gym.utils.distributed import DistInfo, configure_distributed, dist_info_from_env
from sts_gym.utils.errors import UserError
from sts_gym.utils.overrides import apply_overrides, parse_override, update_cfg_from_args
from sts_gym.utils.run_folders import DEFAULT_LOG_ROOT, RUN_TIMESTAMP_FORMAT, STS_GYM_ROOT_DIR, get_load_path
from sts_gym.utils.seeding import set_seed

DEFAULT_RUNNER = "rsl_rl.runners:OnPolicyRunner"


def resolve_runner_class(spec: str | type | None) -> type:
    """Resolve a runner class from ``"pkg.module:Class"``, ``"pkg.module.Class"``, a bare
    rsl-rl runner name (``"OnPolicyRunner"``), a class, or ``None`` (rsl-rl's OnPolicyRunner)."""
    if inspect.isclass(spec):
        return spec
    if spec is None or spec == "":
        spec = DEFAULT_RUNNER
    if not isinstance(spec, str):
        raise TypeError(f"runner_class_name must be a string like 'pkg.module:Class', got {spec!r}.")
    if ":" in spec:
        module_name, attr_path = spec.split(":", 1)
    elif "." in spec:
        module_name, attr_path = spec.rsplit(".", 1)
    else:
        module_name, attr_path = "rsl_rl.runners", spec
    try:
        obj: Any = importlib.import_module(module_name)
    except ImportError as e:
        raise ImportError(f"Cannot import module {module_name!r} for runner_class_name={spec!r}: {e}") from e
    for attr in attr_path.split("."):
        if not hasattr(obj, attr):
            raise ValueError(
                f"runner_class_name={spec!r}: {module_name!r} has no attribute {attr_path!r}. "
                "Use 'pkg.module:ClassName'."
            )
        obj = getattr(obj, attr)
    if not inspect.isclass(obj):
        raise TypeError(f"runner_class_name={spec!r} resolved to {obj!r}, which is not a class.")
    return obj


def make_log_dir(log_root: str, experiment_name: str, run_name: str = "", now: datetime | None = None) -> str:
    """Create and return ``<log_root>/<experiment_name>/<YYYY-mm-dd_HH-MM-SS>[_<run_name>]``.

    The folder is claimed atomically: if it already exists (another run started in the same second),
    ``_1``, ``_2``, ... is appended, so two runs never share a folder.
    """
    if not experiment_name:
        raise ValueError("train_cfg.runner.experiment_name is empty; set it or pass --experiment_name.")
    stamp = (now or datetime.now()).strftime(RUN_TIMESTAMP_FORMAT)
    name = f"{stamp}_{run_name}" if run_name else stamp
    base = os.path.join(os.path.abspath(os.path.expanduser(log_root)), experiment_name, name)
    path, i = base, 1
    while True:
        try:
            os.makedirs(path, exist_ok=False)  # fails if the folder exists, even if another process just made it
            return path
        except FileExistsError:
            path, i = f"{base}_{i}", i + 1


def _plain(config: Any) -> Any:
    if isinstance(config, argparse.Namespace):
        return vars(config)
    return class_to_dict(config)


def write_run_configs(log_dir: str | None, configs: Mapping[str, Any], info: DistInfo | None = None) -> list[str]:
    """Write each config as ``<log_dir>/<name>.json``; only on the main process (rank 0).

    Values may be config classes/instances, dicts or ``argparse.Namespace``.
    Returns the written paths (empty on other ranks or when ``log_dir`` is ``None``).
    """
    info = dist_info_from_env() if info is None else info
    if log_dir is None or not info.is_main:
        return []
    os.makedirs(log_dir, exist_ok=True)
    paths = []
    for name, config in configs.items():
        path = os.path.join(log_dir, f"{name}.json")
        with atomic_write(path, text=True) as f:
            json.dump(_plain(config), f, indent=2, sort_keys=True, default=json_default)
        paths.append(path)
    return paths


def _instantiate(cfg: Any) -> Any:
    return cfg() if inspect.isclass(cfg) else cfg


def _use_cpu_training_backend(env_cfg: Any, overrides: list[str]) -> None:
    """Switch ``env_cfg.sim.backend`` to ``sim.train_backend_cpu`` (if set) unless an override named the backend."""
    wanted = getattr(env_cfg.sim, "train_backend_cpu", None)
    if not wanted or wanted == env_cfg.sim.backend:
        return
    if any(parse_override(o)[0] == ["sim", "backend"] for o in overrides):
        return
    print(
        f"[sts_gym] CPU device: training in sim.backend {wanted!r} (sim.train_backend_cpu) instead of "
        f"{env_cfg.sim.backend!r}, several times faster on CPU threads; --set sim.backend='{env_cfg.sim.backend}' "
        "keeps it."
    )
    env_cfg.sim.backend = wanted


class UnknownTaskError(UserError, ValueError):
    """A task name that no registered task has."""


class TaskRegistry:
    """Maps task names to an env class and its default env/train configs."""

    def __init__(self) -> None:
        self.task_classes: dict[str, type] = {}
        self.env_cfgs: dict[str, Any] = {}
        self.train_cfgs: dict[str, Any] = {}
        # What the scripts ask of a task, registered from the task's folder: evaluate.py's protocols
        # (sts_gym.eval.protocol.EvaluationProtocol, in registration order) and play.py's flags
        # (sts_gym.utils.play_flags.PlayFlag, by argparse dest).
        self.evaluations: list[Any] = []
        self.play_flags: dict[str, Any] = {}

    @property
    def task_names(self) -> list[str]:
        return sorted(self.task_classes)

    def register(self, name: str, task_class: type, env_cfg: Any, train_cfg: Any, overwrite: bool = False) -> None:
        """Register a task; configs may be instances or config classes (instantiated here)."""
        if name in self.task_classes and not overwrite and self.task_classes[name] is not task_class:
            raise ValueError(
                f"Task {name!r} is already registered with {self.task_classes[name].__qualname__}; "
                "pick another name or pass overwrite=True."
            )
        self.task_classes[name] = task_class
        self.env_cfgs[name] = _instantiate(env_cfg)
        self.train_cfgs[name] = _instantiate(train_cfg)

    def register_evaluation(self, protocol: Any) -> None:
        """Register an evaluation protocol (an `EvaluationProtocol`); it applies to every task whose env takes its
        options, and evaluate.py runs the first one registered that applies."""
        if protocol not in self.evaluations:
            self.evaluations.append(protocol)

    def evaluation_for(self, name: str) -> Any | None:
        """The first registered evaluation protocol that applies to task `name`, or None."""
        task_class = self.get_task_class(name)
        return next((p for p in self.evaluations if p.applies_to(task_class)), None)

    def register_play_flag(self, flag: Any) -> None:
        """Register a play.py flag (a `PlayFlag`); two different flags of one name are an error."""
        known = self.play_flags.get(flag.dest)
        if known is not None and known != flag:
            raise ValueError(f"play.py flag --{flag.dest} is already registered (for option {known.option!r})")
        self.play_flags[flag.dest] = flag

    def _check(self, name: str) -> None:
        if name not in self.task_classes:
            raise UnknownTaskError(
                f"unknown --task {name!r}; registered tasks: {', '.join(self.task_names) or 'none'} (a task of your "
                "own is registered when the module that registers it is imported, e.g. `import sts_gym.tasks`)"
            )

    def get_task_class(self, name: str) -> type:
        self._check(name)
        return self.task_classes[name]

    def get_cfgs(self, name: str) -> tuple[Any, Any]:
        """Deep copies of the task's default ``(env_cfg, train_cfg)``; ``env_cfg.seed = train_cfg.seed``."""
        self._check(name)
        env_cfg = copy.deepcopy(self.env_cfgs[name])
        train_cfg = copy.deepcopy(self.train_cfgs[name])
        if hasattr(train_cfg, "seed"):
            env_cfg.seed = train_cfg.seed
        return env_cfg, train_cfg

    def make_env(
        self,
        name: str,
        args: argparse.Namespace | None = None,
        env_cfg: Any | None = None,
        training: bool = False,
    ) -> tuple[Any, Any]:
        """Create the task's env; returns ``(env, env_cfg)``.

        ``env_cfg`` defaults to a copy of the registered one; command-line overrides from
        ``args`` (default: ``get_args([])``) are applied. Device and seed come from
        ``configure_distributed`` (per-rank under torchrun); the seed actually used is
        stored in ``env_cfg.seed``. On CPU, ``env.num_envs`` is capped to
        ``env_cfg.env.num_envs_cpu`` (default ``CPU_DEFAULT_NUM_ENVS``) unless ``--num_envs`` was given, and an env
        for ``training`` uses ``env_cfg.sim.train_backend_cpu`` unless ``--set sim.backend=...`` was given.
        """
        self._check(name)
        args = get_args([]) if args is None else args
        if env_cfg is None:
            env_cfg, _ = self.get_cfgs(name)
        # The train config's --set values are applied with the runner, after the env is built: checked now.
        apply_overrides(None, copy.deepcopy(self.train_cfgs[name]), getattr(args, "overrides", None) or [])
        update_cfg_from_args(env_cfg, None, args)

        device, seed = configure_distributed(args, base_seed=getattr(env_cfg, "seed", None))
        cpu_envs = getattr(env_cfg.env, "num_envs_cpu", CPU_DEFAULT_NUM_ENVS)
        if device == "cpu" and getattr(args, "num_envs", None) is None and env_cfg.env.num_envs > cpu_envs:
            print(
                f"[sts_gym] CPU device: env.num_envs {env_cfg.env.num_envs} -> {cpu_envs} (env.num_envs_cpu); "
                "pass --num_envs to override."
            )
            env_cfg.env.num_envs = cpu_envs
        if training and device == "cpu":
            _use_cpu_training_backend(env_cfg, getattr(args, "overrides", None) or [])
        env_cfg.seed = seed if seed is not None else -1
        env = self.build_env(name, env_cfg, device, headless=bool(getattr(args, "headless", False)))
        return env, env_cfg

    def build_env(self, name: str, env_cfg: Any, device: str, headless: bool = True) -> Any:
        """The task's env from a finished ``env_cfg`` on ``device`` (a concrete ``"cpu"`` / ``"cuda:N"``), with no
        command line: no overrides, no CPU cap of ``num_envs``, no torchrun checks (``make_env`` does those first).

        Seeds python, numpy and torch with ``env_cfg.seed`` (``-1``: a random seed, written back to it).
        """
        task_class = self.get_task_class(name)
        env_cfg.seed = set_seed(env_cfg.seed)
        return task_class(cfg=env_cfg, device=device, headless=headless)

    def make_alg_runner(
        self,
        env: Any,
        name: str | None = None,
        args: argparse.Namespace | None = None,
        train_cfg: Any | None = None,
        log_root: str | None = "default",
    ) -> tuple[Any, Any]:
        """Create the training runner for ``env``; returns ``(runner, train_cfg)``.

        ``train_cfg`` defaults to a copy of task ``name``'s. ``log_root``: ``"default"`` =
        ``args.logdir`` (``<repo>/logs``), ``None`` = no logging. The run folder is
        ``<log_root>/<experiment_name>/<timestamp>_<run_name>``; rank 0 writes
        ``env_cfg.json``, ``train_cfg.json``, ``rsl_rl_cfg.json`` and ``args.json`` there.
        The runner class is ``train_cfg.runner_class_name`` (default rsl-rl's
        ``OnPolicyRunner``). With ``train_cfg.runner.resume``, the checkpoint from
        ``get_load_path(<log_root>/<experiment_name>, load_run, checkpoint)`` is loaded; if that (or anything
        else) fails, the new run folder is removed again.
        """
        args = get_args([]) if args is None else args
        if train_cfg is None:
            if name is None:
                raise ValueError("make_alg_runner needs either a task name or a train_cfg.")
            _, train_cfg = self.get_cfgs(name)
        elif name is not None:
            print(f"[sts_gym] train_cfg given: ignoring the registered train config of {name!r}.")
        update_cfg_from_args(None, train_cfg, args)

        info = dist_info_from_env()
        device, seed = configure_distributed(args, info, base_seed=getattr(train_cfg, "seed", None))
        if not _take_env_seed(env, train_cfg) and seed is not None:
            train_cfg.seed = seed

        default_root = getattr(args, "logdir", None) or DEFAULT_LOG_ROOT
        if log_root == "default":
            log_root = default_root
        runner_cfg = train_cfg.runner

        # Resolve the checkpoint before creating this run's folder, which would be the latest run.
        resume_path = None
        if getattr(runner_cfg, "resume", False):
            experiment_dir = os.path.join(log_root or default_root, runner_cfg.experiment_name)
            resume_path = get_load_path(
                experiment_dir,
                load_run=getattr(runner_cfg, "load_run", -1),
                checkpoint=getattr(runner_cfg, "checkpoint", -1),
            )

        log_dir = None
        if log_root is not None and info.is_main:
            log_dir = make_log_dir(log_root, runner_cfg.experiment_name, getattr(runner_cfg, "run_name", "") or "")
        try:
            runner = _new_runner(env, train_cfg, log_dir, device)
            if hasattr(runner, "add_git_repo_to_log"):
                runner.add_git_repo_to_log(STS_GYM_ROOT_DIR)
            write_run_configs(
                log_dir,
                {"env_cfg": getattr(env, "cfg", {}), "train_cfg": train_cfg, "rsl_rl_cfg": runner.cfg, "args": args},
                info,
            )
            if resume_path is not None:
                print(f"[sts_gym] Loading model from: {resume_path}")
                runner.load(resume_path, map_location=device)
        except BaseException:
            if log_dir is not None:  # a run that could not start leaves no folder to be taken for the latest run
                shutil.rmtree(log_dir, ignore_errors=True)
            raise
        return runner, train_cfg

    def build_runner(self, env: Any, train_cfg: Any, device: str | None = None) -> Any:
        """A runner for ``env`` to load a checkpoint into and act with (evaluation, playback), with no command
        line: no run folder, no config files, no resume; ``train_cfg.seed`` becomes the env's seed.

        ``device`` defaults to ``env.device``; the class is ``train_cfg.runner_class_name``, as in ``make_alg_runner``.
        """
        _take_env_seed(env, train_cfg)
        return _new_runner(env, train_cfg, None, str(env.device) if device is None else device)


def _take_env_seed(env: Any, train_cfg: Any) -> bool:
    """``train_cfg.seed = env.cfg.seed`` (the seed the env was built with, already per rank) when that is a resolved
    seed (>= 0); returns whether it was."""
    env_seed = getattr(getattr(env, "cfg", None), "seed", None)
    if isinstance(env_seed, int) and env_seed >= 0:
        train_cfg.seed = env_seed
        return True
    return False


def _new_runner(env: Any, train_cfg: Any, log_dir: str | None, device: str) -> Any:
    """An instance of ``train_cfg.runner_class_name`` over ``env`` with the rsl-rl form of ``train_cfg``."""
    from sts_gym.utils.distributions import bind_action_clip  # imports rsl-rl

    runner_class = resolve_runner_class(getattr(train_cfg, "runner_class_name", None))
    rsl_rl_cfg = train_cfg_to_rsl_rl(train_cfg)
    clip = getattr(getattr(getattr(env, "cfg", None), "control", None), "clip_actions", None)
    if clip is not None:
        bind_action_clip(rsl_rl_cfg, clip)
    return runner_class(env, rsl_rl_cfg, log_dir=log_dir, device=device)


task_registry = TaskRegistry()
"""The global registry that ``sts_gym.envs`` registers tasks into."""
