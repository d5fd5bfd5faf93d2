"""rsl-rl's OnPolicyRunner, with the env's own state (curriculum, reward scaler) inside every checkpoint.

Checkpoints are written atomically (a temporary file renamed into place); loading one that cannot be read,
holds NaN/inf weights or does not fit the task is a one-line ``CheckpointError``.
"""

from __future__ import annotations

import torch
from rsl_rl.runners import OnPolicyRunner

from sts_gym.utils.checkpoints import NETWORK_KEYS, CheckpointError, atomic_write, read_checkpoint, state_mismatch

ENV_STATE_KEY = "env_state"


class StsRunner(OnPolicyRunner):
    def save(self, path: str, infos: dict | None = None) -> None:
        """rsl-rl's checkpoint plus the env state, written atomically."""
        infos = dict(infos or {})
        if hasattr(self.env, "state_dict"):
            infos[ENV_STATE_KEY] = self.env.state_dict()
        saved = self.alg.save()
        saved["iter"] = self.current_learning_iteration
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
            self.current_learning_iteration = loaded["iter"]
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
