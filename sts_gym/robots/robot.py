"""The typed description of a PD-controlled humanoid: its model file, actuated joints in policy order, gains,
action scales, and the names of the bodies, sites and sensors a task reads."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

from sts_gym.robots.foot_contacts import FootSpheres


@dataclass(frozen=True)
class MirrorPair:
    """A left joint, its right twin, and the sign that maps one onto the other in a left-right symmetric pose
    (+1: pitch-like joints take the same angle; -1: roll and yaw joints the opposite one)."""

    left: str
    right: str
    sign: float


@dataclass(frozen=True)
class HumanoidRobot:
    """One robot, as a task config needs it (`cfg.asset`, `cfg.control`, `cfg.env.num_actions`).

    Per-joint lists (`action_scale`, `kp`, `kd`) are in `joint_names` order, which must be the order of the model's
    actuators. `armature` / `frictionloss` of None keep the model file's values.
    """

    name: str
    scene_xml: str  # "{STS_GYM_ROOT}/..." is filled in when the model is loaded
    joint_names: tuple[str, ...]
    action_scale: tuple[float, ...]  # rad per unit action (before any task factor such as beta_max)
    kp: tuple[float, ...]  # N m / rad
    kd: tuple[float, ...]  # N m s / rad
    root_body: str
    torso_body: str
    head_site: str
    gyro_sensor: str
    acc_sensor: str
    foot_bodies: tuple[str, ...]
    foot_sites: tuple[str, ...] = ()
    foot_touch_sensors: tuple[str, ...] = ()
    armature: float | None = None
    frictionloss: float | None = None
    # Left/right joint pairs for symmetry terms, by limb group ("legs", "arms", ...), each in joint order.
    mirror_pairs: dict[str, tuple[MirrorPair, ...]] = field(default_factory=dict)
    yaw_joints: tuple[str, ...] = ()  # joints about the vertical axis of the trunk (e.g. a waist yaw)
    # Other foot contacts a task may pick by name (cfg.asset.foot_contacts) in place of the model file's.
    foot_contact_sets: dict[str, FootSpheres] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = len(self.joint_names)
        for name in ("action_scale", "kp", "kd"):
            if len(getattr(self, name)) != n:
                raise ValueError(
                    f"robot {self.name!r}: {name} has {len(getattr(self, name))} entries, joint_names has {n}"
                )
        known = set(self.joint_names)
        named = (
            [p.left for g in self.mirror_pairs.values() for p in g]
            + [p.right for g in self.mirror_pairs.values() for p in g]
            + list(self.yaw_joints)
        )
        unknown = [j for j in named if j not in known]
        if unknown:
            raise ValueError(
                f"robot {self.name!r}: mirror_pairs / yaw_joints name joints not in joint_names: {unknown}"
            )

    @property
    def num_actions(self) -> int:
        return len(self.joint_names)

    def asset_cfg(self) -> type:
        """A config class of the robot's `asset` fields, to mix into a task's: `class asset(G1.asset_cfg(),
        HumanoidCfg.asset)` (lists, so that `--set` can edit them)."""
        fields = dict(
            scene_xml=self.scene_xml,
            joint_names=list(self.joint_names),
            root_body=self.root_body,
            torso_body=self.torso_body,
            head_site=self.head_site,
            gyro_sensor=self.gyro_sensor,
            acc_sensor=self.acc_sensor,
            foot_bodies=list(self.foot_bodies),
            foot_sites=list(self.foot_sites),
            foot_touch_sensors=list(self.foot_touch_sensors),
            mirror_pairs=dict(self.mirror_pairs),
            yaw_joints=list(self.yaw_joints),
            foot_contact_sets={k: asdict(v) for k, v in self.foot_contact_sets.items()},
        )
        return type(f"{self.name}_asset", (), fields)

    def control_cfg(self) -> type:
        """A config class of the robot's `control` fields: `class control(G1.control_cfg(), HumanoidCfg.control)`."""
        fields = dict(
            action_scale=list(self.action_scale),
            kp=list(self.kp),
            kd=list(self.kd),
            joint_armature=self.armature,
            joint_frictionloss=self.frictionloss,
        )
        return type(f"{self.name}_control", (), fields)

    def with_gains(self, kp, kd, armature: float | None = None, frictionloss: float | None = None) -> HumanoidRobot:
        """The same robot with other PD gains (and armature / friction: None keeps the model file's)."""
        from dataclasses import replace

        return replace(self, kp=tuple(kp), kd=tuple(kd), armature=armature, frictionloss=frictionloss)
