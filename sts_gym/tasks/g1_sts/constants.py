"""The sit-to-stand figures more than one module needs, each defined here once (values: the paper's, in
``g1_29dof_figures.json``, or fitted to our model where said)."""

from __future__ import annotations

# The G1's head site height standing straight (sts_gym/robots/g1.py), here beside the figures derived from it.
from sts_gym.robots.g1 import H_STAND

__all__ = ["FEASIBLE_SEAT_RANGE", "HEAD_GATE", "H_STAND", "LANE0_SEAT_TOP", "LANE_OFFSETS"]

# The paper's head gate (paper_protocol_figures.head_gate_m): 0.96 h_stand, which equals the seated head height of
# the lowest chair plus 85% of its rise. G1Sts derives its training gate from its own pose library instead
# (curriculum.gate_rise_fraction of the library's lane-0 rise).
HEAD_GATE = 1.2706

# Chair lanes: seat-top offsets above lane 0 (paper_chair_lanes.offsets_above_lane0_m).
LANE_OFFSETS = (0.0, 0.01, 0.02, 0.03, 0.04, 0.05, 0.075, 0.1)
# Lane 0 fitted to our model by fit_lane0_seat_height() (deep seat; rounded to 0.1 mm). A test keeps them in step.
LANE0_SEAT_TOP = 0.3053
# Seat tops the pose generator accepts (nominal +- jitter; outside: ValueError before any work), and so the seat
# heights a loaded library may hold. Probed on our model: on lower seats the IK runs out of knee/ankle range more
# and more often (0.10 m: ~45 % of candidates), above ~0.435 m the thighs slope down so steeply that the hip
# capsules cut into the seat even with the pelvis on its front edge. Inside the range a per-height calibration
# and a pilot draw still raise ValueError if it fails.
FEASIBLE_SEAT_RANGE = (0.12, 0.43)
