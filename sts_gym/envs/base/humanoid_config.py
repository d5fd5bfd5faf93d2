"""Configuration of a generic PD-controlled humanoid task and its PPO runner (legged_gym-style nesting)."""

from __future__ import annotations

from sts_gym.envs.base.base_config import BaseConfig
from sts_gym.envs.base.terms import TerminationTerm


class HumanoidCfg(BaseConfig):
    seed = 1
    ablation: str | None = None
    ablations: tuple[str, ...] = ()

    def apply_ablation(self, name: str | None) -> None:
        """Switch off one component of the method (a task's config defines which); None = the full method."""
        if name is not None:
            raise ValueError(f"this task defines no ablations (asked for {name!r})")

    class env:
        num_envs = 4096
        episode_length_s = 40.0
        num_actions: int | None = None  # the robot's actuated joints

    class asset:
        """The robot: a task config copies these from a robot description (sts_gym/robots/, e.g. g1.py). Each is
        required; the env names the first one left unset when it is built (sts_gym/envs/base/terms.py)."""

        scene_xml: str | None = None  # "{STS_GYM_ROOT}/..." is filled in
        joint_names: list[str] = []  # actuated joints, policy order = the model's actuator order
        root_body: str | None = None
        torso_body: str | None = None
        head_site: str | None = None
        gyro_sensor: str | None = None
        acc_sensor: str | None = None
        foot_bodies: list[str] = []
        # "model": the model file's foot collision geoms; else a name in foot_contact_sets, whose spheres replace
        # them when the model is loaded (sts_gym/robots/foot_contacts.py).
        foot_contacts = "model"
        foot_contact_sets: dict[str, dict] = {}

    class control:
        # u = clip(q + a * action_scale * beta_max, q_min + m, q_max - m); tau = kp (u - q) - kd qdot in the physics
        action_scale: list[float] = []
        # {joint name: rad per unit action} in place of those joints' action_scale entries, e.g.
        # --set "control.action_scale_by_joint={'waist_pitch_joint': 0.06}"
        action_scale_by_joint: dict[str, float] = {}
        kp: list[float] = []
        kd: list[float] = []
        joint_armature: float | None = None  # on every actuated joint; None keeps the model file's
        joint_frictionloss: float | None = None
        clip_actions = 1.0
        # m (rad): PD targets stop this far inside each joint's range. A target on the limit itself rests the
        # joint on MuJoCo's soft limit constraint, which only pushes back after some penetration.
        target_limit_margin = 0.0

    class termination:
        class terms:
            """One `TerminationTerm(params={...})` per check (sts_gym/envs/base/terms.py), bound to the env's
            `_terminate_<name>`; None turns an inherited one off. The defaults suit a humanoid that starts
            upright; a task's own failures may also come from its `task_terminations` hook."""

            com_height_below = TerminationTerm(params={"z": 0.35})  # m, the whole-body COM
            abs_roll_above = TerminationTerm(params={"angle": 0.5})  # rad, trunk
            abs_pitch_above = TerminationTerm(params={"angle": 1.0})  # rad, trunk

    class observations:
        # The policy observation: the env's `_obs_<name>` terms, concatenated in this order. Humanoid's terms:
        # gravity (projected, trunk frame), gyro, acc (trunk IMU), dof_pos, dof_vel, actions (the last action),
        # beta_max (the action-scale factor).
        policy = ["gravity", "gyro", "acc", "dof_pos", "dof_vel", "actions"]
        # The critic sees the policy terms (without their noise), then these `_obs_<name>` terms (privileged).
        critic_extra: list[str] = []

    class rewards:
        class terms:
            """One `RewardTerm(weight, stage=..., params={...})` per term (sts_gym/envs/base/rewards.py), named after
            the env's `_reward_<name>` method, which gets `params` as keyword arguments; `stage` is one of the
            env's `reward_stages` ("common": every step)."""

        scale_by_dt = False  # the paper's weights are per control step
        clip_total_below_zero = False
        # Running return-based reward scaling (RunningReturnScaler): the reward over the running std of the
        # discounted return, clipped; its statistics are part of the env state in every checkpoint.
        normalize = False
        normalize_gamma = 0.99
        normalize_clip = 10.0

    class normalization:
        clip_observations = 100.0

    class noise:
        add_noise = False
        scale = 1.0

        class scales:
            """Uniform noise amplitude per entry of each policy observation term, by term name (0 if not set)."""

            gravity = 0.05
            gyro = 0.2
            acc = 0.5
            dof_pos = 0.01
            dof_vel = 1.5

    class sim:
        backend = "warp"  # or "mujoco": MuJoCo's C simulator on the CPU (sim-to-sim checks)
        # train.py on the CPU uses this backend instead (None: `backend`). MuJoCo C steps 4-5x faster there than
        # Warp's CPU device, and it is what the paper trained in; `--set sim.backend='warp'` keeps Warp.
        train_backend_cpu = "mujoco"
        dt = 0.002
        substeps = 10  # policy at 1 / (dt * substeps) = 50 Hz
        nconmax = 48
        njmax = 192
        use_cuda_graph = True  # MuJoCo Warp on CUDA: the physics substeps as one graph
        # MuJoCo Warp on CUDA: the whole device part of env.step (PD targets, assist, physics, rewards, curriculum,
        # resets, observations) as one graph, after a few eager steps; off, or on CPU / MuJoCo C: eager.
        capture_env_step = False
        capture_warmup_steps = 3
        overflow_check_interval = 24  # control steps between host-side buffer checks


class HumanoidCfgPPO(BaseConfig):
    seed = 1
    runner_class_name = "sts_gym.utils.runner:StsRunner"

    class runner:
        num_steps_per_env = 24
        max_iterations = 1500
        save_interval = 50
        experiment_name = "humanoid"
        run_name = ""
        resume = False
        load_run = -1
        checkpoint = -1
        logger = "tensorboard"
        check_for_nan = True

    obs_groups = {"actor": ["policy"], "critic": ["critic"]}

    class algorithm:
        class_name = "sts_gym.utils.ppo:DiagnosedPPO"  # rsl-rl's PPO, also logging Loss/kl and Loss/clip_fraction
        num_learning_epochs = 5
        num_mini_batches = 4
        clip_param = 0.2
        gamma = 0.99
        lam = 0.95
        value_loss_coef = 1.0
        entropy_coef = 0.005
        learning_rate = 1.0e-3
        max_grad_norm = 1.0
        use_clipped_value_loss = True
        schedule = "adaptive"
        desired_kl = 0.01
        # rsl-rl's symmetry extension, off: None. Declared so that --set train.algorithm.symmetry_cfg={...} has a
        # field to set (a dict of use_data_augmentation, use_mirror_loss, mirror_loss_coeff and
        # data_augmentation_func, e.g. "sts_gym.tasks.g1_sts.symmetry:mirror_g1_sts" for g1_sts).
        symmetry_cfg: dict | None = None

    class actor:
        class_name = "MLPModel"
        hidden_dims = [512, 256, 128]
        activation = "elu"
        obs_normalization = True

        class distribution_cfg:
            class_name = "GaussianDistribution"
            init_std = 0.8
            std_type = "scalar"

    class critic:
        class_name = "MLPModel"
        hidden_dims = [512, 256, 128]
        activation = "elu"
        obs_normalization = True
