"""Writes our MJCF of the 29-DoF Unitree G1 and its scenes from the published figures: the robot alone
(g1_29dof.xml), on a bare floor (scene_floor.xml, g1_stand) and with the chair (scene_sts.xml, g1_sts).

    python resources/robots/g1/generate_mjcf.py [--figures ../shared/reference/g1_29dof_figures.json]

The figures file (bodies, inertias, joint axes/ranges, torque limits, armature, collision primitives, sites, PD
gains) is the only input besides the modelling choices below (the collision bits, the collision shapes fitted to
the paper's released meshes where links meet, which replace the figures' on those bodies, and the self-collision
excludes, which replace the figures' contact_excludes); the XML files next to this script are its output and are
committed, so users never need the figures. Rerun after changing the figures or the modelling choices below.
"""

from __future__ import annotations

import argparse
import json
import textwrap
from pathlib import Path

HERE = Path(__file__).resolve().parent
DEFAULT_FIGURES = HERE.parents[2].parent / "shared" / "reference" / "g1_29dof_figures.json"

# Collision bits: the robot's geoms carry bit 2 and accept bits 1 (the floor and the seat) and 2 (the robot), so
# they collide with the world and with each other; the floor and the seat carry bit 1 and accept bit 2, so they do
# not collide with each other. MuJoCo leaves out parent-child pairs and the <exclude>s below.
ROBOT_BITS = 'contype="2" conaffinity="3"'
WORLD_BITS = 'contype="1" conaffinity="2"'


# Collision shapes where links meet, fitted to the link meshes of the paper's released model (g1_smooth.xml and its
# STL files: torso_link_rev_1_0, left_hip_yaw_link, left_shoulder_yaw_link, and left_rubber_hand, the hand the
# released model draws; the right links are their mirror images), each list in place of the figures' primitive of
# that name. Fitted to the meshes' cross-sections (extents along the two other axes at sampled heights along the
# link; tests/test_collision_shapes.py holds the measured extents and checks these against them): capsules (fromto
# = the two ends of the axis, in the body frame of the left link; the right link's is mirrored in y) and spheres,
# the cheapest shapes in MuJoCo and MuJoCo Warp.
def _capsule(name: str, radius: float, end1: tuple, end2: tuple) -> dict:
    return {"name": name, "type": "capsule", "size": radius, "fromto": (*end1, *end2)}


def _sphere(name: str, radius: float, centre: tuple) -> dict:
    return {"name": name, "type": "sphere", "size": radius, "pos": centre}


FITTED_COLLISION_GEOMS: dict[str, list[dict]] = {
    # Two upright capsules side by side: the chest is wider (half-width 0.096-0.107 m) than deep (x -0.066 to
    # 0.083), which one capsule cannot be (the figures' one was 0.09 m wide and 0.18 m deep).
    "torso_collision": [
        _capsule("torso_left_collision", 0.073, (0.006, 0.029, 0.0875), (0.006, 0.029, 0.229)),
        _capsule("torso_right_collision", 0.073, (0.006, -0.029, 0.0875), (0.006, -0.029, 0.229)),
    ],
    # The thigh: a slim column (the mesh is 0.07-0.08 m across, the figures' capsule 0.11 m) and the knee motor's
    # housing behind its lower end. Both names hold "thigh_collision", the pose-library generator's name for the
    # thigh geoms that may rest on the seat.
    "left_thigh_collision": [
        _capsule("left_thigh_collision", 0.037, (0.0, 0.0, -0.035), (-0.017, 0.0, -0.128)),
        _sphere("left_lower_thigh_collision", 0.048, (-0.071, -0.006, -0.168)),
    ],
    # The upper arm with the elbow motor at its lower end; its top reaches the shoulder-roll housing above the link.
    "left_shoulder_yaw_collision": [
        _capsule("left_shoulder_yaw_collision", 0.031, (0.005, -0.005, -0.085), (0.005, -0.005, 0.034)),
    ],
    # The hand is flat (0.03 m thick, 0.08 m wide across the fingers): two capsules side by side in its plane,
    # curling towards -y at the finger tips as the mesh does.
    "left_hand_collision": [
        _capsule("left_hand_collision", 0.0236, (0.0677, 0.0048, -0.0118), (0.1437, -0.0074, -0.0118)),
        _capsule("left_hand_thumb_side_collision", 0.0236, (0.0677, 0.0048, 0.0243), (0.1437, -0.0074, 0.0243)),
    ],
}

# Body pairs whose collision shapes never collide, each with why: pairs whose shapes overlap within the robot's own
# range of motion where the real links do not touch (MuJoCo already leaves out parent-child pairs). Found by
# sweep_self_collision.py over the pose library's seated and standing references and 2000 random joint
# configurations, against the paper's released meshes; tests/test_self_collision.py checks that each still overlaps
# in every configuration and that no other pair touches in the zero pose.
_PELVIS_HIP_WHY = (
    "The pelvis sphere and the hip capsule overlap by 2-24 mm in every configuration, around the hip-pitch motor "
    "between the two links (the hip-roll link is the pelvis's grandchild, which MuJoCo's parent-child filter leaves "
    "colliding); the released meshes touch in 3-4% of random configurations and in no pose-library reference."
)
_ELBOW_WRIST_WHY = (
    "The forearm and wrist capsules overlap by 22 mm in every configuration, across the wrist-roll link between "
    "them (which has no collision shape); the released meshes never touch."
)
SELF_COLLISION_EXCLUDES = [
    *((("pelvis", f"{side}_hip_roll_link"), _PELVIS_HIP_WHY) for side in ("left", "right")),
    *(((f"{side}_elbow_link", f"{side}_wrist_pitch_link"), _ELBOW_WRIST_WHY) for side in ("left", "right")),
]

# Sole of the foot (ankle-roll-link frame): the foot capsules span x in [-0.064, 0.142], y in [-0.037, 0.037],
# and their bottom is at z = -0.035. The four touch zones split the sole into quadrants around (x_mid, y_mid);
# y_mid is nudged off 0 so a contact of the centre capsule (y = 0) falls in exactly one zone.
SOLE_X = (-0.070, 0.150)
SOLE_Y = (-0.045, 0.045)
SOLE_X_MID = 0.039
SOLE_Y_MID = 0.0005
SOLE_Z = (-0.050, -0.015)

# Default seat: the paper's seat box, 0.32 m deep (x from -0.42 to -0.10 with the pelvis origin at x = 0) and
# 0.5 m wide. Its height is a per-world model field at run time; this is only the compiled default.
SEAT_X = (-0.42, -0.10)
SEAT_HALF_WIDTH = 0.25
SEAT_HALF_HEIGHT = 0.20
DEFAULT_SEAT_TOP = 0.2944

PALETTE = {
    "pelvis": "0.25 0.25 0.28 1",
    "torso": "0.30 0.30 0.34 1",
    "leg": "0.75 0.75 0.78 1",
    "foot": "0.2 0.2 0.22 1",
    "arm": "0.70 0.70 0.74 1",
    "joint": "0.35 0.35 0.4 1",
}


def _f(values) -> str:
    return " ".join(f"{v:.9g}" for v in values)


def fitted_geoms(figures_geom: str) -> list[dict] | None:
    """FITTED_COLLISION_GEOMS' geoms in place of the figures' geom of that name (a right link's mirrored from the
    left one's), or None."""
    if figures_geom in FITTED_COLLISION_GEOMS:
        return FITTED_COLLISION_GEOMS[figures_geom]
    left = "left_" + figures_geom.removeprefix("right_")
    if not figures_geom.startswith("right_") or left not in FITTED_COLLISION_GEOMS:
        return None
    mirrored = []
    for g in FITTED_COLLISION_GEOMS[left]:
        m = dict(g, name="right_" + g["name"].removeprefix("left_"))
        for key in ("fromto", "pos"):
            if key in g:
                m[key] = tuple(0.0 - v if i % 3 == 1 else v for i, v in enumerate(g[key]))
        mirrored.append(m)
    return mirrored


def joint_kind(name: str) -> str:
    return name.removeprefix("left_").removeprefix("right_").removesuffix("_joint")


def _colour(body: str) -> str:
    if body == "pelvis":
        return PALETTE["pelvis"]
    if "torso" in body or "waist" in body:
        return PALETTE["torso"]
    if "ankle" in body:
        return PALETTE["foot"]
    if any(k in body for k in ("hip", "knee")):
        return PALETTE["leg"]
    return PALETTE["arm"]


class G1Writer:
    def __init__(self, fig: dict):
        self.fig = fig
        self.children: dict[str, list[dict]] = {}
        for b in fig["bodies"]:
            self.children.setdefault(b["parent"], []).append(b)
        self.joint_of = {j["body"]: j for j in fig["joints"]}
        self.geoms_of: dict[str, list[dict]] = {}
        for g in fig["collision_geoms"]:
            self.geoms_of.setdefault(g["body"], []).append(g)
        self.sites_of: dict[str, list[dict]] = {}
        for s in fig["sites"]:
            self.sites_of.setdefault(s["body"], []).append(s)
        self.armature = self._armature_by_kind()
        self.gains = self._gains_by_joint()

    def _armature_by_kind(self) -> dict[str, float]:
        act = self.fig["actuators"]
        out = {}
        for motor, kinds in act["joints_by_motor"].items():
            if motor.startswith("2x"):
                value = 2.0 * act["motor_types"][motor.split()[0][2:]]["armature"]
            else:
                value = act["motor_types"][motor]["armature"]
            for k in kinds:
                out[k] = value
        return out

    def _gains_by_joint(self) -> dict[str, tuple[float, float]]:
        pd = self.fig["pd_gains_reference"]
        kp = pd["kp"]["leg"] * 2 + pd["kp"]["waist"] + pd["kp"]["arm"] * 2
        kd = pd["kd"]["leg"] * 2 + pd["kd"]["waist"] + pd["kd"]["arm"] * 2
        return {name: (p, d) for name, p, d in zip(self.fig["joint_order"], kp, kd, strict=True)}

    def body_xml(self, b: dict, depth: int) -> list[str]:
        ind = "  " * depth
        name = b["name"]
        lines = [f'{ind}<body name="{name}" pos="{_f(b["pos"])}" quat="{_f(b["quat"])}">']
        inert = b["inertial"]
        lines.append(
            f'{ind}  <inertial pos="{_f(inert["pos"])}" quat="{_f(inert["quat"])}" mass="{inert["mass"]:.9g}" '
            f'diaginertia="{_f(inert["diaginertia"])}"/>'
        )
        if name == "pelvis":
            lines.append(f'{ind}  <freejoint name="floating_base"/>')
        elif name in self.joint_of:
            j = self.joint_of[name]
            kind = joint_kind(j["name"])
            lines.append(
                f'{ind}  <joint name="{j["name"]}" axis="{_f(j["axis"])}" range="{_f(j["range"])}" '
                f'armature="{self.armature[kind]:.9g}" actuatorfrcrange="{-self.torque(j["name"]):g} '
                f'{self.torque(j["name"]):g}"/>'
            )
        colour = _colour(name)
        geoms = self.geoms_of.get(name, [])
        for g in geoms:
            fitted = fitted_geoms(g["name"])
            for f in fitted or []:
                place = f'fromto="{_f(f["fromto"])}"' if "fromto" in f else f'pos="{_f(f["pos"])}"'
                lines.append(
                    f'{ind}  <geom name="{f["name"]}" class="col" type="{f["type"]}" size="{f["size"]:.9g}" '
                    f'{place} rgba="{colour}"/>'
                )
            if fitted is not None:
                continue
            size = [s for s in g["size"] if s > 0]
            cls = "foot" if "foot" in g["name"] else "col"
            lines.append(
                f'{ind}  <geom name="{g["name"]}" class="{cls}" type="{g["type"]}" size="{_f(size)}" '
                f'pos="{_f(g["pos"])}" quat="{_f(g["quat"])}" rgba="{colour}"/>'
            )
        if not geoms:
            # Links without a collision primitive still get a small visual so the robot reads as a whole.
            lines.append(f'{ind}  <geom class="visual" type="sphere" size="0.03" rgba="{PALETTE["joint"]}"/>')
        if name == "torso_link":
            lines.append(
                f'{ind}  <geom class="visual" type="box" size="0.05 0.09 0.11" pos="0.0 0 0.2" rgba="{colour}"/>'
            )
        for s in self.sites_of.get(name, []):
            lines.append(f'{ind}  <site name="{s["name"]}" pos="{_f(s["pos"])}" size="0.01" rgba="1 0.3 0.3 1"/>')
        if name.endswith("ankle_roll_link"):
            lines += self.sole_sites(name.split("_")[0], ind + "  ")
        if name == "pelvis":
            lines.append(
                f'{ind}  <site name="pelvis_touch" type="box" pos="0 0 -0.13" size="0.09 0.09 0.04" '
                f'rgba="0.3 0.8 0.3 0.2"/>'
            )
        for c in self.children.get(name, []):
            lines += self.body_xml(c, depth + 1)
        lines.append(f"{ind}</body>")
        return lines

    def sole_sites(self, side: str, ind: str) -> list[str]:
        zc, zh = (SOLE_Z[0] + SOLE_Z[1]) / 2, (SOLE_Z[1] - SOLE_Z[0]) / 2
        out = []
        for xname, (x0, x1) in (("toe", (SOLE_X_MID, SOLE_X[1])), ("heel", (SOLE_X[0], SOLE_X_MID))):
            for yname, (y0, y1) in (("left", (SOLE_Y_MID, SOLE_Y[1])), ("right", (SOLE_Y[0], SOLE_Y_MID))):
                pos = ((x0 + x1) / 2, (y0 + y1) / 2, zc)
                size = ((x1 - x0) / 2, (y1 - y0) / 2, zh)
                out.append(
                    f'{ind}<site name="{side}_{xname}_{yname}_touch" type="box" pos="{_f(pos)}" '
                    f'size="{_f(size)}" rgba="0.3 0.8 0.3 0.2"/>'
                )
        return out

    def torque(self, joint: str) -> float:
        return float(self.fig["torque_limits_Nm_by_joint_kind"][joint_kind(joint)])

    def robot_xml(self) -> str:
        f = self.fig
        body_lines = []
        for b in self.children["world"]:
            body_lines += self.body_xml(b, 2)
        excludes = []
        for (body1, body2), why in SELF_COLLISION_EXCLUDES:
            excludes += [f"    <!-- {line} -->" for line in textwrap.wrap(why, 108)]
            excludes.append(f'    <exclude body1="{body1}" body2="{body2}"/>')
        actuators = []
        for name in f["joint_order"]:
            kp, kd = self.gains[name]
            lim = self.torque(name)
            actuators.append(
                f'    <position name="{name.removesuffix("_joint")}" joint="{name}" kp="{kp:g}" kv="{kd:g}" '
                f'forcelimited="true" forcerange="{-lim:g} {lim:g}" inheritrange="1"/>'
            )
        sensors = [
            '    <gyro name="imu_gyro" site="imu_in_torso"/>',
            '    <accelerometer name="imu_acc" site="imu_in_torso"/>',
        ]
        for side in ("left", "right"):
            for x in ("toe", "heel"):
                for y in ("left", "right"):
                    sensors.append(f'    <touch name="{side}_{x}_{y}_touch" site="{side}_{x}_{y}_touch"/>')
        sensors.append('    <touch name="pelvis_touch" site="pelvis_touch"/>')
        return "\n".join(
            [
                "<!-- Generated by generate_mjcf.py from the G1 29-DoF figures; edit the generator, not this file. -->",
                '<mujoco model="g1_29dof">',
                '  <compiler angle="radian" autolimits="true"/>',
                "  <default>",
                '    <geom condim="3" friction="0.9 0.02 0.01" solref="0.01 1" solimp="0.9 0.95 0.001"/>',
                f'    <default class="col"><geom {ROBOT_BITS} group="2"/></default>',
                f'    <default class="foot"><geom {ROBOT_BITS} group="2" friction="1.0 0.02 0.01"/></default>',
                '    <default class="visual"><geom contype="0" conaffinity="0" group="1" mass="0" density="0"/>'
                "</default>",
                '    <site group="4"/>',
                "  </default>",
                "  <worldbody>",
                *body_lines,
                "  </worldbody>",
                "  <contact>",
                *excludes,
                "  </contact>",
                "  <actuator>",
                *actuators,
                "  </actuator>",
                "  <sensor>",
                *sensors,
                "  </sensor>",
                "</mujoco>",
                "",
            ]
        )


def _scene(model: str, about: str, world: str = "", assets: str = "", sensors: str = "") -> str:
    """A G1 scene: the robot, the physics options, the floor, the light and the side camera that every scene has,
    and `world` / `assets` / `sensors`, the scene's own lines."""
    sensor_block = f"\n  <sensor>\n{sensors}  </sensor>" if sensors else ""
    return f"""<!-- Generated by generate_mjcf.py: {about} -->
<mujoco model="{model}">
  <include file="g1_29dof.xml"/>
  <option timestep="0.002" integrator="implicitfast" cone="pyramidal" solver="Newton" iterations="10"
          ls_iterations="20"/>
  <size memory="10M"/>
  <visual>
    <global offwidth="1280" offheight="720" azimuth="90" elevation="-10"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.6 0.6 0.6" specular="0.1 0.1 0.1"/>
  </visual>
  <asset>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.55 0.65 0.8" rgb2="0.95 0.95 0.97" width="256"
             height="256"/>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.82 0.82 0.84" rgb2="0.72 0.72 0.75" width="512"
             height="512"/>
    <material name="grid" texture="grid" texrepeat="8 8" reflectance="0.05"/>
{assets}  </asset>
  <worldbody>
    <light pos="1 -1 3" dir="-0.3 0.3 -1" directional="true"/>
    <geom name="floor" type="plane" size="0 0 0.05" material="grid" {WORLD_BITS}/>
{world}    <camera name="side" pos="0.0 -2.9 0.85" xyaxes="1 0 0 0 0.08 1" fovy="40" mode="fixed"/>
  </worldbody>{sensor_block}
</mujoco>
"""


def floor_scene_xml() -> str:
    """The G1 on a bare floor (g1_stand): the robot's own sensors only."""
    return _scene("g1_floor_scene", "the G1 on a bare floor (no chair).")


def scene_xml(seat_top: float = DEFAULT_SEAT_TOP) -> str:
    """The sit-to-stand scene (g1_sts): the bare floor's, and the chair's seat and its contact sensor."""
    sx = ((SEAT_X[0] + SEAT_X[1]) / 2, (SEAT_X[1] - SEAT_X[0]) / 2)
    seat = f"""    <geom name="seat" type="box" size="{sx[1]:g} {SEAT_HALF_WIDTH:g} {SEAT_HALF_HEIGHT:g}"
          pos="{sx[0]:g} 0 {seat_top - SEAT_HALF_HEIGHT:.6g}" material="wood" {WORLD_BITS}/>
"""
    sensors = (
        "    <!-- The seat's whole load, wherever it bears on the robot (pelvis or hip links): a touch sensor counts "
        "only\n         its own body's geoms. Net contact force on the robot (world frame), its force-weighted point, "
        'contacts. -->\n    <contact name="seat_contact" geom1="seat" data="found force pos" reduce="netforce"/>\n'
    )
    return _scene(
        "g1_sts_scene",
        "the sit-to-stand scene (floor, a chair whose seat height is set per\n     world at run time through the "
        "seat geom's position, the G1).",
        world=seat,
        assets='    <material name="wood" rgba="0.55 0.38 0.22 1"/>\n',
        sensors=sensors,
    )


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--figures", type=Path, default=DEFAULT_FIGURES)
    p.add_argument("--out", type=Path, default=HERE)
    args = p.parse_args()
    if not args.figures.is_file():
        raise SystemExit(f"figures file not found: {args.figures} (pass --figures PATH)")
    fig = json.loads(args.figures.read_text())
    args.out.mkdir(parents=True, exist_ok=True)
    written = {
        "g1_29dof.xml": G1Writer(fig).robot_xml(),
        "scene_floor.xml": floor_scene_xml(),
        "scene_sts.xml": scene_xml(),
    }
    for name, text in written.items():
        (args.out / name).write_text(text)
    print("wrote " + ", ".join(str(args.out / name) for name in written))


if __name__ == "__main__":
    main()
