"""rsl-rl's OnPolicyRunner, with the env's own state (curriculum, reward scaler) inside every checkpoint.

Checkpoints are written atomically (a temporary file renamed into place) and also hold the adaptive learning
rate; a resumed run goes on with the iteration after the saved one; loading a checkpoint that cannot be read,
holds NaN/inf weights or does not fit the task is a one-line ``CheckpointError``.
"""

from __future__ import annotations

import torch
from rsl_rl.runners import OnPolicyRunner

from sts_gym.utils.checkpoints import NETWORK_KEYS, CheckpointError, atomic_write, read_checkpoint, state_mismatch

ENV_STATE_KEY = "env_state"
LEARNING_RATE_KEY = "learning_rate"


class StsRunner(OnPolicyRunner):
    _last_completed_iteration: int | None = None

    def learn(self, num_learning_iterations: int, init_at_random_ep_len: bool = False) -> None:
        """rsl-rl's loop, from the iteration after the last one completed (loaded or learnt)."""
        if self._last_completed_iteration is not None:  # rsl-rl would run the loaded iteration again
            self.current_learning_iteration = self._last_completed_iteration + 1
        super().learn(num_learning_iterations, init_at_random_ep_len)
        self._last_completed_iteration = self.current_learning_iteration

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
                raise CheckpointError(f"checkpoint {path} does not fit the task: {key.removesuffix('_state_dict')} "
                                      f"{mismatch}")
