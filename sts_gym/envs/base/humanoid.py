"""A generic PD-controlled humanoid on the batched simulator.

PD targets (the paper's Eq. 2-3), observation terms (`cfg.observations.policy`, each an `_obs_<name>` method),
termination terms (one `TerminationTerm` each in `cfg.termination.terms`, bound to a `_terminate_<name>` method),
reward terms (one `RewardTerm` each in `cfg.rewards.terms`, bound to a `_reward_<name>` method and gated per env by
its stage), the running return scaler, masked resets, and one `post_physics_step` where termination, rewards,
curricula, resets and observations happen in that order. Nothing in `step()` syncs with the host or loops over envs.

A world given a NaN/inf action, or whose joint state turns NaN/inf, is terminated and reset in that step with a
reward of 0 (`nonfinite_buf`, counted in `Diagnostics/nonfinite_resets`), so training goes on with the others;
`NonFiniteWatch` (sts_gym/envs/base/rollout_checks.py) turns such a world into an error for evaluations and
rollouts.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
import torch
from tensordict import TensorDict

from sts_gym.envs.base.base_task import BaseTask
from sts_gym.envs.base.rewards import RunningReturnScaler, bind_reward_terms
from sts_gym.envs.base.rollout_checks import UnsupportedEvaluationOption
from sts_gym.envs.base.terms import (
    TaskConfigError,
    bind_observation_terms,
    bind_termination_terms,
    check_noise_scales,
    check_robot_fields,
    match_joints,
)
from sts_gym.robots.foot_contacts import FootContactError, FootSpheres, load_with_foot_spheres
from sts_gym.sim.ids import body_id, joint_dof_adr, joint_qpos_adr, sensor_slice, site_id
from sts_gym.utils import math as qmath
from sts_gym.utils.actuation import action_scales

GRAVITY = 9.81


class Humanoid(BaseTask):
    # The stages a reward term may name (RewardTerm.stage). A task that declares more than "common" sets
    # `self.stage_gates`, (N, len(reward_stages)) 0/1 in this order, in its compute_derived.
    reward_stages: tuple[str, ...] = ("common",)
    # The keyword options a task's `set_evaluation_mode` takes beyond the base's (none); play.py checks a task flag
    # against them before it builds the env, so that a flag of another task is one clear error.
    evaluation_options: tuple[str, ...] = ()

    def __init__(self, cfg, device: str, headless: bool = True):
        # Checked before the model is compiled, so that an unset robot field or a misnamed term, stage or
        # parameter fails at once.
        check_robot_fields(cfg)
        self.reward_bindings = bind_reward_terms(self, cfg.rewards, self.reward_stages)
        for name, patterns in self._joint_selecting_terms():
            match_joints(patterns, cfg.asset.joint_names, f"cfg.rewards.terms.{name}.params.joints")
        self.termination_functions = bind_termination_terms(self, cfg.termination)
        self.policy_terms = bind_observation_terms(self, cfg.observations.policy, "cfg.observations.policy")
        self.critic_extra_terms = bind_observation_terms(
            self, cfg.observations.critic_extra, "cfg.observations.critic_extra", allow_empty=True
        )
        check_noise_scales(self, cfg.noise.scales)
        super().__init__(cfg, device, headless)
        self._init_indices()
        for _, patterns in self._joint_selecting_terms():
            self.joint_mask(patterns)  # made now: a host-to-device copy inside a CUDA graph capture would fail it
        self._init_buffers()
        self._prepare_reward_functions()

    # ------------------------------------------------------------------------------------------ set-up
    def compile_scene(self, path: Path) -> mujoco.MjModel:
        """The scene, with cfg.asset.foot_contacts' spheres on the feet unless it is "model". `scene_file_model` is
        the robot the pose library was made for and is checked against: the model as the file compiles it (the env's
        own model when the feet are the file's)."""
        a = self.cfg.asset
        choice = getattr(a, "foot_contacts", "model")
        if choice == "model":
            self.scene_file_model = super().compile_scene(path)
            return self.scene_file_model
        sets = getattr(a, "foot_contact_sets", {}) or {}
        if choice not in sets:
            raise TaskConfigError(
                f"cfg.asset.foot_contacts = {choice!r} names no foot contact set; known: {', '.join(['model', *sets])}"
            )
        try:
            mjm, self.scene_file_model = load_with_foot_spheres(
                path, list(a.foot_bodies), FootSpheres.from_config(choice, sets[choice])
            )
        except FootContactError as e:
            raise TaskConfigError(f"cfg.asset.foot_contacts = {choice!r}: {e}") from None
        return mjm

    def configure_model(self, mjm) -> None:
        ctrl = self.cfg.control
        nu = mjm.nu
        for name, values in (("action_scale", ctrl.action_scale), ("kp", ctrl.kp), ("kd", ctrl.kd)):
            if len(values) != nu:
                raise ValueError(f"cfg.control.{name} has {len(values)} entries; the model has {nu} actuators")
        kp, kd = np.asarray(ctrl.kp, dtype=float), np.asarray(ctrl.kd, dtype=float)
        # MuJoCo position actuator: force = kp * ctrl - kp * q - kv * qdot, clamped to the model's forcerange.
        mjm.actuator_gainprm[:, 0] = kp
        mjm.actuator_biasprm[:, 1] = -kp
        mjm.actuator_biasprm[:, 2] = -kd
        dofs = mjm.jnt_dofadr[mjm.actuator_trnid[:, 0]]
        for field, value in (
            ("dof_armature", getattr(ctrl, "joint_armature", None)),
            ("dof_frictionloss", getattr(ctrl, "joint_frictionloss", None)),
        ):
            if value is not None:  # None keeps the model file's values
                if not value >= 0:
                    raise ValueError(
                        f"cfg.control.joint_{field.removeprefix('dof_')} must be >= 0 or None, got {value}"
                    )
                getattr(mjm, field)[dofs] = float(value)
        if getattr(ctrl, "joint_armature", None) is not None:
            # The compiler derived the constraint scaling (dof_invweight0, body_invweight0: the regularisation of
            # contacts and joint limits) and the joint-space inertia at qpos0 (dof_M0) from the file's armature:
            # recompute them for the armature simulated. mj_setConst leaves stat.meaninertia (the solver's
            # tolerance scale), which the compiler sets to the mean of dof_M0.
            mujoco.mj_setConst(mjm, mujoco.MjData(mjm))
            mjm.stat.meaninertia = float(mjm.dof_M0.mean())

    def _init_indices(self) -> None:
        mjm, a, dev = self.mj_model, self.cfg.asset, self.device
        names = list(a.joint_names)
        if len(names) != self.num_actions:
            raise ValueError(
                f"cfg.asset.joint_names has {len(names)} joints, cfg.env.num_actions is {self.num_actions}"
            )
        act_joints = [mjm.joint(int(mjm.actuator_trnid[i, 0])).name for i in range(mjm.nu)]
        if act_joints != names:
            raise ValueError("the model's actuators must drive cfg.asset.joint_names in the same order")
        self.joint_names = names
        self._joint_masks: dict[tuple[str, ...], torch.Tensor] = {}
        self.qpos_idx = torch.as_tensor(joint_qpos_adr(mjm, names), device=dev)
        self.dof_idx = torch.as_tensor(joint_dof_adr(mjm, names), device=dev)
        jnt_ids = [mjm.joint(n).id for n in names]
        self.q_low = torch.as_tensor(mjm.jnt_range[jnt_ids, 0], dtype=torch.float32, device=dev)
        self.q_high = torch.as_tensor(mjm.jnt_range[jnt_ids, 1], dtype=torch.float32, device=dev)
        margin = float(self.cfg.control.target_limit_margin)
        narrowest = float((self.q_high - self.q_low).min())
        if not 0.0 <= margin < narrowest / 2:
            raise ValueError(
                f"cfg.control.target_limit_margin must be in [0, {narrowest / 2:.4f}) rad (half the "
                f"narrowest joint range), got {margin}"
            )
        self.target_low, self.target_high = self.q_low + margin, self.q_high - margin
        self.torque_limits = torch.as_tensor(mjm.actuator_forcerange[:, 1], dtype=torch.float32, device=dev)
        self.kp = torch.as_tensor(self.cfg.control.kp, dtype=torch.float32, device=dev)
        self.kd = torch.as_tensor(self.cfg.control.kd, dtype=torch.float32, device=dev)
        try:
            scales = action_scales(self.cfg.control.action_scale, self.cfg.control.action_scale_by_joint, names)
        except ValueError as e:
            raise TaskConfigError(f"cfg.control.action_scale_by_joint {e}") from None
        self.action_scale = torch.as_tensor(scales, dtype=torch.float32, device=dev)
        self.root_body = body_id(mjm, a.root_body)
        self.torso_body = body_id(mjm, a.torso_body)
        self.foot_bodies = torch.tensor([body_id(mjm, b) for b in a.foot_bodies], device=dev)  # an index on the device
        self.head_site = site_id(mjm, a.head_site)
        self.gyro_slice = sensor_slice(mjm, a.gyro_sensor)
        self.acc_slice = sensor_slice(mjm, a.acc_sensor)
        imu_site = int(mjm.sensor_objid[mjm.sensor(a.acc_sensor).id])
        self.imu_site = imu_site

    def _init_buffers(self) -> None:
        n, na, dev = self.num_envs, self.num_actions, self.device
        self.actions = torch.zeros(n, na, device=dev)
        # How far each raw action lies past the clip; filled only while a term reads it (`action_excess`).
        self.action_excess = torch.zeros(n, na, device=dev)
        self.last_actions = torch.zeros(n, na, device=dev)
        self.last_last_actions = torch.zeros(n, na, device=dev)
        self.targets = torch.zeros(n, na, device=dev)
        self.torques_cmd = torch.zeros(n, na, device=dev)  # unclipped PD torque at the start of the control step
        self.beta_max = torch.ones(n, device=dev)
        # Per-env time-out in control steps, at most max_episode_length: a task may shorten it per env at reset.
        self.episode_limit = torch.full((n,), self.max_episode_length, dtype=torch.long, device=dev)
        self.terminated_buf = torch.zeros(n, dtype=torch.bool, device=dev)
        self.nonfinite_buf = torch.zeros(n, dtype=torch.bool, device=dev)  # NaN/inf action or joint state this step
        self._nonfinite_action = torch.zeros(n, dtype=torch.bool, device=dev)
        self._nonfinite_resets_since_log = torch.zeros((), device=dev)
        self.just_reset = torch.ones(n, dtype=torch.bool, device=dev)
        self.com_prev = torch.zeros(n, 3, device=dev)
        self.head_prev = torch.zeros(n, device=dev)
        self.obs_noise_scale: torch.Tensor | None = None  # per policy entry, on the first observation
        self.step_observers: list = []  # callables(env) run every step after the rewards, before resets
        self.evaluation = False  # set by set_evaluation_mode

    # ------------------------------------------------------------------------------------------ evaluation
    def set_evaluation_mode(self, **task_options: Any) -> None:
        """Evaluation (play.py, evaluate.py): no observation noise, `self.evaluation` set.

        A task extends it with its own keyword options, named in `evaluation_options` (G1Sts: no assist, beta_max as
        loaded, fixed lanes; G1Stand: pushes of one fixed force or none); here any option is an error.
        """
        unknown = sorted(set(task_options) - set(self.evaluation_options))
        if unknown:
            raise UnsupportedEvaluationOption(
                f"{type(self).__name__} has no evaluation option {', '.join(unknown)} "
                f"(it takes: {', '.join(self.evaluation_options) or 'none'})"
            )
        self.evaluation = True
        self.cfg.noise.add_noise = False

    def evaluation_label(self, i: int = 0) -> str:
        """What a rollout's summary says of world i's evaluation set-up, for a task to fill in; "" here."""
        return ""

    # ------------------------------------------------------------------------------------------ state views
    @property
    def dof_pos(self) -> torch.Tensor:
        return self.sim.qpos[:, self.qpos_idx]

    @property
    def dof_vel(self) -> torch.Tensor:
        return self.sim.qvel[:, self.dof_idx]

    @property
    def torso_quat(self) -> torch.Tensor:
        return self.sim.xquat[:, self.torso_body]

    @property
    def applied_torques(self) -> torch.Tensor:
        return self.sim.actuator_force

    def compute_derived(self, contacts: bool = True) -> None:
        """Quantities every later stage reads, computed once per step.

        `contacts=False` after a reset: only what kinematics refreshed (positions, orientations); contact and
        sensor quantities of the reset envs are stale until their first physics step.
        """
        self.com = self.sim.subtree_com[:, self.root_body]
        self.com_vel = (self.com - self.com_prev) / self.dt
        self.head_height = self.sim.site_xpos[:, self.head_site, 2]
        self.head_delta = self.head_height - self.head_prev
        roll, pitch, _ = qmath.quat_to_euler_xyz(self.torso_quat)
        self.trunk_roll, self.trunk_pitch = roll, pitch
        self.trunk_tilt = qmath.tilt_angle(self.torso_quat)
        self.gyro = self.sim.sensordata[:, self.gyro_slice]

    # ------------------------------------------------------------------------------------------ stepping
    def pre_physics_step(self, actions: torch.Tensor) -> None:
        clip = self.cfg.control.clip_actions
        self.last_last_actions.copy_(self.last_actions)
        self.last_actions.copy_(self.actions)
        # clamp keeps NaN: zero it here so the physics stays finite; check_termination resets the world.
        self._nonfinite_action = ~torch.isfinite(actions).all(dim=1)
        finite = actions.nan_to_num(nan=0.0, posinf=clip, neginf=-clip)
        self.actions.copy_(finite.clamp(-clip, clip))
        if self._track_action_excess:
            self.action_excess.copy_((finite.abs() - clip).clamp(min=0.0))
        q, qd = self.dof_pos, self.dof_vel
        step = self.actions * self.action_scale * self.beta_max.unsqueeze(1)
        self.targets = torch.clamp(q + step, self.target_low, self.target_high)
        self.torques_cmd = self.kp * (self.targets - q) - self.kd * qd
        self.sim.ctrl.copy_(self.targets)
        self.apply_external_forces()

    def apply_external_forces(self) -> None:
        """Hook: write xfrc_applied (e.g. an assist force) before the physics runs."""

    def post_physics_step(self) -> None:
        self.episode_length_buf += 1
        self.compute_derived()
        self.check_termination()
        self.compute_reward()
        for observe in self.step_observers:  # e.g. the evaluator, which must see finished episodes pre-reset
            observe(self)
        self.update_curriculum()
        self.reset_idx(self.reset_buf)
        self.compute_observations()
        self.com_prev.copy_(self.com)
        self.head_prev.copy_(self.head_height)

    def host_step(self) -> None:
        """Host part of a step: the time-outs for rsl-rl, the episode log once per `cfg.env.log_interval` steps."""
        super().host_step()
        self.extras["time_outs"] = self.time_out_buf
        interval = getattr(self.cfg.env, "log_interval", 24)
        self.extras["log"] = self.publish_episode_log() if self.common_step_counter % interval == 0 else {}

    def check_termination(self) -> None:
        finite_state = torch.isfinite(self.sim.qpos).all(dim=1) & torch.isfinite(self.sim.qvel).all(dim=1)
        self.nonfinite_buf = ~finite_state | self._nonfinite_action
        self._nonfinite_resets_since_log += self.nonfinite_buf.sum()
        terminated = self.nonfinite_buf
        for check in self.termination_functions.values():
            terminated = terminated | check()
        self.terminated_buf = terminated
        task_failed = self.task_terminations()
        if task_failed is not None:
            self.terminated_buf = self.terminated_buf | task_failed
        self.time_out_buf = (self.episode_length_buf >= self.episode_limit) & ~self.nonfinite_buf
        task_ended = self.task_time_outs()
        if task_ended is not None:
            self.time_out_buf = self.time_out_buf | (task_ended & ~self.terminated_buf)
        self.reset_buf = self.terminated_buf | self.time_out_buf

    def _terminate_com_height_below(self, z: float) -> torch.Tensor:
        return self.com[:, 2] < z

    def _terminate_abs_roll_above(self, angle: float) -> torch.Tensor:
        return self.trunk_roll.abs() > angle

    def _terminate_abs_pitch_above(self, angle: float) -> torch.Tensor:
        return self.trunk_pitch.abs() > angle

    def task_terminations(self) -> torch.Tensor | None:
        """Hook: (N,) bool, the task's own failures this step (ended without bootstrapping); None = none."""
        return None

    def task_time_outs(self) -> torch.Tensor | None:
        """Hook: (N,) bool, episodes the task ends this step as time-outs (bootstrapped, like the episode limit),
        read after the terminations; None = none."""
        return None

    def finite_world_mean(self, x: torch.Tensor) -> torch.Tensor:
        """Mean of (N,) `x` over the worlds that are finite this step (one NaN world would make the mean NaN)."""
        finite = ~self.nonfinite_buf
        return torch.where(finite, x, 0.0).sum() / finite.sum().clamp(min=1)

    def update_curriculum(self) -> None:
        """Hook: curricula that read finished episodes (self.reset_buf) before they are reset."""

    # ------------------------------------------------------------------------------------------ resets
    def sample_reset_state(self, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(qpos, qvel) for every env; reset_idx uses the rows where mask is True."""
        qpos = torch.as_tensor(self.mj_model.qpos0, dtype=torch.float32, device=self.device)
        return qpos.expand(self.num_envs, -1), torch.zeros(self.num_envs, self.mj_model.nv, device=self.device)

    def reset_idx(self, mask: torch.Tensor) -> None:
        """Reset the envs where mask is True, on the device; other envs are untouched."""
        self.log_finished_episodes(mask)
        qpos, qvel = self.sample_reset_state(mask)
        self.sim.reset_worlds(mask, qpos, qvel)
        # Until the next pre_physics_step, the servos of a reset world hold its start pose (a forward() now sees
        # the pose held, not every joint driven towards zero).
        self.sim.ctrl.copy_(torch.where(mask.unsqueeze(1), qpos[:, self.qpos_idx], self.sim.ctrl))
        self.on_reset(mask)
        self.sim.kinematics()
        m1 = mask.unsqueeze(1)
        for buf in (self.actions, self.last_actions, self.last_last_actions):
            buf.masked_fill_(m1, 0.0)
        self.episode_length_buf.masked_fill_(mask, 0)
        self.just_reset = mask
        self.compute_derived(contacts=False)
        self.com_vel = torch.where(m1, 0.0, self.com_vel)  # an env just reset starts at rest
        self.com_prev = torch.where(m1, self.com, self.com_prev)
        self.head_prev = torch.where(mask, self.head_height, self.head_prev)

    def on_reset(self, mask: torch.Tensor) -> None:
        """Hook: per-world model fields and task state of the envs being reset (before kinematics)."""

    def randomise_episode_progress(self) -> None:
        """Desynchronise the episode ends: each env's step counter at a random point of its own episode.

        The runner calls this instead of rsl-rl's `init_at_random_ep_len`, which draws up to `max_episode_length`
        for every env and so ends at once the episodes of envs whose `episode_limit` is shorter.
        """
        draw = torch.rand(self.num_envs, device=self.device) * self.episode_limit
        self.episode_length_buf.copy_(draw.long().clamp(max=self.episode_limit - 1))

    def reset(self) -> TensorDict:
        all_envs = torch.ones(self.num_envs, dtype=torch.bool, device=self.device)
        self.compute_derived()  # reset_idx logs the state it replaces
        self.reset_idx(all_envs)
        self.compute_observations()
        self.com_prev.copy_(self.com)
        self.head_prev.copy_(self.head_height)
        return self.obs

    # ------------------------------------------------------------------------------------------ observations
    def imu_gyro(self) -> torch.Tensor:
        """Torso gyro; an env just reset starts at rest, so it reads zero rate."""
        gyro = self.sim.sensordata[:, self.gyro_slice]
        return torch.where(self.just_reset.unsqueeze(1), 0.0, gyro)

    def imu_acc(self) -> torch.Tensor:
        """Torso accelerometer; an env just reset starts at rest, so it reads gravity."""
        acc = self.sim.sensordata[:, self.acc_slice]
        site_rot = self.sim.site_xmat[:, self.imu_site].reshape(-1, 3, 3)
        acc_at_rest = GRAVITY * site_rot[:, 2, :]  # R^T (0, 0, g): the world z axis in the site frame
        return torch.where(self.just_reset.unsqueeze(1), acc_at_rest, acc)

    # Observation terms (cfg.observations.policy), each (N, k).
    def _obs_gravity(self) -> torch.Tensor:
        return qmath.projected_gravity(self.torso_quat)

    def _obs_gyro(self) -> torch.Tensor:
        return self.imu_gyro()

    def _obs_acc(self) -> torch.Tensor:
        return self.imu_acc()

    def _obs_dof_pos(self) -> torch.Tensor:
        return self.dof_pos

    def _obs_dof_vel(self) -> torch.Tensor:
        return self.dof_vel

    def _obs_actions(self) -> torch.Tensor:
        return self.actions

    def _obs_beta_max(self) -> torch.Tensor:
        return self.beta_max.unsqueeze(1)

    def _obs_head_height(self) -> torch.Tensor:
        return self.head_height.unsqueeze(1)

    def _obs_com_height(self) -> torch.Tensor:
        return self.com[:, 2:3]

    def _obs_com_vel(self) -> torch.Tensor:
        return self.com_vel

    def policy_observations(self) -> torch.Tensor:
        """The terms of cfg.observations.policy, concatenated in order (g1_sts: the paper's 97-D vector)."""
        parts = [term() for _, term in self.policy_terms]
        if self.obs_noise_scale is None:
            self.obs_noise_scale = self._noise_scale_vec([p.shape[1] for p in parts])
        return torch.cat(parts, dim=1)

    def privileged_observations(self) -> torch.Tensor:
        """The terms of cfg.observations.critic_extra, concatenated in order: the critic's inputs beyond the
        policy's ((N, 0) when there are none)."""
        if not self.critic_extra_terms:
            return torch.zeros(self.num_envs, 0, device=self.device)
        return torch.cat([term() for _, term in self.critic_extra_terms], dim=1)

    def _noise_scale_vec(self, widths: list[int]) -> torch.Tensor:
        s = self.cfg.noise.scales
        values = [float(getattr(s, name, 0.0)) for name, _ in self.policy_terms]
        vec = torch.tensor([v for v, w in zip(values, widths) for _ in range(w)], device=self.device)
        return vec * self.cfg.noise.scale

    def compute_observations(self) -> None:
        policy = self.policy_observations()
        critic = torch.cat((policy, self.privileged_observations()), dim=1)
        if self.cfg.noise.add_noise:
            policy = policy + (2 * torch.rand_like(policy) - 1) * self.obs_noise_scale
        clip = self.cfg.normalization.clip_observations
        # A world reset after a non-finite step keeps that step's contact readings until its next physics step.
        policy, critic = policy.nan_to_num(nan=0.0), critic.nan_to_num(nan=0.0)
        self.obs = TensorDict(
            {"policy": policy.clamp(-clip, clip), "critic": critic.clamp(-clip, clip)},
            batch_size=[self.num_envs],
            device=self.device,
        )

    # ------------------------------------------------------------------------------------------ rewards
    def _prepare_reward_functions(self) -> None:
        """The terms of cfg.rewards.terms with a non-zero weight, in name order, and the return scaler."""
        rw, n, dev = self.cfg.rewards, self.num_envs, self.device
        active = {k: b for k, b in self.reward_bindings.items() if b.spec.weight != 0}
        weights = {k: float(b.spec.weight) for k, b in active.items()}
        if rw.scale_by_dt:
            weights = {k: v * self.dt for k, v in weights.items()}
        self.reward_weights = weights  # per term, as applied (times dt with scale_by_dt)
        self.reward_names = list(weights)
        self.reward_functions = {k: b.function for k, b in active.items()}
        self.reward_stage = {k: b.spec.stage for k, b in active.items()}
        self._track_action_excess = "action_excess" in weights
        self._weight_vec = torch.tensor([weights[k] for k in self.reward_names], device=dev)
        self._stage_idx = torch.tensor(
            [self.reward_stages.index(self.reward_stage[k]) for k in self.reward_names], dtype=torch.long, device=dev
        )
        self.stage_gates = torch.ones(n, len(self.reward_stages), device=dev)
        self.reward_scaler = (
            RunningReturnScaler(n, dev, rw.normalize_gamma, rw.normalize_clip) if rw.normalize else None
        )
        # (N, K) per-term episode sums, one column per term, summed in one op per step.
        self.episode_sums = torch.zeros(n, len(weights), device=dev)
        self._finished = torch.zeros(len(weights), device=dev)
        self._finished_count = torch.zeros((), device=dev)

    @property
    def stage_mask(self) -> dict[str, torch.Tensor]:
        """Per-env 0/1 weight of each of `reward_stages`, by name."""
        return dict(zip(self.reward_stages, self.stage_gates.unbind(dim=1)))

    def reward_gates(self) -> torch.Tensor | None:
        """(N, K) per-env 0/1 gates of the terms in `reward_names` order, from their stages; None: one stage."""
        if len(self.reward_stages) == 1:
            return None
        if self.stage_gates.shape != (self.num_envs, len(self.reward_stages)):
            raise RuntimeError(
                f"{type(self).__name__}.stage_gates is {tuple(self.stage_gates.shape)}; it must be "
                f"(num_envs, {len(self.reward_stages)}), one column per stage of {self.reward_stages}"
            )
        return self.stage_gates[:, self._stage_idx]

    def compute_reward(self) -> None:
        terms = torch.stack([fn() for fn in self.reward_functions.values()], dim=1) * self._weight_vec
        gates = self.reward_gates()
        if gates is not None:
            terms = terms * gates
        # A non-finite world earns 0: its NaN would reach the episode sums of every world (through the logged
        # matrix product) and rsl-rl's NaN check.
        terms = torch.where(self.nonfinite_buf.unsqueeze(1), 0.0, terms)
        self.reward_terms = terms
        self.rew_buf = terms.sum(dim=1)
        self.episode_sums += terms
        if self.cfg.rewards.clip_total_below_zero:
            self.rew_buf.clamp_(min=0.0)
        self.rew_buf = self.transform_reward(self.rew_buf)

    def transform_reward(self, rew: torch.Tensor) -> torch.Tensor:
        """The return scaler (cfg.rewards.normalize), if on."""
        if self.reward_scaler is None:
            return rew
        return self.reward_scaler(rew, self.reset_buf)

    def log_finished_episodes(self, mask: torch.Tensor) -> None:
        """Add the per-term episode sums of the episodes finishing now to the window `publish_episode_log` reads."""
        w = mask.float()
        self._finished_count += w.sum()
        self._finished += w @ self.episode_sums
        self.episode_sums.masked_fill_(mask.unsqueeze(1), 0.0)

    def publish_episode_log(self) -> dict[str, torch.Tensor]:
        """The window's per-term episode means and `step_log()`, as device scalars, and a fresh window.

        rsl-rl averages every `extras["log"]` entry it sees in an iteration, so the window mean is published once
        per `cfg.env.log_interval` steps (no host sync to ask whether an env finished), outside the captured step.
        """
        log = self.step_log()
        per_term = self._finished / self._finished_count.clamp(min=1.0) / self.cfg.env.episode_length_s
        for i, name in enumerate(self.reward_names):
            log[f"Episode/rew_{name}"] = per_term[i]
        log["Episode/num_finished"] = self._finished_count.clone()
        log["Diagnostics/nonfinite_resets"] = self._nonfinite_resets_since_log.clone()  # since the last publication
        self._nonfinite_resets_since_log.zero_()
        self._finished.zero_()
        self._finished_count.zero_()
        return log

    def step_log(self) -> dict[str, torch.Tensor]:
        """Hook: device scalars published once per `cfg.env.log_interval` steps (a snapshot at the end of that step,
        after its resets)."""
        return {}

    # ------------------------------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict:
        """What a resumed run needs to continue where this one stopped (here: the reward scaler)."""
        return {} if self.reward_scaler is None else {"reward_scaler": self.reward_scaler.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        if self.reward_scaler is not None and "reward_scaler" in state:
            self.reward_scaler.load_state_dict(state["reward_scaler"])

    # ------------------------------------------------------------------------------------------ generic terms
    def _reward_survival(self) -> torch.Tensor:
        return torch.ones(self.num_envs, device=self.device)

    def _reward_termination(self) -> torch.Tensor:
        return self.terminated_buf.float()

    def _reward_joint_limits(self, margin: float, joints: str | Sequence[str] = ".*") -> torch.Tensor:
        """Sum over the `joints` (regular expressions a name must match in full) of how far (rad) each is past its
        range shrunk by `margin` on both sides (legged_gym's dof_pos_limits): a joint that rests on its stop is
        past the range itself, by MuJoCo's soft limit."""
        q = self.dof_pos  # a gather from qpos each time it is read
        below = (self.q_low + margin - q).clamp(min=0.0)
        above = (q - (self.q_high - margin)).clamp(min=0.0)
        return ((below + above) * self.joint_mask(joints)).sum(dim=1)

    def _reward_action_excess(self, joints: str | Sequence[str] = ".*") -> torch.Tensor:
        """Sum over the `joints` of the squared amount by which the policy's raw action lies past
        `control.clip_actions`. A Gaussian policy whose mean sits past the clip has its exploration noise clipped
        away, so it can hold a joint at the edge of its reach at no cost in noise (or in action rate); this prices
        that. A non-finite action counts as on the clip (the world is reset anyway)."""
        return (self.action_excess.square() * self.joint_mask(joints)).sum(dim=1)

    def _joint_selecting_terms(self) -> list[tuple[str, str | Sequence[str]]]:
        """(term name, its `joints` parameter) of each reward term that selects joints by name."""
        return [
            (name, term.spec.params["joints"])
            for name, term in self.reward_bindings.items()
            if "joints" in term.spec.params
        ]

    def joint_mask(self, patterns: str | Sequence[str]) -> torch.Tensor:
        """(num_actions,) 1.0 where the joint's name matches one of `patterns` in full, else 0.0; cached."""
        key = (patterns,) if isinstance(patterns, str) else tuple(patterns)
        mask = self._joint_masks.get(key)
        if mask is None:
            hits = match_joints(key, self.joint_names, "joint patterns")
            mask = self._joint_masks[key] = torch.tensor(hits, dtype=torch.float32, device=self.device)
        return mask
