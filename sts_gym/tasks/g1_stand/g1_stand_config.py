"""G1 standing balance under random pelvis pushes (g1_stand): the worked example of a task on `Humanoid`.

The robot is the G1 of sts_gym/robots/g1.py (the paper's gains and released actuation), as g1_sts's; the task adds
its scene (a bare floor), resets, pushes, terminations and rewards.
"""

from __future__ import annotations

from sts_gym.envs.base.humanoid_config import HumanoidCfg, HumanoidCfgPPO
from sts_gym.envs.base.rewards import RewardTerm
from sts_gym.envs.base.terms import TerminationTerm
from sts_gym.robots.g1 import G1


class G1StandCfg(HumanoidCfg):
    # Saved configs that roll out as this one does (sts_gym/utils/trained_config.py notes them, with why, instead of
    # warning): the sit-to-stand scene with G1Stand's `seat_geom` switched off is the bare floor's physics.
    trained_equivalents = [
        {
            "trained": {
                "asset.scene_xml": "{STS_GYM_ROOT}/resources/robots/g1/scene_sts.xml",
                "asset.seat_geom": "seat",
            },
            "why": "that scene's seat was non-colliding and 5 m below the floor (asset.seat_geom), so the robot "
            "stood on the same bare floor (the push sweep's trials are the same on both scenes, in MuJoCo C and in "
            "MuJoCo Warp on the CPU)",
        }
    ]

    class env(HumanoidCfg.env):
        num_envs = 4096
        num_actions = G1.num_actions
        # An episode survived is one push level up: 10 s holds three to five pushes at the default intervals.
        episode_length_s = 10.0
        log_interval = 24  # steps between published statistics (one rsl-rl rollout)

    class asset(G1.asset_cfg(), HumanoidCfg.asset):
        # The G1 on a bare floor: the robot's model file and sensors, no chair.
        scene_xml = "{STS_GYM_ROOT}/resources/robots/g1/scene_floor.xml"
        # The G1's pose library, whose standing references the resets start from (checked against the robot by its
        # fingerprint, which covers the robot and not the scene).
        pose_library = "{STS_GYM_ROOT}/resources/robots/g1/poses/g1_sts_poses.npz"

    class init:
        joint_noise = 0.03  # rad, uniform on every joint of the sampled standing reference (kept inside the ranges)

    class control(G1.control_cfg(), HumanoidCfg.control):
        # PD targets stop this far (rad) inside each joint's range, as g1_sts's do: a target on the limit rests the
        # joint on MuJoCo's soft limit, past the range.
        target_limit_margin = 0.02
        # Fixed action bound: g1_sts's final curriculum level (the paper's released checkpoint), so what g1_stand
        # learns and survives is under the authority a finished sit-to-stand policy stands with.
        beta_max = 0.6

    class termination(HumanoidCfg.termination):
        class terms:
            com_height_below = TerminationTerm(params={"z": 0.5})  # m; standing, the COM is about 0.69 m up
            abs_roll_above = TerminationTerm(params={"angle": 0.8})  # rad, trunk
            abs_pitch_above = TerminationTerm(params={"angle": 0.8})

        tilt_above = 0.8  # rad, the torso's tilt from upright (roll and pitch together): task_terminations

    class observations(HumanoidCfg.observations):
        # The policy gets the base's 96-D vector (no beta_max: it is fixed). The critic's extras: head and COM
        # height, COM velocity, the COM from the support centroid (x, y), the sole-corner forces (/100 N), the
        # push acting now (x, y, /100 N) and the env's push magnitude (/100 N).
        critic_extra = [
            "head_height",
            "com_height",
            "com_vel",
            "com_support_offset",
            "foot_corner_force",
            "push_acting",
            "push_magnitude",
        ]

    class push:
        """A horizontal force on the pelvis in a random direction, for `duration_s`, every `interval_s` (uniform);
        its magnitude is the env's curriculum level times `force_step` (level 0: no push)."""

        enabled = True
        duration_s = 0.2
        interval_s = (2.0, 4.0)  # from one push's start to the next; the first comes this long after a reset
        force_step = 20.0  # N per level
        num_levels = 16  # levels 0..15: up to 300 N (60 N s over 0.2 s, about 1.8 m/s on the G1's 33 kg)

    class rewards(HumanoidCfg.rewards):
        normalize = True

        class terms(HumanoidCfg.rewards.terms):
            """G1Stand.reward_stages is ("common",): every term acts every step (k: exp(-k x))."""

            head_height = RewardTerm(2.0, params={"k": 30.0})  # to the reference's standing head height
            torso_level = RewardTerm(2.0, params={"k": 20.0})  # exp(-k tilt^2)
            com_support = RewardTerm(2.0, params={"k": 30.0})  # COM over the support polygon's centroid
            pose = RewardTerm(1.0, params={"k": 2.0})  # joints to the standing reference
            survival = RewardTerm(1.0)
            action_rate = RewardTerm(-0.1)  # sum (a_t - a_{t-1})^2
            torque = RewardTerm(-0.1)  # sum (tau / tau_max)^2
            power = RewardTerm(-2.5e-4)  # sum |tau qdot|, W

    class sim(HumanoidCfg.sim):
        # Contact buffers, the robot's contacts with itself included. nconmax: contacts per world in the pool that
        # MuJoCo Warp shares out over all worlds. njmax: constraint rows per world, enough for a world holding
        # nconmax contacts (4 rows each, pyramidal cones) beside a friction-loss row and a limit row for each of
        # the 29 joints: 29 + 29 + 4 x 48 = 250.
        nconmax = 48
        njmax = 256


class G1StandCfgPPO(HumanoidCfgPPO):
    class algorithm(HumanoidCfgPPO.algorithm):
        entropy_coef = 0.0  # as g1_sts: clipped actions drift into noise with an entropy bonus

    class runner(HumanoidCfgPPO.runner):
        experiment_name = "g1_stand"
        max_iterations = 1000
