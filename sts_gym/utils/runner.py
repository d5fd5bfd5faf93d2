"""rsl-rl's OnPolicyRunner, with the env's own state (curriculum, reward scaler) inside every checkpoint.

Checkpoints are written atomically (a temporary file renamed into place) and also hold the adaptive learning
rate; a resumed run goes on with the iteration after the saved one; loading a checkpoint that cannot be read,
holds NaN/inf weights or does not fit the task is a one-line ``CheckpointError``. Training stops at the end of
an iteration, saving a checkpoint, on SIGINT/SIGTERM or before ``cfg["max_minutes"]`` runs out.
"""

from __future__ import annotations

import math
import os
import signal
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager

import torch
from rsl_rl.runners import OnPolicyRunner
from torch.utils.tensorboard import SummaryWriter

from sts_gym.utils.checkpoints import NETWORK_KEYS, CheckpointError, atomic_write, read_checkpoint, state_mismatch

ENV_STATE_KEY = "env_state"
LEARNING_RATE_KEY = "learning_rate"
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class TimeBudget:
    """A wall-clock budget for a loop of iterations that take about the same time."""

    def __init__(self, seconds: float, clock: Callable[[], float] = time.monotonic) -> None:
        self.clock = clock
        self._iteration_start = clock()
        self.deadline = self._iteration_start + seconds

    def next_iteration_fits(self) -> bool:
        """Call at the end of every iteration: whether one more, as long as this one, ends within the budget."""
        now = self.clock()
        last_iteration = now - self._iteration_start
        self._iteration_start = now
        return now + last_iteration <= self.deadline


class _StopTraining(Exception):
    """Raised at the end of an iteration to leave rsl-rl's learn loop; the message says why."""


@contextmanager
def _signals_recorded() -> Iterator[list[int]]:
    """Within the block SIGINT/SIGTERM are only recorded, in the list yielded.

    The first one puts the previous handlers back, so a second one acts at once (Ctrl-C twice: abort, no save).
    """
    received: list[int] = []
    if threading.current_thread() is not threading.main_thread():  # only the main thread may set handlers
        yield received
        return
    previous = {sig: signal.getsignal(sig) for sig in STOP_SIGNALS}

    def restore() -> None:
        for sig, handler in previous.items():
            signal.signal(sig, signal.SIG_DFL if handler is None else handler)

    def record(signum: int, _frame: object) -> None:
        received.append(signum)
        restore()

    for sig in STOP_SIGNALS:
        signal.signal(sig, record)
    try:
        yield received
    finally:
        restore()


class StsRunner(OnPolicyRunner):
    stop_signal: int | None = None
    """The signal that stopped the last ``learn()`` early, else ``None``."""

    _last_completed_iteration: int | None = None

    def learn(self, num_learning_iterations: int, init_at_random_ep_len: bool = False) -> None:
        """rsl-rl's loop, stopped early at the end of an iteration by SIGINT/SIGTERM or ``cfg["max_minutes"]``."""
        if self._last_completed_iteration is not None:  # rsl-rl would run the loaded iteration again
            self.current_learning_iteration = self._last_completed_iteration + 1
        max_minutes = self.cfg.get("max_minutes")
        budget = TimeBudget(60.0 * max_minutes) if max_minutes else None
        self.stop_signal = None
        with _signals_recorded() as received:
            log_iteration = self.logger.log

            # rsl-rl's loop has no per-iteration hook; logger.log runs once at the end of every iteration, after
            # current_learning_iteration is set and before the interval save (done below instead on a stop).
            def log_then_check_for_stop(**kwargs) -> None:
                log_iteration(**kwargs)
                self._last_completed_iteration = kwargs["it"]
                if kwargs["it"] + 1 < kwargs["total_it"]:
                    reason = self._stop_reason(received, budget)
                    if reason is not None:
                        raise _StopTraining(reason)

            self.logger.log = log_then_check_for_stop
            try:
                if init_at_random_ep_len and hasattr(self.env, "randomise_episode_progress"):
                    self.env.randomise_episode_progress()  # per env, within its own episode length
                    init_at_random_ep_len = False
                super().learn(num_learning_iterations, init_at_random_ep_len)
            except _StopTraining as stop:
                path = self._save_final_checkpoint()
                saved = f"saved {path}" if path else "no log folder, nothing saved"
                print(
                    f"[sts_gym] {stop}: stopped after iteration {self.current_learning_iteration}, {saved}", flush=True
                )
            finally:
                del self.logger.log  # back to Logger.log
                self._close_tensorboard_writer()

    def _stop_reason(self, received: list[int], budget: TimeBudget | None) -> str | None:
        """Why to stop now, or ``None``; under torchrun all ranks agree, so they leave the loop together."""
        out_of_time = budget is not None and not budget.next_iteration_fits()
        signum = received[0] if received else 0
        if self.is_distributed:
            flags = torch.tensor([signum, int(out_of_time)], device=self.device)
            torch.distributed.all_reduce(flags, op=torch.distributed.ReduceOp.MAX)
            signum, out_of_time = int(flags[0]), bool(flags[1])
        if signum:
            self.stop_signal = signum
            return f"{signal.Signals(signum).name} received"
        if out_of_time:
            return f"max_minutes={self.cfg['max_minutes']:g} reached (the next iteration would end past it)"
        return None

    def _save_final_checkpoint(self) -> str | None:
        """The end of rsl-rl's learn() on an early stop: the last checkpoint, then rsl-rl's writer stop (learn()'s
        `finally` closes TensorBoard's writer, on this path and the normal one)."""
        if self.logger.writer is None:
            return None
        path = os.path.join(self.logger.log_dir, f"model_{self.current_learning_iteration}.pt")
        self.save(path)
        self.logger.stop_logging_writer()
        return path

    def _close_tensorboard_writer(self) -> None:
        """rsl-rl's stop ends only a W&B or Neptune run, but TensorBoard's writer (which theirs subclass) writes
        its events from a queue in a thread of its own: unclosed, the last iterations' scalars can miss the file.
        A later add_scalar opens the file again."""
        if isinstance(self.logger.writer, SummaryWriter):
            self.logger.writer.close()

    def save(self, path: str, infos: dict | None = None) -> None:
        """rsl-rl's checkpoint plus the env state and the learning rate, written atomically."""
        infos = dict(infos or {})
        if hasattr(self.env, "state_dict"):
            infos[ENV_STATE_KEY] = self.env.state_dict()
        saved = self.alg.save()
        saved["iter"] = self.current_learning_iteration
        saved[LEARNING_RATE_KEY] = self.alg.learning_rate
        saved["infos"] = infos
        with atomic_write(path) as f:
            torch.save(saved, f)
        self.logger.save_model(path, self.current_learning_iteration)

    def load(self, path: str, load_cfg: dict | None = None, strict: bool = True, map_location: str | None = None):
        """rsl-rl's load, after checking the file (readable, finite, fits the task); restores the env state."""
        loaded = read_checkpoint(path, map_location)
        if strict:
            self._check_fits(path, loaded)
        if self.alg.load(loaded, load_cfg, strict):
            self.current_learning_iteration = self._last_completed_iteration = loaded["iter"]
        if LEARNING_RATE_KEY in loaded and (load_cfg is None or load_cfg.get("optimizer")):
            self.alg.learning_rate = loaded[LEARNING_RATE_KEY]
            for group in self.alg.optimizer.param_groups:
                group["lr"] = self.alg.learning_rate
        infos = loaded.get("infos")
        state = (infos or {}).get(ENV_STATE_KEY)
        if state is not None and hasattr(self.env, "load_state_dict"):
            self.env.load_state_dict(state)
        return infos

    def cap_action_std(self, max_std: float) -> list[float]:
        """Lower every action std of the policy above `max_std` to it (others unchanged), e.g. after resuming a
        checkpoint whose std grew under an entropy bonus; returns the stds before. ValueError for a policy without
        a learned Gaussian std or a `max_std` that is not a positive number."""
        if not (math.isfinite(max_std) and max_std > 0):
            raise ValueError(f"the action std cap must be a positive number, got {max_std}")
        dist = getattr(self.alg.get_policy(), "distribution", None)
        param = getattr(dist, "std_param", None)
        log_param = getattr(dist, "log_std_param", None)
        with torch.no_grad():
            if param is not None:
                before = param.detach().clone()
                param.clamp_(max=max_std)
            elif log_param is not None:
                before = log_param.detach().exp()
                log_param.clamp_(max=math.log(max_std))
            else:
                raise ValueError("the policy has no learned Gaussian action std (std_param or log_std_param) to cap")
        return before.tolist()

    def _check_fits(self, path: str, loaded: dict) -> None:
        """A ``CheckpointError`` saying how the saved networks differ from the ones built for this task."""
        expected = self.alg.save()
        models = {"actor_state_dict": self.alg.get_policy(), "critic_state_dict": getattr(self.alg, "critic", None)}
        for key in NETWORK_KEYS:
            if key not in loaded or key not in expected:
                continue
            sizes = {"observation": getattr(models[key], "obs_dim", None), "action": self.env.num_actions}
            mismatch = state_mismatch(loaded[key], expected[key], sizes)
            if mismatch is not None:
                raise CheckpointError(
                    f"checkpoint {path} does not fit the task: {key.removesuffix('_state_dict')} {mismatch}"
                )
