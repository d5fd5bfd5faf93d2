"""Writes our MJCF of the 29-DoF Unitree G1 and its sit-to-stand scene from the published figures.

    python resources/robots/g1/generate_mjcf.py [--figures ../shared/reference/g1_29dof_figures.json]

The figures file (bodies, inertias, joint axes/ranges, torque limits, armature, collision primitives, sites, PD
gains) is the only input; the XML files next to this script are its output and are committed, so users never
need the figures. Rerun after changing the figures or the modelling choices below.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

HERE = Path(__file__).resolve().parent
DEFAULT_FIGURES = HERE.parents[2].parent / "shared" / "reference" / "g1_29dof_figures.json"

# Collision bits: the robot collides with the floor and the seat, not with itself (self-contact is checked
# separately by the pose-library generator, and leaving it out of the rollout keeps contacts per world low).
ROBOT_BITS = 'contype="2" conaffinity="1"'
WORLD_BITS = 'contype="1" conaffinity="2"'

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
        excludes = [f'    <exclude body1="{e["body1"]}" body2="{e["body2"]}"/>' for e in f["contact_excludes"]]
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
                '    <default class="visual"><geom contype="0" conaffinity="0" group="1" mass="0" density="0"/></default>',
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


def scene_xml(seat_top: float = DEFAULT_SEAT_TOP) -> str:
    sx = ((SEAT_X[0] + SEAT_X[1]) / 2, (SEAT_X[1] - SEAT_X[0]) / 2)
    return f"""<!-- Generated by generate_mjcf.py: the sit-to-stand scene (floor, a chair whose seat height is set per
     world at run time through the seat geom's position, the G1). -->
<mujoco model="g1_sts_scene">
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
    <material name="wood" rgba="0.55 0.38 0.22 1"/>
  </asset>
  <worldbody>
    <light pos="1 -1 3" dir="-0.3 0.3 -1" directional="true"/>
    <geom name="floor" type="plane" size="0 0 0.05" material="grid" {WORLD_BITS}/>
    <geom name="seat" type="box" size="{sx[1]:g} {SEAT_HALF_WIDTH:g} {SEAT_HALF_HEIGHT:g}"
          pos="{sx[0]:g} 0 {seat_top - SEAT_HALF_HEIGHT:.6g}" material="wood" {WORLD_BITS}/>
    <camera name="side" pos="0.0 -2.9 0.85" xyaxes="1 0 0 0 0.08 1" fovy="40" mode="fixed"/>
  </worldbody>
  <sensor>
    <!-- The seat's whole load, wherever it bears on the robot (pelvis or hip links): a touch sensor counts only
         its own body's geoms. Net contact force on the robot (world frame), its force-weighted point, contacts. -->
    <contact name="seat_contact" geom1="seat" data="found force pos" reduce="netforce"/>
  </sensor>
</mujoco>
"""


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--figures", type=Path, default=DEFAULT_FIGURES)
    p.add_argument("--out", type=Path, default=HERE)
    args = p.parse_args()
    if not args.figures.is_file():
        raise SystemExit(f"figures file not found: {args.figures} (pass --figures PATH)")
    fig = json.loads(args.figures.read_text())
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "g1_29dof.xml").write_text(G1Writer(fig).robot_xml())
    (args.out / "scene_sts.xml").write_text(scene_xml())
    print(f"wrote {args.out / 'g1_29dof.xml'} and {args.out / 'scene_sts.xml'}")


if __name__ == "__main__":
    main()
