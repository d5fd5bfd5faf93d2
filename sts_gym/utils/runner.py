"""rsl-rl's OnPolicyRunner, with the env's own state (curriculum, reward scaler) inside every checkpoint."""

from __future__ import annotations

from rsl_rl.runners import OnPolicyRunner

ENV_STATE_KEY = "env_state"


class StsRunner(OnPolicyRunner):
    def save(self, path: str, infos: dict | None = None) -> None:
        infos = dict(infos or {})
        if hasattr(self.env, "state_dict"):
            infos[ENV_STATE_KEY] = self.env.state_dict()
        super().save(path, infos)

    def load(self, path: str, load_cfg: dict | None = None, strict: bool = True, map_location: str | None = None):
        infos = super().load(path, load_cfg, strict, map_location)
        state = (infos or {}).get(ENV_STATE_KEY)
        if state is not None and hasattr(self.env, "load_state_dict"):
            self.env.load_state_dict(state)
        return infos
