"""Other foot contacts than the model file's: small spheres in place of each foot body's collision geoms.

The model file's collision geoms on the foot bodies stop colliding (they stay as visuals, so the feet still
render) and spheres take over, with their own friction, priority and solref. Nothing else in the model changes.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

# A sphere's lowest point may sit this far from the sole of the geoms it replaces (m): the pose library's seated
# and standing poses put the soles on the floor, so moving the sole would start every episode in or above it.
SOLE_TOLERANCE = 1e-3


class FootContactError(ValueError):
    """Foot contacts that cannot replace the model's: no collision geom on a foot body, a moved sole, bad values."""


@dataclass(frozen=True)
class FootSpheres:
    """Spheres that take over a foot body's contacts, the same on every foot (centres in the foot body's frame).

    MuJoCo combines two geoms' contact parameters by `priority`: with a higher priority than the floor's, the
    spheres' friction, solref and condim are the contact's.
    """

    centres: tuple[tuple[float, float, float], ...]
    radius: float
    friction: tuple[float, float, float]  # sliding, torsional, rolling
    priority: int = 0
    condim: int = 3
    solref: tuple[float, float] = (0.02, 1.0)  # MuJoCo's default

    def __post_init__(self) -> None:
        if not self.centres or any(len(c) != 3 for c in self.centres):
            raise FootContactError(f"foot spheres: centres must be one or more (x, y, z), got {self.centres!r}")
        if not self.radius > 0:
            raise FootContactError(f"foot spheres: radius must be > 0, got {self.radius!r}")
        if len(self.friction) != 3 or not all(f >= 0 for f in self.friction):
            raise FootContactError(f"foot spheres: friction must be 3 values >= 0, got {self.friction!r}")
        if self.condim not in (1, 3, 4, 6):
            raise FootContactError(f"foot spheres: condim must be 1, 3, 4 or 6, got {self.condim!r}")

    @classmethod
    def from_config(cls, name: str, values: dict) -> FootSpheres:
        """From a config dict (the fields above; lists for tuples), naming the set in any error."""
        try:
            spheres = cls(
                **{
                    k: tuple(map(tuple, v)) if k == "centres" else tuple(v) if isinstance(v, list) else v
                    for k, v in values.items()
                }
            )
        except TypeError as e:
            raise FootContactError(
                f"asset.foot_contact_sets[{name!r}]: {e}; fields: centres, radius, friction, priority, condim, solref"
            ) from None
        except FootContactError as e:
            raise FootContactError(f"asset.foot_contact_sets[{name!r}]: {e}") from None
        return spheres


def _is_collision(geom: mujoco.MjsGeom) -> bool:
    return bool(geom.contype or geom.conaffinity)


def sole_heights(mjm: mujoco.MjModel, foot_bodies: list[str]) -> np.ndarray:
    """(len(foot_bodies),) the lowest point of each foot body's colliding geoms, in the body's own frame (m).

    From each geom's bounding box in its frame, turned into the body's: exact for spheres and for boxes and
    capsules whose axes lie along the body's, a little low for tilted ones.
    """
    out = []
    for name in foot_bodies:
        body = mjm.body(name).id
        geoms = np.flatnonzero((mjm.geom_bodyid == body) & ((mjm.geom_contype | mjm.geom_conaffinity) > 0))
        if len(geoms) == 0:
            raise FootContactError(f"foot body {name!r} has no colliding geom")
        lowest = np.inf
        for g in geoms:
            rot = np.zeros(9)
            mujoco.mju_quat2Mat(rot, mjm.geom_quat[g])
            row_z = rot.reshape(3, 3)[2]
            centre, half = mjm.geom_aabb[g, :3], mjm.geom_aabb[g, 3:]
            lowest = min(lowest, mjm.geom_pos[g, 2] + row_z @ centre - np.abs(row_z) @ half)
        out.append(lowest)
    return np.asarray(out)


def replace_foot_collisions(spec: mujoco.MjSpec, foot_bodies: list[str], spheres: FootSpheres) -> None:
    """In `spec`, make each foot body's colliding geoms visual only and add `spheres` to the body in their place,
    with the collision bits and group of the geoms they replace."""
    for name in foot_bodies:
        body = spec.body(name)
        if body is None:
            raise FootContactError(f"foot body {name!r} is not in the model")
        old = [g for g in body.geoms if _is_collision(g)]
        if not old:
            raise FootContactError(f"foot body {name!r} has no colliding geom to replace")
        contype, conaffinity, group = old[0].contype, old[0].conaffinity, old[0].group
        for g in old:
            g.contype = g.conaffinity = 0
        for i, centre in enumerate(spheres.centres):
            s = body.add_geom()
            s.name = f"{name}_contact_sphere{i}"
            s.type = mujoco.mjtGeom.mjGEOM_SPHERE
            s.size = [spheres.radius, 0.0, 0.0]
            s.pos = list(centre)
            s.friction = list(spheres.friction)
            s.priority = spheres.priority
            s.condim = spheres.condim
            s.solref = list(spheres.solref)
            s.contype, s.conaffinity, s.group = contype, conaffinity, group
            s.rgba = [0.9, 0.4, 0.1, 1.0]


def load_with_foot_spheres(
    path: str | Path, foot_bodies: list[str], spheres: FootSpheres
) -> tuple[mujoco.MjModel, mujoco.MjModel]:
    """(the model with `spheres` as its foot contacts, the model as the file compiles it). Raises
    FootContactError if the spheres would move a sole by more than SOLE_TOLERANCE."""
    spec = mujoco.MjSpec.from_file(str(path))
    as_file = spec.compile()
    replace_foot_collisions(spec, foot_bodies, spheres)
    edited = spec.compile()
    before, after = sole_heights(as_file, foot_bodies), sole_heights(edited, foot_bodies)
    moved = np.abs(after - before)
    if moved.max() > SOLE_TOLERANCE:
        worst = int(moved.argmax())
        raise FootContactError(
            f"the foot spheres put the sole of {foot_bodies[worst]!r} at z = {after[worst]:.4f} m in its frame, the "
            f"model's is at {before[worst]:.4f} m: the pose library's poses would start in or above the floor; "
            f"move the centres (or the radius) so that the lowest sphere touches z = {before[worst]:.4f}"
        )
    return edited, as_file
