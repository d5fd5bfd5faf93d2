"""G1 sit-to-stand (the paper's method): rise-fraction staged rewards, measured-COP and angular-momentum
shaping, pelvis assist force, and the coupled assist / chair-height curriculum, all batched on the device."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import torch

from sts_gym import STS_GYM_ROOT
from sts_gym.envs.base.humanoid import Humanoid
from sts_gym.envs.mdp.cop import FOOT_CONTACT_FORCE, centre_of_pressure, support_hull_centroid
from sts_gym.envs.mdp.cop_warp import support_hull_centroid_warp
from sts_gym.sim.ids import geom_id, sensor_slice, site_id
from sts_gym.tasks.g1_sts.curriculum import AssistCurriculum
from sts_gym.tasks.g1_sts.poses.library import PoseLibrary
from sts_gym.utils import math as qmath


class G1Sts(Humanoid):
    evaluation_options = ("lanes", "poses")
    # common: always; rising: rho < 0.8; rise_low: rho < 0.1; standing: rho >= 0.8; risen: rho >= 0.1
    reward_stages = ("common", "rising", "rise_low", "standing", "risen")

    def __init__(self, cfg, device: str, headless: bool = True):
        super().__init__(cfg, device, headless)
        self._init_task()
        self.reset()

    # ------------------------------------------------------------------------------------------ set-up
    def _init_task(self) -> None:
        mjm, a, dev, n = self.mj_model, self.cfg.asset, self.device, self.num_envs
        path = Path(a.pose_library.format(STS_GYM_ROOT=STS_GYM_ROOT))
        self.poses = PoseLibrary.load(path, self.scene_file_model, device=dev)
        self.num_lanes = len(self.poses.lane_heights)
        self.seat_geom = geom_id(mjm, a.seat_geom)
        self.seat_half_height = float(mjm.geom_size[self.seat_geom, 2])
        self.seat_xy = torch.as_tensor(mjm.geom_pos[self.seat_geom, :2], dtype=torch.float32, device=dev)
        self.foot_touch_idx = torch.tensor([sensor_slice(mjm, s).start for s in a.foot_touch_sensors], device=dev)
        self.foot_touch_sites = torch.tensor(
            [int(mjm.sensor_objid[mjm.sensor(s).id]) for s in a.foot_touch_sensors], device=dev
        )
        self.pelvis_touch_site = int(mjm.sensor_objid[mjm.sensor(a.pelvis_touch_sensor).id])
        self.seat_sensor = sensor_slice(mjm, a.seat_contact_sensor)
        if self.seat_sensor.stop - self.seat_sensor.start != 7:
            raise ValueError(
                f'sensor {a.seat_contact_sensor!r} must be a contact sensor with data="found force pos"'
                ' and reduce="netforce" (7 values)'
            )
        self.foot_sites = torch.tensor([site_id(mjm, s) for s in a.foot_sites], device=dev)
        self._init_brace_pairs()
        self._init_mirror()

        lane0 = self.poses.head_height_seated[self.poses.lane == 0]
        r = self.cfg.rise
        self.h0_lane0 = float(lane0.mean())
        gate = self.h0_lane0 + self.cfg.curriculum.gate_rise_fraction * (r.h_stand - self.h0_lane0)
        self.curriculum = AssistCurriculum(n, dev, cfg=self.cfg.curriculum, gate_height=gate, num_lanes=self.num_lanes)
        # Envs whose current episode was cut short by randomise_episode_progress: its end moves no level.
        self.curriculum_holdout = torch.zeros(n, dtype=torch.bool, device=dev)
        # rise_frac_off ablation: the stage boundaries as absolute head heights, fitted to the base chair.
        self.abs_low = self.h0_lane0 + r.low_below * (r.h_stand - self.h0_lane0)
        self.abs_standing = self.h0_lane0 + r.standing_from * (r.h_stand - self.h0_lane0)

        self.lane = torch.zeros(n, dtype=torch.long, device=dev)
        self.pose_idx = torch.zeros(n, dtype=torch.long, device=dev)
        self.h0 = torch.zeros(n, device=dev)
        self.seat_height = torch.zeros(n, device=dev)
        self.q_ref = torch.zeros(n, self.num_actions, device=dev)
        self._init_assist_and_timeouts()
        self.forced_lanes: torch.Tensor | None = None

    def _init_assist_and_timeouts(self) -> None:
        n, dev, dt = self.num_envs, self.device, self.dt
        ramp = self.cfg.assist.ramp_out_after_standing_s
        self.assist_ramp_steps = None if ramp is None else max(int(round(ramp / dt)), 1)
        self.assist_scale = torch.ones(n, device=dev)  # the fraction of this env's F_max acting now
        # With the ramp-out, the gate counts only episodes that end with no assist acting.
        self.gate_needs_unassisted_end = self.assist_ramp_steps is not None and bool(self.cfg.assist.enabled)
        self._never = self.max_episode_length + 1  # first_standing_step of an env that has not stood yet
        self.first_standing_step = torch.full((n,), self._never, dtype=torch.long, device=dev)
        timeout = self.cfg.termination.seated_timeout_s
        self.seated_timeout_steps = None if timeout is None else int(round(timeout / dt))
        self.seated_timeout_buf = torch.zeros(n, dtype=torch.bool, device=dev)
        self.end_on_pass = bool(self.cfg.curriculum.end_climbing_episode_on_pass)
        self.passed_early_buf = torch.zeros(n, dtype=torch.bool, device=dev)
        self._seated_timeouts_since_log = torch.zeros((), device=dev)
        below_top = self.cfg.curriculum.episode_length_below_top_s
        self.climbing_episode_steps = min(
            self.max_episode_length if below_top is None else max(int(round(below_top / dt)), 1),
            self.max_episode_length,
        )

    def _init_brace_pairs(self) -> None:
        """Geom pairs (environment, non-foot robot geom) whose contacts the anti-brace term counts."""
        mjm = self.mj_model
        env_geom = torch.zeros(mjm.ngeom, dtype=torch.bool)
        env_geom[[geom_id(mjm, self.cfg.asset.floor_geom), self.seat_geom]] = True
        foot_bodies = set(self.foot_bodies.tolist())
        robot = torch.tensor([mjm.geom_bodyid[g] != 0 for g in range(mjm.ngeom)])
        foot = torch.tensor([int(mjm.geom_bodyid[g]) in foot_bodies for g in range(mjm.ngeom)])
        non_foot = robot & ~foot
        pair = (env_geom[:, None] & non_foot[None, :]) | (non_foot[:, None] & env_geom[None, :])
        self.brace_pairs = pair.to(self.device)

    def _init_mirror(self) -> None:
        """The left/right joint pairs of cfg.asset.mirror_pairs ("legs" only, or every group) and their signs."""
        names, groups = self.joint_names, self.cfg.asset.mirror_pairs
        chosen = ["legs"] if self.cfg.rewards.symmetry_joints == "legs" else list(groups)
        pairs = [p for g in chosen for p in groups[g]]
        self.mirror_left = torch.tensor([names.index(p.left) for p in pairs], device=self.device)
        self.mirror_right = torch.tensor([names.index(p.right) for p in pairs], device=self.device)
        self.mirror_sign = torch.tensor([float(p.sign) for p in pairs], device=self.device)
        self.waist_yaw_idx = names.index(self.cfg.asset.waist_yaw_joint)

    # ------------------------------------------------------------------------------------------ resets
    def set_evaluation_mode(self, lanes: torch.Tensor | None = None, poses: PoseLibrary | None = None) -> None:
        """The paper's evaluator: the base's (no observation noise), no assist force, beta_max as loaded, no seated
        time-out.

        A trial that stays seated runs its whole time-out and counts as a failure, not as a fall: the seated
        time-out is a training device that ends hopeless episodes early.

        `lanes` (N,) fixes each env's chair lane (default: any lane of the library); `poses` swaps in another
        library, e.g. one generated for unseen seat heights.
        """
        if poses is not None:
            self.poses = poses.to(self.device)
            self.num_lanes = len(self.poses.lane_heights)
        super().set_evaluation_mode()
        self.curriculum.freeze(f_max=0.0)
        self.seated_timeout_steps = None
        self.episode_limit.fill_(self.max_episode_length)
        self.beta_max.copy_(self.curriculum.beta_max)
        if lanes is not None:
            lanes = torch.as_tensor(lanes, dtype=torch.long, device=self.device)
            if lanes.shape != (self.num_envs,) or int(lanes.min()) < 0 or int(lanes.max()) >= self.num_lanes:
                raise ValueError(f"lanes must be ({self.num_envs},) values in 0..{self.num_lanes - 1}")
        self.forced_lanes = lanes

    def evaluation_label(self, i: int = 0) -> str:
        return f"lane {int(self.lane[i])} (seat {float(self.seat_height[i]):.3f} m)"

    def video_seat(self, i: int = 0) -> tuple[int, float]:
        """(geom id, top height in m) of world i's seat, where play.py's video places it."""
        return self.seat_geom, float(self.seat_height[i])

    def sample_reset_state(self, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if self.forced_lanes is not None:
            lanes = self.forced_lanes
        elif self.evaluation:
            lanes = torch.randint(0, self.num_lanes, (self.num_envs,), device=self.device)
        else:
            lanes = self.curriculum.sample_lanes(self.num_envs)
        idx = self.poses.sample(lanes)
        self.lane = torch.where(mask, lanes, self.lane)
        self.pose_idx = torch.where(mask, idx, self.pose_idx)
        qpos = self.poses.seated_qpos[self.pose_idx]
        return qpos, torch.zeros(self.num_envs, self.mj_model.nv, device=self.device)

    def on_reset(self, mask: torch.Tensor) -> None:
        p = self.poses
        self.h0 = p.head_height_seated[self.pose_idx]
        self.seat_height = p.seat_height[self.pose_idx]
        self.q_ref = p.standing_qpos[self.pose_idx][:, self.qpos_idx]
        seat_pos = torch.cat(
            (self.seat_xy.expand(self.num_envs, 2), (self.seat_height - self.seat_half_height).unsqueeze(1)), dim=1
        )
        self.sim.set_static_geom_pos(self.seat_geom, seat_pos)
        self.curriculum.reset_envs(mask)
        if not self.evaluation:
            final = self.curriculum.final_condition
            limit = torch.where(final, self.max_episode_length, self.climbing_episode_steps)
            self.episode_limit.copy_(torch.where(mask, limit, self.episode_limit))
        self.first_standing_step.masked_fill_(mask, self._never)
        self.assist_scale.masked_fill_(mask, 1.0)

    # ------------------------------------------------------------------------------------------ stepping
    def apply_external_forces(self) -> None:
        if self.cfg.assist.enabled:
            self.sim.xfrc_applied[:, self.root_body, 2] = self.assist_force

    @property
    def assist_force(self) -> torch.Tensor:
        """(N,) the upward pelvis force acting now: the env's level's F_max, ramped out after standing."""
        return self.curriculum.f_max * self.assist_scale

    def update_assist_scale(self, standing: torch.Tensor) -> None:
        """Start each env's ramp-out the first time it stands; the scale falls linearly to 0 and stays there."""
        if self.assist_ramp_steps is None:
            return
        t = self.episode_length_buf
        self.first_standing_step = torch.where(standing & (self.first_standing_step > t), t, self.first_standing_step)
        elapsed = (t - self.first_standing_step).clamp_min(0).float()  # 0 before the env first stood
        self.assist_scale = torch.where(
            self.first_standing_step <= t, (1.0 - elapsed / self.assist_ramp_steps).clamp(0.0, 1.0), 1.0
        )

    def compute_derived(self, contacts: bool = True) -> None:
        super().compute_derived(contacts)
        r = self.cfg.rise
        if r.use_rise_fraction:
            self.rho = (self.head_height - self.h0) / torch.clamp(r.h_stand - self.h0, min=r.eps)
            low, standing = self.rho < r.low_below, self.rho >= r.standing_from
        else:
            self.rho = (self.head_height - self.h0_lane0) / max(r.h_stand - self.h0_lane0, r.eps)
            low, standing = self.head_height < self.abs_low, self.head_height >= self.abs_standing
        ones = torch.ones_like(low)
        self.stage_gates = torch.stack((ones, ~standing, low, standing, ~low), dim=1).float()  # reward_stages
        self.rise_low = low
        if contacts:
            self.compute_contact_state()
            self.update_assist_scale(standing)

    def compute_contact_state(self) -> None:
        """Touch sensors, feet, COP and support hull (sensor data exist only after a physics step)."""
        sites = self.sim.site_xpos
        seat = self.sim.sensordata[:, self.seat_sensor]  # found, net force on the robot (3), its point (3)
        seat_pos = torch.where(seat[:, :1] > 0, seat[:, 4:7], sites[:, self.pelvis_touch_site])
        self.touch_force = torch.cat((self.sim.sensordata[:, self.foot_touch_idx], seat[:, 3:4].clamp(min=0.0)), 1)
        self.touch_pos = torch.cat((sites[:, self.foot_touch_sites], seat_pos.unsqueeze(1)), 1)
        feet = sites[:, self.foot_sites]  # (N, 2, 3)
        self.feet_mid = feet.mean(dim=1)
        self.foot_height = feet[:, :, 2]
        self.cop = centre_of_pressure(self.touch_force, self.touch_pos, self.feet_mid)[:, :2]
        corners_xy = self.touch_pos[:, :8, :2]
        self.foot_corner_contact = self.touch_force[:, :8] > FOOT_CONTACT_FORCE
        hull = support_hull_centroid_warp if self.cfg.sim.fused_support_hull else support_hull_centroid
        self.hull_centroid = hull(corners_xy, self.foot_corner_contact, self.feet_mid[:, :2])
        self.seat_point = self.touch_pos[:, 8, :2]
        foot_quat = self.sim.xquat[:, self.foot_bodies]
        self.foot_tilt = qmath.tilt_angle(foot_quat).sum(dim=1)

    def randomise_episode_progress(self) -> None:
        """The base's, starting no env past its seated time-out; the shortened episodes move no curriculum level
        (a resumed run would otherwise send every env it cut short one level down)."""
        super().randomise_episode_progress()
        if self.seated_timeout_steps is not None:
            self.episode_length_buf.clamp_(max=max(self.seated_timeout_steps - 1, 0))
        self.curriculum_holdout.fill_(True)

    def task_terminations(self) -> torch.Tensor | None:
        """Still seated `termination.seated_timeout_s` into the episode: a failed attempt."""
        if self.seated_timeout_steps is None:
            return None
        self.seated_timeout_buf = self.rise_low & (self.episode_length_buf >= self.seated_timeout_steps)
        self._seated_timeouts_since_log += self.seated_timeout_buf.sum()
        return self.seated_timeout_buf

    def gate_certified(self) -> torch.Tensor | None:
        """(N,) whether an episode ending now may pass the gate: no assist acting (with the ramp-out); None: any."""
        return (self.assist_scale == 0.0) if self.gate_needs_unassisted_end else None

    def task_time_outs(self) -> torch.Tensor | None:
        """With `curriculum.end_climbing_episode_on_pass`, a training episode below the final condition ends as a
        time-out once the gate holds (over the steps before this one): the env moves up at once instead of
        standing out the rest of its episode, so a level costs a rise, not a whole episode."""
        if not self.end_on_pass or self.evaluation:
            return None
        cur = self.curriculum
        self.passed_early_buf = cur.gate_passed(self.gate_certified()) & ~cur.final_condition & ~self.terminated_buf
        return self.passed_early_buf

    def update_curriculum(self) -> None:
        cur = self.curriculum
        cur.record_head_height(self.head_height)
        if not self.evaluation:  # the protocol runs at the checkpoint's beta_max throughout
            cur.count_final_condition_steps()
            done = self.reset_buf & ~self.curriculum_holdout
            cur.update(done, self.gate_certified(), passed=self.passed_early_buf if self.end_on_pass else None)
            cur.begin_episodes(self.reset_buf)
            self.curriculum_holdout &= ~self.reset_buf
        self.beta_max.copy_(cur.beta_max)

    # Critic-only observation terms (cfg.observations.critic_extra): rise state, contact state, assist and chair.
    def _obs_rise_fraction(self) -> torch.Tensor:
        return self.rho.unsqueeze(1)

    def _obs_cop_offset(self) -> torch.Tensor:
        return self.cop - self.feet_mid[:, :2]

    def _obs_hull_offset(self) -> torch.Tensor:
        return self.hull_centroid - self.feet_mid[:, :2]

    def _obs_touch_force(self) -> torch.Tensor:
        return self.touch_force / 100.0

    def _obs_seat_height(self) -> torch.Tensor:
        return self.seat_height.unsqueeze(1)

    def _obs_assist_force(self) -> torch.Tensor:
        return self.assist_force.unsqueeze(1) / 100.0

    def step_log(self) -> dict[str, torch.Tensor]:
        log = dict(self.curriculum.log_dict())
        log["Task/head_height"] = self.finite_world_mean(self.head_height)
        log["Task/rise_fraction"] = self.finite_world_mean(self.rho)
        log["Task/standing_fraction"] = self.finite_world_mean(self.stage_mask["standing"])
        log["Task/assist_force_mean"] = self.assist_force.mean()
        log["Task/seated_timeouts_per_step"] = self._seated_timeouts_since_log / self.cfg.env.log_interval
        self._seated_timeouts_since_log.zero_()
        return log

    # ------------------------------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict:
        """What a resumed run needs to continue where this one stopped (curriculum, reward scaler)."""
        return {"curriculum": self.curriculum.state_dict(), **super().state_dict()}

    def load_state_dict(self, state: dict) -> None:
        super().load_state_dict(state)
        self.curriculum.load_state_dict(state["curriculum"])
        self.beta_max.copy_(self.curriculum.beta_max)

    # ------------------------------------------------------------------------------------------ rewards: common
    # Table 2's terms; weights, stages and the constants (k: the sharpness of exp(-k x)) are cfg.rewards.terms.
    def _reward_roll(self, k: float) -> torch.Tensor:
        return torch.exp(-k * self.trunk_roll**2)

    def _reward_waist_yaw(self, k: float) -> torch.Tensor:
        return torch.exp(-k * self.dof_pos[:, self.waist_yaw_idx] ** 2)

    def _reward_foot_contact(self, k: float) -> torch.Tensor:
        d = self.foot_height.clamp(min=0.0).sum(dim=1)
        return torch.exp(-k * d)

    def _reward_spin(self, k: float) -> torch.Tensor:
        return torch.exp(-k * (self.gyro[:, 0] ** 2 + self.gyro[:, 2] ** 2))

    def _reward_symmetry(self, k: float) -> torch.Tensor:
        q = self.dof_pos
        err = q[:, self.mirror_left] - self.mirror_sign * q[:, self.mirror_right]
        return torch.exp(-k * (err**2).sum(dim=1))

    def _reward_ankle_flat(self, k: float) -> torch.Tensor:
        return torch.exp(-k * self.foot_tilt)

    def _reward_smoothness(
        self, action_rate: float, action_acc: float, joint_speed: float, power: float
    ) -> torch.Tensor:
        rate = torch.linalg.vector_norm(self.actions - self.last_actions, dim=1)
        acc = torch.linalg.vector_norm(self.actions - 2 * self.last_actions + self.last_last_actions, dim=1)
        speed = torch.linalg.vector_norm(self.dof_vel, dim=1)
        mech_power = torch.linalg.vector_norm(self.applied_torques * self.dof_vel, dim=1)
        return -action_rate * rate - action_acc * acc - joint_speed * speed - power * mech_power

    def _reward_anti_brace(self) -> torch.Tensor:
        return self.sim.count_contacts(self.brace_pairs)

    # ------------------------------------------------------------------------------------------ rewards: rising
    def _reward_progress(self, gain: float, clip: tuple[float, float]) -> torch.Tensor:
        return torch.clamp(gain * self.head_delta, *clip)

    def _reward_rise_time(self) -> torch.Tensor:
        return torch.ones(self.num_envs, device=self.device)

    def _reward_head_height_rise(self, k: float) -> torch.Tensor:
        return torch.exp(-k * (self.head_height - self.cfg.rise.h_stand) ** 2)

    def _reward_cop_centring(self, k: float) -> torch.Tensor:
        ref = torch.where(
            self.rise_low.unsqueeze(1), 0.5 * (self.seat_point + self.feet_mid[:, :2]), self.hull_centroid
        )
        return torch.exp(-k * ((self.cop - ref) ** 2).sum(dim=1))

    def _reward_pitch_rate(self) -> torch.Tensor:
        wy = self.gyro[:, 1]
        return wy * wy.abs()

    # ------------------------------------------------------------------------------------------ rewards: standing
    def _reward_head_height_stand(self, k: float) -> torch.Tensor:
        return torch.exp(-k * (self.head_height - self.cfg.rise.h_stand) ** 2)

    def _reward_torso_pitch(self, k: float) -> torch.Tensor:
        return torch.exp(-k * self.trunk_pitch**2)

    def _reward_pelvis_pitch(self, k: float) -> torch.Tensor:
        _, pitch, _ = qmath.quat_to_euler_xyz(self.sim.xquat[:, self.root_body])
        return torch.exp(-k * pitch**2)

    def _reward_zmp(self, k: float) -> torch.Tensor:
        return torch.exp(-k * ((self.cop - self.hull_centroid) ** 2).sum(dim=1))

    def _reward_pose(self, k: float) -> torch.Tensor:
        return torch.exp(-k * ((self.dof_pos - self.q_ref) ** 2).sum(dim=1))

    def _reward_joint_pose(self, k: float, joints: str | Sequence[str]) -> torch.Tensor:
        """`pose` over the `joints` alone: the sum over all 29 is large enough that exp(-10 x) is flat, and an arm
        drifting to its stop over 30 s of standing changes it little."""
        return torch.exp(-k * (((self.dof_pos - self.q_ref) ** 2) * self.joint_mask(joints)).sum(dim=1))

    def _reward_pitch_damp(self, k: float) -> torch.Tensor:
        return torch.exp(-k * self.gyro[:, 1] ** 2)

    def _reward_com_velocity(self, k: float) -> torch.Tensor:
        return torch.exp(-k * (self.com_vel[:, :2] ** 2).sum(dim=1))
