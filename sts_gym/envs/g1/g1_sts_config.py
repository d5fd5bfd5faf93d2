"""G1 sit-to-stand: the paper's Tables 1 and 2 as configuration."""

from __future__ import annotations

from sts_gym.envs.base.humanoid_config import HumanoidCfg, HumanoidCfgPPO
from sts_gym.envs.base.rewards import RewardTerm
from sts_gym.envs.base.terms import TerminationTerm
from sts_gym.robots.g1 import G1, G1_UNITREE
from sts_gym.sts.constants import H_STAND


class G1StsCfg(HumanoidCfg):
    class env(HumanoidCfg.env):
        # Each env climbs the curriculum by its own episodes (about ten successes to the final level), so fewer envs
        # reach it in fewer env steps; 4096 got 24% of its envs there in 50M steps (README, Results). 16384 envs
        # step faster (README, Performance) but need four times the env steps for the same climb.
        num_envs = 4096
        # The paper's 40 s, for envs at the final curriculum level; below it, curriculum.episode_length_below_top_s.
        episode_length_s = 40.0
        log_interval = 24  # steps between published episode statistics (one rsl-rl rollout)
        num_actions = G1.num_actions

    class asset(G1.asset_cfg(), HumanoidCfg.asset):
        """The G1 (sts_gym/robots/g1.py: model, joints, bodies, sites, sensors; foot_touch_sensors: 4 per foot at
        the sole corners; mirror_pairs by limb group, of which rewards.symmetry_joints picks), and the scene's
        chair and the pose library."""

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
        # Targets on a limit pinned 12 joints of the first trained policy there (arms, waist, ankles), out of
        # range by 0.1-25 mrad on MuJoCo's soft limit. 0.02 rad inside, the same policy's mean per-trial S_q went
        # from 0.32 to 0.62 (16 CPU trials; README).
        target_limit_margin = 0.02
        # Not the paper's 0.03: at beta 0.6 the waist pitch holds 200 x 0.03 x 0.6 = 3.6 N m, and an upright torso
        # over an upright pelvis needs 5.1 N m (median; 90th percentile 7.4, largest 8.3) at 48 standing references
        # (holding_torques), so a policy rests the waist on its forward stop and tilts the pelvis back. 0.06 holds
        # 7.2 N m at beta 0.6 (8.4 at 0.7), short of 15% of those references; 0.08 would hold 9.6 N m, above all.
        action_scale_by_joint = {"waist_pitch_joint": 0.06}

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
        # (resources/policies/g1_sts) reads exactly this order.
        policy = ["gravity", "gyro", "acc", "dof_pos", "dof_vel", "actions", "beta_max"]
        # The critic's extras (G1Sts's _obs_ terms): head height, rise fraction, COP and support-hull centroid from
        # the feet's midpoint (x, y), the touch sensors (/100 N), COM velocity, seat height, assist force (/100 N).
        critic_extra = ["head_height", "rise_fraction", "cop_offset", "hull_offset", "touch_force", "com_vel",
                        "seat_height", "assist_force"]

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
        """Table 1 and the behavioural gate of Sec. 2.2, as levels (sts_gym/sts/curriculum.py)."""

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
        # the final level an env runs the paper's 40 s: 12 s everywhere taught no long standing (the first trained
        # policy stood 10-25 s on the taller chairs, then fell; README, Results).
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
            smoothness = RewardTerm(1.0, params={"action_rate": 0.1, "action_acc": 0.1, "joint_speed": 1.0e-3,
                                                 "power": 2.5e-4})
            anti_brace = RewardTerm(-1.0)
            # Not the paper's; off. S_q is lost to the waist pitch resting on its stop when standing. At -20 it cost
            # 11 points of success in 85 iterations and moved the waist little (README, Rewards). `joints`: a regular
            # expression (or a list of them) over joint names, e.g. ".*_(shoulder|elbow|wrist)_.*" for the arms.
            joint_limits = RewardTerm(0.0, params={"margin": 0.02, "joints": ".*"})
            # Not the paper's. Standing, iteration 1900's raw mean action lies past the clip on 17 of 29 joints in
            # most steps (13 arm joints, the waist pitch, both hip rolls, a hip yaw; medians up to 2.7): the clip
            # removes the exploration noise there, and `smoothness` sees no action rate. This prices the excess.
            # Trained on with it at -0.1, 1900 became the release 2166 (S_q 0.785 -> 0.979; README, Rewards); the same
            # chunk on another seed fell to 93.0 / 7.0 (success / falls, %), so one seed in two.
            action_excess = RewardTerm(-0.1, params={"joints": ".*"})
            # rising (rho < 0.8; pitch_rate: rho < 0.1)
            progress = RewardTerm(2.0, stage="rising", params={"gain": 300.0, "clip": (-1.0, 5.0)})
            # Not the paper's; off. A price on each step before standing (weight < 0): iteration 2166 takes 5.4 s to
            # reach the head gate from the lowest chair and 4.2 s on average (the paper: 3.54 s), and the progress
            # term's sum over a rise does not depend on its speed. At -2 from 2166 (CPU, 178 iterations) t_stand did
            # not move and success fell by 3 points (release README).
            rise_time = RewardTerm(0.0, stage="rising")
            head_height_rise = RewardTerm(6.0, stage="rising", params={"k": 20.0})
            cop_centring = RewardTerm(2.0, stage="rising", params={"k": 15.0})
            pitch_rate = RewardTerm(0.5, stage="rise_low")
            # standing (rho >= 0.8)
            # At 10 from 2443 (beta floor 0.7, CPU) success fell to 40.2%; every fall came after 27 s of the trial.
            head_height_stand = RewardTerm(6.0, stage="standing", params={"k": 30.0})
            torso_pitch = RewardTerm(4.0, stage="standing", params={"k": 20.0})
            # Not the paper's. The paper's released evaluator reads the trunk tilt of its success test off the
            # pelvis. Iteration 1015 stood with its torso upright over a pelvis tilted back by 0.53 rad, which
            # rested the waist pitch on its stop (S_q) and failed that test in 398 of 400 trials. k 5, not torso_pitch's
            # 20: at 0.53 rad exp(-20 x^2) is 0.004 and all but flat. The shipped policy was trained on with it. At 8
            # from 2443 (beta floor 0.7, CPU) success fell from 97.8% to 83.2%: it stood, then fell after 30 s.
            pelvis_pitch = RewardTerm(4.0, stage="standing", params={"k": 5.0})
            zmp = RewardTerm(4.0, stage="standing", params={"k": 15.0})
            # 4, not 2: the weight the shipped policy (2655) was trained on with. At k 10 the term pays about 1e-13 per
            # episode (its logged sums in the chunks from 2443), so the weight changes the reward by nothing that
            # matters: three chunks at 4 and two at 2 from 2443 gave 97.0-100% in C, one chunk on five seeds.
            pose = RewardTerm(4.0, stage="standing", params={"k": 10.0})
            # Not the paper's; off. `pose` over the arms. Standing, iteration 1900 takes its elbows and wrists to their
            # stops within 12 s and its right shoulder roll past its range by 36 s (7.6% of S_q's steps): the arms'
            # summed squared error is 25-40 rad^2, where `pose`'s k 10 (or 2) is flat; at k 0.05 it is 0.1-0.3.
            joint_pose = RewardTerm(0.0, stage="standing",
                                    params={"k": 0.05, "joints": [".*_shoulder_.*", ".*_elbow_.*", ".*_wrist_.*"]})
            pitch_damp = RewardTerm(1.0, stage="standing", params={"k": 5.0})
            com_velocity = RewardTerm(1.0, stage="standing", params={"k": 5.0})

    class sim(HumanoidCfg.sim):
        # Contact buffers, the robot's contacts with itself included. nconmax: contacts per world in the pool that
        # MuJoCo Warp shares out over all worlds. njmax: constraint rows per world, enough for a world holding
        # nconmax contacts (4 rows each, pyramidal cones) beside a friction-loss row and a limit row for each of
        # the 29 joints: 29 + 29 + 4 x 48 = 250.
        nconmax = 48
        njmax = 256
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
        # No entropy bonus, as in the paper's (SB3) PPO, whose action std fell from 1.0 to 0.66 and 0.40. With
        # 0.005 ours rose from 0.8 to 1.56 in 500 iterations (arms and hip roll 1.7-1.9): actions clipped at
        # +-1 become mostly noise, and the mean action the evaluator plays drifts from what training scored.
        entropy_coef = 0.0

    class runner(HumanoidCfgPPO.runner):
        experiment_name = "g1_sts"
        # 500 x 24 steps x 4096 envs = 49.2M env steps: the from-scratch budget (at most 50M) the recipe is held to.
        max_iterations = 500
