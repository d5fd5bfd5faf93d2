"""G1 standing balance under random pelvis pushes (g1_stand), on `Humanoid` directly.

Each episode starts at a random standing reference of the pose library (plus a little joint noise) on a bare
floor. At random intervals a horizontal force pushes the pelvis for a short time; its magnitude is the env's push
level, which goes one up after an episode survived and one down after a fall (`PushCurriculum`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import torch

from sts_gym import STS_GYM_ROOT
from sts_gym.envs.base.humanoid import Humanoid
from sts_gym.envs.mdp.cop import FOOT_CONTACT_FORCE, support_hull_centroid
from sts_gym.robots.g1 import H_STAND
from sts_gym.sim.ids import sensor_slice, site_id
from sts_gym.tasks.g1_sts.poses.library import PoseLibrary


class PushCurriculum:
    """Per-env push level: one up after an episode that ended by time-out, one down after a fall (clamped)."""

    def __init__(self, num_envs: int, device: str, force_step: float, num_levels: int):
        if num_levels < 1 or not force_step >= 0:
            raise ValueError(
                f"push curriculum: num_levels must be >= 1 and force_step >= 0, got {num_levels}, {force_step}"
            )
        self.force_step, self.num_levels = float(force_step), int(num_levels)
        self.level = torch.zeros(num_envs, dtype=torch.long, device=device)

    @property
    def force(self) -> torch.Tensor:
        """(N,) the push magnitude of each env's level (N)."""
        return self.level.float() * self.force_step

    def update(self, survived: torch.Tensor, fell: torch.Tensor) -> None:
        step = survived.long() - fell.long()
        self.level = (self.level + step).clamp(0, self.num_levels - 1)

    def state_dict(self) -> dict:
        return {"level": self.level.tolist()}

    def load_state_dict(self, state: dict) -> None:
        saved = torch.as_tensor(state["level"], dtype=torch.long, device=self.level.device)
        if saved.numel() != self.level.numel():  # another num_envs: draw the levels from the saved population
            saved = saved[torch.randint(0, saved.numel(), self.level.shape, device=saved.device)]
        self.level = saved.clamp(0, self.num_levels - 1)


class G1Stand(Humanoid):
    evaluation_options = ("push_force",)

    def __init__(self, cfg, device: str, headless: bool = True):
        super().__init__(cfg, device, headless)
        self._init_task()
        self.reset()

    # ------------------------------------------------------------------------------------------ set-up
    def _init_task(self) -> None:
        mjm, a, dev, n = self.mj_model, self.cfg.asset, self.device, self.num_envs
        self.poses = PoseLibrary.load(
            Path(a.pose_library.format(STS_GYM_ROOT=STS_GYM_ROOT)), self.scene_file_model, device=dev
        )
        head = self.poses.head_height_standing
        self.ref_head_heights = torch.where(torch.isfinite(head), head, H_STAND)
        self.touch_idx = torch.tensor([sensor_slice(mjm, s).start for s in a.foot_touch_sensors], device=dev)
        self.touch_sites = torch.tensor(
            [int(mjm.sensor_objid[mjm.sensor(s).id]) for s in a.foot_touch_sensors], device=dev
        )
        self.foot_sites = torch.tensor([site_id(mjm, s) for s in a.foot_sites], device=dev)
        self.beta_max.fill_(self.cfg.control.beta_max)
        self.pose_idx = torch.zeros(n, dtype=torch.long, device=dev)
        self.q_ref = torch.zeros(n, self.num_actions, device=dev)
        self.head_ref = torch.full((n,), H_STAND, device=dev)
        self._init_pushes()

    def _init_pushes(self) -> None:
        p, n, dev = self.cfg.push, self.num_envs, self.device
        self.push_duration = max(int(round(p.duration_s / self.dt)), 1)
        lo, hi = (int(round(t / self.dt)) for t in p.interval_s)
        if not self.push_duration < lo <= hi:
            raise ValueError(
                f"cfg.push.interval_s {p.interval_s} must be ordered and longer than duration_s {p.duration_s}"
            )
        self.push_interval = (lo, hi)
        self.push_curriculum = PushCurriculum(n, dev, p.force_step, p.num_levels)
        self.push_countdown = torch.zeros(n, dtype=torch.long, device=dev)  # control steps to the next push
        self.push_steps_left = torch.zeros(n, dtype=torch.long, device=dev)  # of the push acting now
        self.push_force = torch.zeros(n, 2, device=dev)  # (x, y) of the current or last push, N
        self.episode_max_push = torch.zeros(n, device=dev)  # the largest push of this episode, N
        self._survived_push_sum = torch.zeros((), device=dev)
        self._survived_count = torch.zeros((), device=dev)
        self.eval_push_force: torch.Tensor | None = None  # (N,) set_evaluation_mode's fixed push magnitudes (N)

    def _draw_intervals(self) -> torch.Tensor:
        lo, hi = self.push_interval
        return torch.randint(lo, hi + 1, (self.num_envs,), device=self.device)

    # ------------------------------------------------------------------------------------------ evaluation
    def set_evaluation_mode(self, push_force: float | Sequence[float] | torch.Tensor = 0.0) -> None:
        """The base's (no observation noise), the push curriculum frozen and pushes of a fixed magnitude (N) at
        cfg.push's intervals and duration: `push_force` one force for every env (0: no pushes), or a 1-D sequence
        of forces cycled over the envs (env i gets push_force[i % len]; num_envs of them: one per env)."""
        force = torch.as_tensor(push_force, dtype=torch.float32, device=self.device)
        if force.dim() > 1 or force.numel() == 0:
            raise ValueError(
                f"push_force must be a force or a 1-D sequence of forces (N), got shape {tuple(force.shape)}"
            )
        force = force.reshape(-1)
        bad = ~(torch.isfinite(force) & (force >= 0))
        if bool(bad.any()):
            shown = push_force if force.numel() == 1 else force[bad].tolist()
            raise ValueError(f"push_force must be a finite force >= 0 (N), got {shown}")
        if bool((force > 0).any()) and not self.cfg.push.enabled:
            raise ValueError(
                f"push_force {force.max().item():g} N with cfg.push.enabled = False: enable pushes or pass 0"
            )
        super().set_evaluation_mode()
        self.eval_push_force = force[torch.arange(self.num_envs, device=self.device) % force.numel()]

    def evaluation_label(self, i: int = 0) -> str:
        force = float(self.push_magnitude[i])
        if force == 0 or not self.cfg.push.enabled:
            return "no pushes"
        lo, hi = self.cfg.push.interval_s
        return f"pushes of {force:.0f} N for {self.cfg.push.duration_s:g} s every {lo:g}-{hi:g} s"

    @property
    def push_magnitude(self) -> torch.Tensor:
        """(N,) the magnitude of each env's pushes (N): its curriculum level's, or evaluation's fixed force."""
        if self.eval_push_force is None:
            return self.push_curriculum.force
        return self.eval_push_force

    # ------------------------------------------------------------------------------------------ resets
    def sample_reset_state(self, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        idx = torch.randint(0, len(self.poses), (self.num_envs,), device=self.device)
        self.pose_idx = torch.where(mask, idx, self.pose_idx)
        qpos = self.poses.standing_qpos[self.pose_idx].clone()
        noise = self.cfg.init.joint_noise * (2 * torch.rand(self.num_envs, self.num_actions, device=self.device) - 1)
        qpos[:, self.qpos_idx] = torch.clamp(qpos[:, self.qpos_idx] + noise, self.q_low, self.q_high)
        return qpos, torch.zeros(self.num_envs, self.mj_model.nv, device=self.device)

    def on_reset(self, mask: torch.Tensor) -> None:
        self.q_ref = self.poses.standing_qpos[self.pose_idx][:, self.qpos_idx]
        self.head_ref = self.ref_head_heights[self.pose_idx]
        self.push_countdown = torch.where(mask, self._draw_intervals(), self.push_countdown)
        self.push_steps_left.masked_fill_(mask, 0)
        self.push_force.masked_fill_(mask.unsqueeze(1), 0.0)
        self.episode_max_push.masked_fill_(mask, 0.0)

    # ------------------------------------------------------------------------------------------ stepping
    def apply_external_forces(self) -> None:
        """Start the pushes that are due, then write the acting ones onto the pelvis (x, y; nothing else)."""
        if not self.cfg.push.enabled:
            return
        starting = (self.push_countdown <= 0) & (self.push_steps_left == 0)
        angle = 2 * math.pi * torch.rand(self.num_envs, device=self.device)
        new = self.push_magnitude.unsqueeze(1) * torch.stack((torch.cos(angle), torch.sin(angle)), dim=1)
        self.push_force = torch.where(starting.unsqueeze(1), new, self.push_force)
        self.push_steps_left = torch.where(starting, self.push_duration, self.push_steps_left)
        self.push_countdown = torch.where(starting, self._draw_intervals(), self.push_countdown) - 1
        acting = self.push_steps_left > 0
        self.sim.xfrc_applied[:, self.root_body, :2] = torch.where(acting.unsqueeze(1), self.push_force, 0.0)
        magnitude = torch.linalg.vector_norm(self.push_force, dim=1)
        self.episode_max_push = torch.maximum(self.episode_max_push, torch.where(acting, magnitude, 0.0))
        self.push_steps_left = (self.push_steps_left - 1).clamp(min=0)

    @property
    def push_acting(self) -> torch.Tensor:
        """(N,) bool: a push acts in this control step's physics."""
        return self.sim.xfrc_applied[:, self.root_body, :2].abs().sum(dim=1) > 0

    def compute_derived(self, contacts: bool = True) -> None:
        super().compute_derived(contacts)
        sites = self.sim.site_xpos
        self.feet_mid = sites[:, self.foot_sites].mean(dim=1)
        corner_force = self.sim.sensordata[:, self.touch_idx]
        self.foot_corner_contact = corner_force > FOOT_CONTACT_FORCE
        self.foot_corner_force = corner_force
        corners_xy = sites[:, self.touch_sites, :2]
        self.support_centroid = support_hull_centroid(corners_xy, self.foot_corner_contact, self.feet_mid[:, :2])

    def task_terminations(self) -> torch.Tensor | None:
        return self.trunk_tilt > self.cfg.termination.tilt_above

    def update_curriculum(self) -> None:
        survived = self.time_out_buf & ~self.terminated_buf
        fell = self.terminated_buf & ~self.nonfinite_buf  # a diverged world says nothing about the push
        if not self.evaluation:  # an evaluation pushes with fixed forces
            self.push_curriculum.update(survived, fell)
        self._survived_push_sum += torch.where(survived, self.episode_max_push, 0.0).sum()
        self._survived_count += survived.sum()

    # Critic-only observation terms (cfg.observations.critic_extra): the COM and the support, foot loads, pushes.
    def _obs_com_support_offset(self) -> torch.Tensor:
        return self.com[:, :2] - self.support_centroid

    def _obs_foot_corner_force(self) -> torch.Tensor:
        return self.foot_corner_force / 100.0

    def _obs_push_acting(self) -> torch.Tensor:
        return self.push_force * self.push_acting.float().unsqueeze(1) / 100.0

    def _obs_push_magnitude(self) -> torch.Tensor:
        return self.push_magnitude.unsqueeze(1) / 100.0

    def step_log(self) -> dict[str, torch.Tensor]:
        force = self.push_curriculum.force
        log = {
            "Curriculum/push_level_mean": self.push_curriculum.level.float().mean(),
            "Curriculum/push_force_mean": force.mean(),
            "Curriculum/push_force_max": force.max(),
        }
        for q in (0.1, 0.5, 0.9):  # the distribution of push strength over the population
            log[f"Curriculum/push_force_p{int(q * 100)}"] = torch.quantile(force, q)
        # The largest push in each episode that ended standing, over the episodes finished since the last log.
        log["Curriculum/survived_push_mean"] = self._survived_push_sum / self._survived_count.clamp(min=1)
        log["Task/head_height"] = self.finite_world_mean(self.head_height)
        log["Task/tilt"] = self.finite_world_mean(self.trunk_tilt)
        self._survived_push_sum.zero_()
        self._survived_count.zero_()
        return log

    # ------------------------------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict:
        """The base's (the reward scaler) and every env's push level, so that a resumed run keeps its pushes."""
        state = super().state_dict()
        state["push_curriculum"] = self.push_curriculum.state_dict()
        return state

    def load_state_dict(self, state: dict) -> None:
        self.push_curriculum.load_state_dict(state["push_curriculum"])
        super().load_state_dict(state)

    # ------------------------------------------------------------------------------------------ rewards
    def _reward_head_height(self, k: float) -> torch.Tensor:
        return torch.exp(-k * (self.head_height - self.head_ref) ** 2)

    def _reward_torso_level(self, k: float) -> torch.Tensor:
        return torch.exp(-k * self.trunk_tilt**2)

    def _reward_com_support(self, k: float) -> torch.Tensor:
        return torch.exp(-k * ((self.com[:, :2] - self.support_centroid) ** 2).sum(dim=1))

    def _reward_pose(self, k: float) -> torch.Tensor:
        return torch.exp(-k * ((self.dof_pos - self.q_ref) ** 2).sum(dim=1))

    def _reward_action_rate(self) -> torch.Tensor:
        return ((self.actions - self.last_actions) ** 2).sum(dim=1)

    def _reward_torque(self) -> torch.Tensor:
        return ((self.applied_torques / self.torque_limits) ** 2).sum(dim=1)

    def _reward_power(self) -> torch.Tensor:
        return (self.applied_torques * self.dof_vel).abs().sum(dim=1)
