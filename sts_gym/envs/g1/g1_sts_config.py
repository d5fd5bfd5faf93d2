"""G1 sit-to-stand: the paper's Tables 1 and 2 as configuration."""

from __future__ import annotations

from sts_gym.envs.base.humanoid_config import HumanoidCfg, HumanoidCfgPPO

G1_JOINTS = [
    *(f"left_{j}_joint" for j in ("hip_pitch", "hip_roll", "hip_yaw", "knee", "ankle_pitch", "ankle_roll")),
    *(f"right_{j}_joint" for j in ("hip_pitch", "hip_roll", "hip_yaw", "knee", "ankle_pitch", "ankle_roll")),
    "waist_yaw_joint",
    "waist_roll_joint",
    "waist_pitch_joint",
    *(f"left_{j}_joint" for j in ("shoulder_pitch", "shoulder_roll", "shoulder_yaw", "elbow", "wrist_roll",
                                   "wrist_pitch", "wrist_yaw")),
    *(f"right_{j}_joint" for j in ("shoulder_pitch", "shoulder_roll", "shoulder_yaw", "elbow", "wrist_roll",
                                    "wrist_pitch", "wrist_yaw")),
]

# Per-step action scale s (rad per unit action, before beta_max), from the paper's released evaluation package.
_LEG_SCALE = [0.2, 0.04, 0.04, 0.25, 0.12, 0.03]
_WAIST_SCALE = [0.03, 0.03, 0.03]
_ARM_SCALE = [0.04, 0.03, 0.03, 0.15, 0.02, 0.02, 0.02]
# Unitree's published MuJoCo deployment gains (kp N m/rad, kd N m s/rad).
_LEG_KP, _LEG_KD = [100, 100, 100, 150, 40, 40], [2, 2, 2, 4, 2, 2]
_WAIST_KP, _WAIST_KD = [150, 150, 150], [3, 3, 3]
_ARM_KP, _ARM_KD = [100, 100, 50, 50, 20, 20, 20], [2, 2, 2, 2, 1, 1, 1]


class G1StsCfg(HumanoidCfg):
    class env(HumanoidCfg.env):
        num_envs = 16384  # the fastest training of 4096 / 8192 / 16384 on an H100 (README, Performance)
        episode_length_s = 40.0  # 2000 steps at 50 Hz
        log_interval = 24  # steps between published episode statistics (one rsl-rl rollout)

    class asset(HumanoidCfg.asset):
        joint_names = G1_JOINTS
        seat_geom = "seat"
        pelvis_touch_sensor = "pelvis_touch"
        # Touch zones, 4 per foot at the sole corners, in the order left (toe-l, toe-r, heel-l, heel-r), right.
        foot_touch_sensors = [
            f"{side}_{x}_{y}_touch" for side in ("left", "right") for x in ("toe", "heel") for y in ("left", "right")
        ]
        foot_sites = ["left_foot", "right_foot"]
        pose_library = "{STS_GYM_ROOT}/resources/robots/g1/poses/g1_sts_poses.npz"

    class control(HumanoidCfg.control):
        action_scale = _LEG_SCALE * 2 + _WAIST_SCALE + _ARM_SCALE * 2
        kp = _LEG_KP * 2 + _WAIST_KP + _ARM_KP * 2
        kd = _LEG_KD * 2 + _WAIST_KD + _ARM_KD * 2

    class termination(HumanoidCfg.termination):
        com_z_below = 0.35
        abs_roll_above = 0.5
        abs_pitch_above = 1.0

    class rise:
        """Rise fraction rho = (h_head - h0) / max(h_stand - h0, eps) and its stage boundaries."""

        h_stand = 1.3236
        eps = 1e-3
        low_below = 0.1  # rise-low: rho < 0.1
        standing_from = 0.8  # standing: rho >= 0.8; rise-mid in between
        use_rise_fraction = True  # False: the rise_frac_off ablation (absolute head-height thresholds)

    class assist:
        """Vertical upward pelvis force F_max (decays with the curriculum)."""

        enabled = True

    class curriculum:
        """Table 1 and the behavioural gate of Sec. 2.2."""

        f_max_init = 200.0
        f_max_step = 20.0
        f_max_min = 0.0
        beta_init = 1.0
        beta_step = 0.02
        beta_min = 0.6  # the paper's released checkpoint stopped at beta_max = 0.6
        window = 35  # completed episodes
        pass_fraction = 0.6
        gate_rise_fraction = 0.85  # gate = h0(lane 0) + 85% of the lane-0 rise
        final_steps = 50
        # "if F_max > f_above, these lanes", top-down (Table 1)
        lane_table = [
            (100.0, [0]),
            (80.0, [0, 1]),
            (60.0, [0, 1, 2, 3]),
            (40.0, [0, 1, 2, 3, 4, 5]),
            (20.0, [0, 1, 2, 3, 4, 5, 6, 7]),
            (-1.0e9, [1, 2, 3, 4, 5, 6, 7]),
        ]
        schedule = True  # False: the schedule_off ablation (all lanes from the start, assist decay kept)
        # Only episodes begun after the last pass count for the next (see AssistCurriculum): without it, thousands
        # of envs pass the gate again and again within seconds on episodes started under the stronger assist.
        fresh_episodes_only = True

    class rewards(HumanoidCfg.rewards):
        normalize = True  # running return-based reward scaling (the paper trains with reward normalisation)
        normalize_gamma = 0.99
        normalize_clip = 10.0
        symmetry_joints = "legs"  # arm joints start randomised; mirroring them would fight the pose library

        class stages:
            """Which stage gates each term: common, rising (rho < 0.8), rise_low (rho < 0.1), standing."""

            roll = "common"
            waist_yaw = "common"
            foot_contact = "common"
            spin = "common"
            symmetry = "common"
            ankle_flat = "common"
            survival = "common"
            smoothness = "common"
            anti_brace = "common"
            progress = "rising"
            head_height_rise = "rising"
            cop_centring = "rising"
            pitch_rate = "rise_low"
            head_height_stand = "standing"
            torso_pitch = "standing"
            zmp = "standing"
            pose = "standing"
            pitch_damp = "standing"
            com_velocity = "standing"

        class scales:  # Table 2
            # common
            roll = 1.0
            waist_yaw = 1.0
            foot_contact = 1.0
            spin = 1.0
            symmetry = 1.0
            ankle_flat = 1.0
            survival = 1.0
            smoothness = 1.0
            anti_brace = -1.0
            # rising (rho < 0.8)
            progress = 2.0
            head_height_rise = 6.0
            cop_centring = 2.0
            pitch_rate = 0.5
            # standing (rho >= 0.8)
            head_height_stand = 6.0
            torso_pitch = 4.0
            zmp = 4.0
            pose = 2.0
            pitch_damp = 1.0
            com_velocity = 1.0

        class coefficients:
            """The constants inside Table 2's expressions."""

            roll = 10.0
            waist_yaw = 10.0
            foot_contact = 50.0
            spin = 0.5
            symmetry = 5.0
            ankle_flat = 10.0
            action_rate = 0.1
            action_acc = 0.1
            joint_speed = 1.0e-3
            power = 2.5e-4
            progress_gain = 300.0
            progress_clip = (-1.0, 5.0)
            head_height_rise = 20.0
            cop_centring = 15.0
            head_height_stand = 30.0
            torso_pitch = 20.0
            zmp = 15.0
            pose = 10.0
            pitch_damp = 5.0
            com_velocity = 5.0

    class sim(HumanoidCfg.sim):
        nconmax = 48
        njmax = 192
        # The support-hull centroid as one Warp kernel launch instead of ~190 small torch ops per step
        # (sts_gym/sts/cop_warp.py; identical results, tests/test_cop_warp.py). False: the torch reference.
        fused_support_hull = True

    ablations = ("rise_frac_off", "cop_off", "schedule_off", "omega_off")

    def apply_ablation(self, name: str | None) -> None:
        """Table 3's single-component ablations as config switches."""
        if name is None:
            return
        if name == "rise_frac_off":
            self.rise.use_rise_fraction = False
        elif name == "cop_off":
            self.rewards.scales.cop_centring = 0.0
            self.rewards.scales.zmp = 0.0
        elif name == "schedule_off":
            self.curriculum.schedule = False
        elif name == "omega_off":
            self.rewards.scales.pitch_rate = 0.0
        else:
            raise ValueError(f"unknown ablation {name!r} for g1_sts; choose one of {', '.join(self.ablations)}")
        self.ablation = name


class G1StsCfgPPO(HumanoidCfgPPO):
    class runner(HumanoidCfgPPO.runner):
        experiment_name = "g1_sts"
        max_iterations = 3000
