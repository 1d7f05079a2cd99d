"""Re-calibration at a tag: snap the odometry to the tag's node, unless the read is suspect.

A tag lies at its node's position; when the reader sits `reader_offset_m` ahead of the axle,
the axle was that far behind the tag at the moment of the read. The correction is measured
against the pose *at the read's time* and then applied to the current pose, so the motion
since the read is kept. A tag read on the move is first read at the edge of the antenna's
field, `read_range_m` before the antenna is over it; that lead is allowed for. Gates (why a read is not snapped to):
- the read is older than the pose history (stale);
- the node is farther from the odometry pose than `gate_m` (a wrong or misplaced tag, or
  odometry already lost: relocation, not a small correction, is what helps then).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from alpha_n_daemon.localization.odometry import Odometry


@dataclass(frozen=True, slots=True)
class Recalibration:
    applied: bool
    correction_m: float  # length of the (would-be) correction
    reason: str  # "snapped" or why not


def recalibrate(odometry: Odometry, tag_xy: tuple[float, float], read_t: float,
                reader_offset_m: float, read_range_m: float, gate_m: float) -> Recalibration:
    then = odometry.pose_at(read_t)
    if then is None:
        return Recalibration(False, math.nan, "stale read: older than the pose history")
    antenna_x = tag_xy[0] - reader_offset_m * math.cos(then.theta)
    antenna_y = tag_xy[1] - reader_offset_m * math.sin(then.theta)
    # A moving antenna first reads a tag when the tag enters its field, `read_range_m` ahead
    # along the direction of travel, not when it is right over it.
    direction = odometry.travel_direction(read_t)
    if direction is not None:
        antenna_x -= read_range_m * direction[0]
        antenna_y -= read_range_m * direction[1]
    dx, dy = antenna_x - then.x, antenna_y - then.y
    size = math.hypot(dx, dy)
    if size > gate_m:
        return Recalibration(False, size, f"tag is {size:.2f} m from the odometry pose (gate {gate_m:g} m)")
    odometry.shift(dx, dy)
    return Recalibration(True, size, "snapped")
