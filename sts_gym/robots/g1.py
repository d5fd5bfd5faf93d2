"""Unitree G1 (29 DoF) in the sit-to-stand scene: the paper's released model and actuation, and Unitree's
deployment gains as an alternative."""

from __future__ import annotations

from sts_gym.robots.foot_contacts import FootSpheres
from sts_gym.robots.robot import HumanoidRobot, MirrorPair

# Head site height standing straight (paper_protocol_figures.h_stand_m; our model's zero pose gives the same): the
# robot's, so every G1 task reads it here.
H_STAND = 1.3236

_LEG = ("hip_pitch", "hip_roll", "hip_yaw", "knee", "ankle_pitch", "ankle_roll")
_WAIST = ("waist_yaw", "waist_roll", "waist_pitch")
_ARM = ("shoulder_pitch", "shoulder_roll", "shoulder_yaw", "elbow", "wrist_roll", "wrist_pitch", "wrist_yaw")

# Policy order = the model's actuator order: left leg, right leg, waist, left arm, right arm.
G1_JOINTS = (
    *(f"left_{j}_joint" for j in _LEG),
    *(f"right_{j}_joint" for j in _LEG),
    *(f"{j}_joint" for j in _WAIST),
    *(f"left_{j}_joint" for j in _ARM),
    *(f"right_{j}_joint" for j in _ARM),
)

# Per-step action scale s (rad per unit action, before beta_max), from the paper's released evaluation package.
_LEG_SCALE = (0.2, 0.04, 0.04, 0.25, 0.12, 0.03)
_WAIST_SCALE = (0.03, 0.03, 0.03)
_ARM_SCALE = (0.04, 0.03, 0.03, 0.15, 0.02, 0.02, 0.02)
G1_ACTION_SCALE = _LEG_SCALE * 2 + _WAIST_SCALE + _ARM_SCALE * 2

# The paper's actuation as trained (its released MJCF under MuJoCo 3.4): kp 200 on every joint and the damping
# that MuJoCo 3.4 compiled from dampratio 2, set explicitly because MuJoCo 4.0 compiles dampratio differently
# (g1_29dof_figures.json: paper_protocol_figures.released_actuation.kv_as_trained_Nms_per_rad, G1_JOINTS order).
PAPER_KP = (200.0,) * 29
PAPER_KV = (
    54.405,
    50.072,
    12.436,
    20.045,
    6.394,
    5.765,
    54.405,
    50.073,
    12.432,
    20.045,
    6.394,
    5.765,
    29.455,
    47.232,
    44.545,
    21.156,
    17.068,
    12.799,
    11.927,
    5.76,
    6.883,
    6.155,
    21.156,
    17.068,
    12.799,
    11.927,
    5.76,
    6.883,
    6.155,
)
# The released model's armature on every actuated joint, and its joint friction (N m; it costs a few per cent of
# env-steps/s, docs/method.md; `--set control.joint_frictionloss=None` leaves it out).
PAPER_ARMATURE = 0.01
PAPER_FRICTIONLOSS = 0.3

# Unitree's published MuJoCo deployment gains (kp N m/rad, kd N m s/rad): the g1_sts_unitree variant.
_LEG_KP, _LEG_KD = (100, 100, 100, 150, 40, 40), (2, 2, 2, 4, 2, 2)
_WAIST_KP, _WAIST_KD = (150, 150, 150), (3, 3, 3)
_ARM_KP, _ARM_KD = (100, 100, 50, 50, 20, 20, 20), (2, 2, 2, 2, 1, 1, 1)
UNITREE_KP = _LEG_KP * 2 + _WAIST_KP + _ARM_KP * 2
UNITREE_KD = _LEG_KD * 2 + _WAIST_KD + _ARM_KD * 2


# The released model's feet (g1_29dof_figures.json: released_contacts): 4 spheres of 5 mm per foot, friction 0.6,
# MuJoCo's default solref; priority 1 as in MuJoCo Menagerie's G1 foot class (the same 5 mm spheres at friction
# 0.6), so that the floor's friction (0.9) does not apply. Ours: 7 capsules per foot, friction 1.0, solref 0.01.
# Picked by `--set asset.foot_contacts=released_spheres`.
RELEASED_FOOT_SPHERES = FootSpheres(
    centres=((-0.05, 0.025, -0.03), (-0.05, -0.025, -0.03), (0.12, 0.03, -0.03), (0.12, -0.03, -0.03)),
    radius=0.005,
    friction=(0.6, 0.005, 0.0001),
    priority=1,
    solref=(0.02, 1.0),
)


def _mirror(joints: tuple[str, ...]) -> tuple[MirrorPair, ...]:
    # pitch-like joints mirror to the same angle, roll/yaw joints to the opposite one
    return tuple(
        MirrorPair(f"left_{j}_joint", f"right_{j}_joint", 1.0 if ("pitch" in j or j in ("knee", "elbow")) else -1.0)
        for j in joints
    )


# The paper's G1: released model, gains as trained, armature and friction as released, on a bare floor (a task with
# furniture names its own scene, e.g. g1_sts's chair).
G1 = HumanoidRobot(
    name="g1",
    scene_xml="{STS_GYM_ROOT}/resources/robots/g1/scene_floor.xml",
    joint_names=G1_JOINTS,
    action_scale=G1_ACTION_SCALE,
    kp=PAPER_KP,
    kd=PAPER_KV,
    armature=PAPER_ARMATURE,
    frictionloss=PAPER_FRICTIONLOSS,
    root_body="pelvis",
    torso_body="torso_link",
    head_site="head",
    gyro_sensor="imu_gyro",
    acc_sensor="imu_acc",
    foot_bodies=("left_ankle_roll_link", "right_ankle_roll_link"),
    foot_sites=("left_foot", "right_foot"),
    # Touch zones, 4 per foot at the sole corners, in the order left (toe-l, toe-r, heel-l, heel-r), right.
    foot_touch_sensors=tuple(
        f"{side}_{x}_{y}_touch" for side in ("left", "right") for x in ("toe", "heel") for y in ("left", "right")
    ),
    mirror_pairs={"legs": _mirror(_LEG), "arms": _mirror(_ARM)},
    yaw_joints=("waist_yaw_joint",),
    foot_contact_sets={"released_spheres": RELEASED_FOOT_SPHERES},
)

# The G1 with Unitree's deployment gains and the model file's own (the real G1's) armature, no joint friction.
G1_UNITREE = G1.with_gains(UNITREE_KP, UNITREE_KD, armature=None, frictionloss=None)
