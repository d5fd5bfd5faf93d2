"""rsl-rl's OnPolicyRunner, with the env's own state (curriculum, reward scaler) inside every checkpoint.

Checkpoints are written atomically (a temporary file renamed into place); loading one that cannot be read is a
one-line ``CheckpointError``.
"""

from __future__ import annotations

import torch
from rsl_rl.runners import OnPolicyRunner

from sts_gym.utils.checkpoints import atomic_write, load_checkpoint_file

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
        """rsl-rl's load, after checking the file can be read; restores the env state."""
        loaded = load_checkpoint_file(path, map_location)
        if self.alg.load(loaded, load_cfg, strict):
            self.current_learning_iteration = loaded["iter"]
        infos = loaded.get("infos")
        state = (infos or {}).get(ENV_STATE_KEY)
        if state is not None and hasattr(self.env, "load_state_dict"):
            self.env.load_state_dict(state)
        return infos
