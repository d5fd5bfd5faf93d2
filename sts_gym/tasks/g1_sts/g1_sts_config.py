"""G1 sit-to-stand: the paper's Tables 1 and 2 as configuration."""

from __future__ import annotations

from sts_gym.envs.base.humanoid_config import HumanoidCfg, HumanoidCfgPPO
from sts_gym.envs.base.rewards import RewardTerm
from sts_gym.envs.base.terms import TerminationTerm
from sts_gym.robots.g1 import G1, G1_UNITREE
from sts_gym.tasks.g1_sts.constants import H_STAND


class G1StsCfg(HumanoidCfg):
    class env(HumanoidCfg.env):
        # Each env climbs the curriculum by its own episodes (about ten passes to the final level), so fewer envs
        # get there in fewer env steps; more envs step faster (docs/performance.md) but need more env steps to climb.
        num_envs = 4096
        # The paper's 40 s, for envs at the final curriculum level; below it, curriculum.episode_length_below_top_s.
        episode_length_s = 40.0
        log_interval = 24  # steps between published episode statistics (one rsl-rl rollout)
        num_actions = G1.num_actions

    class asset(G1.asset_cfg(), HumanoidCfg.asset):
        """The G1 (sts_gym/robots/g1.py: model, joints, bodies, sites, sensors; foot_touch_sensors: 4 per foot at
        the sole corners; mirror_pairs by limb group, of which rewards.symmetry_joints picks), and the scene's
        chair and the pose library."""

        scene_xml = "{STS_GYM_ROOT}/resources/robots/g1/scene_sts.xml"  # the G1 beside the chair
        waist_yaw_joint = G1.yaw_joints[0]
        floor_geom = "floor"  # with the seat: the environment geoms whose contacts with non-foot links are braces
        seat_geom = "seat"
        pelvis_touch_sensor = "pelvis_touch"  # its site is where the seat load acts when nothing touches the seat
        # The seat's whole load (pelvis and hip links): a contact sensor, as a touch sensor sees only its own body.
        seat_contact_sensor = "seat_contact"
        pose_library = "{STS_GYM_ROOT}/resources/robots/g1/poses/g1_sts_poses.npz"

    class control(G1.control_cfg(), HumanoidCfg.control):
        # The paper's actuation (sts_gym/robots/g1.py): its action scales, kp, kv, and the released model's
        # armature and joint friction on every actuated joint.
        # PD targets stop this far (rad) inside each joint's range: a target near the limit lets the load rest the
        # joint on MuJoCo's soft limit, past the range, which S_q counts. 0.08, not 0.02, keeps a standing policy's
        # waist pitch and straightened knees off their stops (docs/method.md, departures).
        target_limit_margin = 0.08
        # Not the paper's scales (docs/method.md, departures). The delta law holds at most kp x scale x beta:
        # - waist pitch 0.03 -> 0.08: 3.6 -> 9.6 N m at beta 0.6, above what holding an upright torso over an upright
        #   pelvis needs (sts_gym.utils.actuation.holding_torques); with less a policy rests the waist on its forward
        #   stop and tilts the pelvis back;
        # - knees 0.25 -> 0.2917 and hip pitches 0.20 -> 0.2333 (35 and 28 N m at beta 0.6): the paper's 30 N m at the
        #   knees is at or below what the squat off the seat needs, and the hip pitch's top speed, kp x scale x beta
        #   / kd, bounds the rise.
        # All stay far under the G1's torque limits (139 / 88 / 50 N m).
        action_scale_by_joint = {
            "waist_pitch_joint": 0.08,
            "left_knee_joint": 0.2917,
            "right_knee_joint": 0.2917,
            "left_hip_pitch_joint": 0.2333,
            "right_hip_pitch_joint": 0.2333,
        }

    class termination(HumanoidCfg.termination):
        class terms:
            com_height_below = TerminationTerm(params={"z": 0.35})  # m
            abs_roll_above = TerminationTerm(params={"angle": 0.5})  # rad, trunk
            abs_pitch_above = TerminationTerm(params={"angle": 1.0})  # rad, trunk

        # Still seated (rise fraction below rise.low_below) this long into an episode: a failed attempt, ended
        # without bootstrapping, so that sitting out the episode cannot out-earn trying. None: off (the paper).
        seated_timeout_s: float | None = 8.0

    class observations(HumanoidCfg.observations):
        # The paper's 97-D vector (Eq. 1): [g_b, omega_b, a_b, q, qdot, a_{t-1}, beta_max]; the shipped checkpoint
        # reads exactly this order.
        policy = ["gravity", "gyro", "acc", "dof_pos", "dof_vel", "actions", "beta_max"]
        # The critic's extras (G1Sts's _obs_ terms): head height, rise fraction, COP and support-hull centroid from
        # the feet's midpoint (x, y), the touch sensors (/100 N), COM velocity, seat height, assist force (/100 N).
        critic_extra = [
            "head_height",
            "rise_fraction",
            "cop_offset",
            "hull_offset",
            "touch_force",
            "com_vel",
            "seat_height",
            "assist_force",
        ]

    class rise:
        """Rise fraction rho = (h_head - h0) / max(h_stand - h0, eps) and its stage boundaries."""

        h_stand = H_STAND
        eps = 1e-3
        low_below = 0.1  # rise-low: rho < 0.1
        standing_from = 0.8  # standing: rho >= 0.8; rise-mid in between
        use_rise_fraction = True  # False: the rise_frac_off ablation (absolute head-height thresholds)

    class assist:
        """Vertical upward pelvis force F_max (decays with the curriculum)."""

        enabled = True
        # Once an env first reaches the standing stage, its assist ramps linearly to zero over this time and stays
        # off, so the gate certifies unassisted standing. None: the assist acts all episode (the paper).
        ramp_out_after_standing_s: float | None = 1.0

    class curriculum:
        """Table 1 and the behavioural gate of Sec. 2.2, as levels (sts_gym/tasks/g1_sts/curriculum.py)."""

        # per_env: each env one level up after an episode that passes the gate, one down after a fall or a finish
        # below it. global: the paper's single gate, its window scaled with the population, able to fall back.
        mode = "per_env"
        f_max_init = 200.0
        f_max_step = 20.0
        f_max_min = 0.0
        beta_init = 1.0
        # The paper lowers beta by 0.02 per pass (20 passes to 0.6); per env, 0.04 reaches both floors together in
        # 10 passes, so an env needs 10 successful episodes, not 20, to reach the final level.
        beta_step = 0.04
        # The paper's final action bound (its released checkpoint stopped at beta_max 0.6), where the protocol's
        # figures are taken.
        beta_min = 0.6
        window = 35  # global mode: completed episodes, at least ...
        global_window_per_env = 0.25  # ... this many per env
        pass_fraction = 0.6
        fall_back_fraction = 0.3  # global mode: a window this bad steps back one level
        gate_rise_fraction = 0.85  # gate = h0(lane 0) + 85% of the lane-0 rise
        final_steps = 50
        # "if F_max > f_above, these lanes", top-down (Table 1). The paper's last row drops lane 0, which its
        # evaluator still tests; ours keeps every chair.
        lane_table = [
            (100.0, [0]),
            (80.0, [0, 1]),
            (60.0, [0, 1, 2, 3]),
            (40.0, [0, 1, 2, 3, 4, 5]),
            (-1.0e9, [0, 1, 2, 3, 4, 5, 6, 7]),
        ]
        schedule = True  # False: the schedule_off ablation (all lanes from the start, assist decay kept)
        # Episodes of envs below the final level end after this long (None: env.episode_length_s), so that each
        # meets the gate every 12 s while it climbs; the rise takes about 4 s and time-outs are bootstrapped. At
        # the final level an env runs the paper's 40 s, so that standing for long is learned too.
        episode_length_below_top_s: float | None = 12.0
        # Not the paper's. Below the final condition an episode ends, as a time-out, once the gate holds (the head
        # above it over the last final_steps, no assist acting): an env then climbs a level per rise, not per episode.
        end_climbing_episode_on_pass = True
        # Not the paper's. Once an env has passed the gate, this share of its episodes below the top level runs at the
        # final condition (no assist, beta_min, every chair, the full episode); a pass there moves it to the top
        # level. 0: the final condition only at the top level.
        final_condition_share = 0.25

    class rewards(HumanoidCfg.rewards):
        normalize = True  # running return-based reward scaling (the paper trains with reward normalisation)
        symmetry_joints = "legs"  # arm joints start randomised; mirroring them would fight the pose library

        class terms(HumanoidCfg.rewards.terms):
            """Table 2: each term's weight, the stage that gates it (G1Sts.reward_stages: common, rising rho < 0.8,
            rise_low rho < 0.1, standing rho >= 0.8, risen rho >= 0.1) and the constants inside its expression
            (k: exp(-k x))."""

            # common
            roll = RewardTerm(1.0, params={"k": 10.0})
            waist_yaw = RewardTerm(1.0, params={"k": 10.0})
            foot_contact = RewardTerm(1.0, params={"k": 50.0})
            spin = RewardTerm(1.0, params={"k": 0.5})
            symmetry = RewardTerm(1.0, params={"k": 5.0})
            ankle_flat = RewardTerm(1.0, params={"k": 10.0})
            survival = RewardTerm(1.0, stage="risen")  # the paper's is common; seated, it paid the policy to stay down
            smoothness = RewardTerm(
                1.0, params={"action_rate": 0.1, "action_acc": 0.1, "joint_speed": 1.0e-3, "power": 2.5e-4}
            )
            anti_brace = RewardTerm(-1.0)
            # Not the paper's; off. A price on joints past their range shrunk by `margin` (rad), for S_q. `joints`:
            # a regular expression (or a list of them) over joint names, e.g. ".*_(shoulder|elbow|wrist)_.*".
            joint_limits = RewardTerm(0.0, params={"margin": 0.02, "joints": ".*"})
            # Not the paper's. Prices the raw action past the clip: there the clip removes the exploration noise and
            # `smoothness` sees no action rate, so holding a target at the edge of the reach is otherwise free. -0.3,
            # not -0.1: at -0.1 the means drifted past the clip late in training and one seed of three collapsed
            # (docs/method.md, departures).
            action_excess = RewardTerm(-0.3, params={"joints": ".*"})
            # rising (rho < 0.8; pitch_rate: rho < 0.1)
            progress = RewardTerm(2.0, stage="rising", params={"gain": 300.0, "clip": (-1.0, 5.0)})
            # Not the paper's; off. A price on each step before standing (weight < 0), since the progress term's
            # sum over a rise does not depend on its speed.
            rise_time = RewardTerm(0.0, stage="rising")
            head_height_rise = RewardTerm(6.0, stage="rising", params={"k": 20.0})
            cop_centring = RewardTerm(2.0, stage="rising", params={"k": 15.0})
            pitch_rate = RewardTerm(0.5, stage="rise_low")
            # standing (rho >= 0.8)
            head_height_stand = RewardTerm(6.0, stage="standing", params={"k": 30.0})
            torso_pitch = RewardTerm(4.0, stage="standing", params={"k": 20.0})
            # Not the paper's. Pays an upright pelvis, which torso_pitch does not see: a torso upright over a pelvis
            # tilted back rests the waist pitch on its stop (S_q) and fails the paper's released evaluator, which
            # reads the tilt off the pelvis. k 5, not torso_pitch's 20, so that it keeps a slope at 0.5 rad.
            pelvis_pitch = RewardTerm(4.0, stage="standing", params={"k": 5.0})
            zmp = RewardTerm(4.0, stage="standing", params={"k": 15.0})
            # 4, not the paper's 2: the weight the shipped policy was trained with. At k 10 the term pays next to
            # nothing once the arms are far from the reference, so the weight matters little (docs/method.md).
            pose = RewardTerm(4.0, stage="standing", params={"k": 10.0})
            # Not the paper's; off. `pose` over the matched joints alone (here the arms), with a k small enough to
            # keep a slope where `pose`'s k 10 is flat (arms tens of rad^2 from the reference).
            joint_pose = RewardTerm(
                0.0, stage="standing", params={"k": 0.05, "joints": [".*_shoulder_.*", ".*_elbow_.*", ".*_wrist_.*"]}
            )
            pitch_damp = RewardTerm(1.0, stage="standing", params={"k": 5.0})
            com_velocity = RewardTerm(1.0, stage="standing", params={"k": 5.0})

    class sim(HumanoidCfg.sim):
        # Not the paper's 2 ms x 10: the same 50 Hz control in 5 physics steps of 4 ms, for about 1.7x the env-steps/s
        # on a GPU. A policy trained here is evaluated in MuJoCo C at 2 ms (`--set sim.dt=0.002 --set
        # sim.substeps=10`): the release's 400 protocol trials all end there as in Warp at 4 ms (docs/method.md).
        dt = 0.004
        substeps = 5
        # Contact buffers, the robot's contacts with itself included. nconmax: contacts per world in the pool that
        # MuJoCo Warp shares out over all worlds. njmax: constraint rows per world, enough for a world holding
        # nconmax contacts (4 rows each, pyramidal cones) beside a friction-loss row and a limit row for each of
        # the 29 joints: 29 + 29 + 4 x 48 = 250.
        nconmax = 48
        njmax = 256
        # The support-hull centroid as one Warp kernel launch instead of ~190 small torch ops per step
        # (sts_gym/envs/mdp/cop_warp.py; identical results, tests/test_cop_warp.py). False: the torch reference.
        fused_support_hull = True

    ablations = ("rise_frac_off", "cop_off", "schedule_off", "omega_off")

    def apply_ablation(self, name: str | None) -> None:
        """Table 3's single-component ablations as config switches."""
        if name is None:
            return
        if name == "rise_frac_off":
            self.rise.use_rise_fraction = False
        elif name == "cop_off":
            self.rewards.terms.cop_centring.weight = 0.0
            self.rewards.terms.zmp.weight = 0.0
        elif name == "schedule_off":
            self.curriculum.schedule = False
        elif name == "omega_off":
            self.rewards.terms.pitch_rate.weight = 0.0
        else:
            raise ValueError(f"unknown ablation {name!r} for g1_sts; choose one of {', '.join(self.ablations)}")
        self.ablation = name


class G1StsUnitreeCfg(G1StsCfg):
    """g1_sts with Unitree's deployment gains and the model file's own (the real G1's) armature, no joint friction."""

    class control(G1_UNITREE.control_cfg(), G1StsCfg.control):
        pass


class G1StsCfgPPO(HumanoidCfgPPO):
    class algorithm(HumanoidCfgPPO.algorithm):
        # No entropy bonus, as in the paper's (SB3) PPO: with one the action std grows until actions clipped at
        # +-1 are mostly noise, and the mean action the evaluator plays drifts from what training scored.
        entropy_coef = 0.0

    class actor(HumanoidCfgPPO.actor):
        class distribution_cfg(HumanoidCfgPPO.actor.distribution_cfg):
            # Not the paper's (docs/method.md, departures): the deterministic action the evaluator, play.py and the
            # exported policy play is E[clip(a)], the mean of what the env applied in training, not clip(mean); its
            # clip is the env's control.clip_actions (sts_gym.utils.distributions).
            class_name = "sts_gym.utils.distributions:ClippedGaussianDistribution"

    class runner(HumanoidCfgPPO.runner):
        experiment_name = "g1_sts"
        # 500 x 24 steps x 4096 envs = 49.2M env steps: the from-scratch budget (at most 50M) the recipe is held to.
        max_iterations = 500
