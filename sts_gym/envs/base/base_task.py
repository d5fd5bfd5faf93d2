"""rsl-rl VecEnv over the batched simulator: buffers, the task's life cycle and `step()`."""

from __future__ import annotations

from pathlib import Path

import mujoco
import torch
from rsl_rl.env import VecEnv
from tensordict import TensorDict

from sts_gym import STS_GYM_ROOT
from sts_gym.envs.base.step_graph import StepGraph, state_owners
from sts_gym.sim import SimOptions, Simulator, make_sim


class BaseTask(VecEnv):
    """Owns the simulator and the rsl-rl buffers; subclasses fill in actions, rewards and observations.

    `step()` is a device part (`step_body`: PD targets, physics, then `post_physics_step`), which never syncs with the
    host and changes no plain attribute, and a host part (`host_step`: counters, log publication, overflow checks).
    With `cfg.sim.capture_env_step` on a simulator that can join a capture (MuJoCo Warp on CUDA), the device part
    runs as one CUDA graph after `cfg.sim.capture_warmup_steps` eager steps (`StepGraph`).
    """

    # Plain attributes the host part changes every step: a captured graph does not depend on them.
    host_step_attributes: tuple[str, ...] = ("common_step_counter", "extras")

    def __init__(self, cfg, device: str, headless: bool = True):
        self.cfg = cfg
        self.device = device
        self.headless = headless
        self.num_envs = int(cfg.env.num_envs)
        if self.num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {self.num_envs}")
        self.num_actions = int(cfg.env.num_actions)
        self.dt = cfg.sim.dt * cfg.sim.substeps
        self.max_episode_length = int(round(cfg.env.episode_length_s / self.dt))

        self.mj_model = self.load_model()
        self.sim = self.make_sim()
        n = self.num_envs
        self.episode_length_buf = torch.zeros(n, dtype=torch.long, device=device)
        self.reset_buf = torch.ones(n, dtype=torch.bool, device=device)
        self.time_out_buf = torch.zeros(n, dtype=torch.bool, device=device)
        self.rew_buf = torch.zeros(n, device=device)
        self.extras: dict = {}
        self.common_step_counter = 0
        self.obs: TensorDict | None = None
        self.step_graph: StepGraph | None = None
        if getattr(cfg.sim, "capture_env_step", False) and self.sim.supports_step_capture:
            self.step_graph = StepGraph(
                self.step_body,
                lambda: state_owners(self),
                self.sim.join_capture,
                warmup=int(cfg.sim.capture_warmup_steps),
                host_attributes=self.host_step_attributes,
            )

    # --------------------------------------------------------------------------------------------- the model
    def scene_path(self) -> Path:
        return Path(self.cfg.asset.scene_xml.format(STS_GYM_ROOT=STS_GYM_ROOT))

    def load_model(self) -> mujoco.MjModel:
        path = self.scene_path()
        if not path.is_file():
            raise FileNotFoundError(f"scene file not found: {path} (cfg.asset.scene_xml)")
        mjm = self.compile_scene(path)
        mjm.opt.timestep = self.cfg.sim.dt
        self.configure_model(mjm)
        return mjm

    def compile_scene(self, path: Path) -> mujoco.MjModel:
        """The scene file compiled (a task may change the model's structure here, before `configure_model`)."""
        return mujoco.MjModel.from_xml_path(str(path))

    def make_sim(self) -> Simulator:
        """The batched simulator of cfg.sim.backend: "warp" (MuJoCo Warp, the default) or "mujoco" (MuJoCo's C
        simulator); `sts_gym.sim.make_sim` names the known backends if it is neither."""
        cfg = self.cfg.sim
        options = SimOptions(
            nconmax=cfg.nconmax, njmax=cfg.njmax, substeps=cfg.substeps, use_cuda_graph=cfg.use_cuda_graph
        )
        return make_sim(getattr(cfg, "backend", "warp"), self.mj_model, self.num_envs, self.device, options)

    def configure_model(self, mjm: mujoco.MjModel) -> None:
        """Edit the host model before it goes to the device (gains, options)."""

    # --------------------------------------------------------------------------------------------- VecEnv
    def get_observations(self) -> TensorDict:
        assert self.obs is not None
        # Captured, self.obs is the graph's output, overwritten by the next step while rsl-rl still holds it.
        return self.obs if self.step_graph is None else self.obs.clone()

    def step(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        if actions.shape != (self.num_envs, self.num_actions):
            raise ValueError(f"actions must be ({self.num_envs}, {self.num_actions}), got {tuple(actions.shape)}")
        if self.step_graph is None:
            self.step_body(actions)
        else:
            self.step_graph(actions)
        self.common_step_counter += 1
        self.host_step()
        if self.step_graph is None:
            return self.obs, self.rew_buf, self.reset_buf, self.extras
        # A replay overwrites these tensors in place; rsl-rl keeps the last step's observations while it steps.
        return self.obs.clone(), self.rew_buf.clone(), self.reset_buf.clone(), self.extras

    def step_body(self, actions: torch.Tensor) -> None:
        """The device part of a step: no host sync, no change to a plain attribute (it may run as a CUDA graph)."""
        self.pre_physics_step(actions)
        self.sim.step()
        self.post_physics_step()

    def host_step(self) -> None:
        """The host part of a step, after the device part: here the periodic buffer-overflow check."""
        interval = self.cfg.sim.overflow_check_interval
        if interval and self.common_step_counter % interval == 0:
            self.sim.check_overflow()

    def pre_physics_step(self, actions: torch.Tensor) -> None:
        raise NotImplementedError

    def post_physics_step(self) -> None:
        raise NotImplementedError

    def reset(self) -> TensorDict:
        """Reset every env (not used by rsl-rl's runner, which resets through dones)."""
        raise NotImplementedError
