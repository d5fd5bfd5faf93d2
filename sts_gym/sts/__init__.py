"""Sit-to-stand task helpers: centre of pressure / support hull, the assist curriculum, the shared figures
(`constants`) and the IK pose library (`poses`, imported from its modules: nothing of it is loaded here)."""

from .cop import (
    capture_point,
    centre_of_pressure,
    point_in_support_polygon,
    support_hull,
    support_hull_area_centroid,
    support_hull_centroid,
)
from .curriculum import DEFAULT_LANE_TABLE, AssistCurriculum

__all__ = [
    "DEFAULT_LANE_TABLE",
    "AssistCurriculum",
    "capture_point",
    "centre_of_pressure",
    "point_in_support_polygon",
    "support_hull",
    "support_hull_area_centroid",
    "support_hull_centroid",
]
