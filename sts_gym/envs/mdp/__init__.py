"""Humanoid pieces that more than one task uses, below the tasks (as mjlab's `envs/mdp/`): centre of pressure,
support hull and capture point (`cop`, and the support hull centroid as a Warp kernel in `cop_warp`) and the
trajectory metrics (`metrics`). Nothing here names a task or imports one."""

from .cop import (
    capture_point,
    centre_of_pressure,
    point_in_support_polygon,
    support_hull,
    support_hull_area_centroid,
    support_hull_centroid,
)

__all__ = [
    "capture_point",
    "centre_of_pressure",
    "point_in_support_polygon",
    "support_hull",
    "support_hull_area_centroid",
    "support_hull_centroid",
]
