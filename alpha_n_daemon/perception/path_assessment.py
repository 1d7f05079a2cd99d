"""Is the path ahead blocked? Sightings in the robot frame -> an ObstacleReport.

The robot sweeps a corridor as wide as its footprint plus a margin straight ahead. A sighting
is in that corridor when any part of it (its lateral span when the sighting has one, else
its width across the line of sight) comes within the half-width of the centre line; the
path is blocked when such an obstacle is nearer than the stop distance.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from alpha_n_daemon.messages import ObstacleReport, PathState, Sighting


def forward_and_lateral(s: Sighting) -> tuple[float, float]:
    return s.distance_m * math.cos(s.bearing_rad), s.distance_m * math.sin(s.bearing_rad)


def in_corridor(s: Sighting, half_width_m: float) -> bool:
    forward, lateral = forward_and_lateral(s)
    if forward <= 0:
        return False
    if s.lateral_span_m is not None:
        right, left = s.lateral_span_m
        return right <= half_width_m and left >= -half_width_m
    return abs(lateral) - 0.5 * s.width_m <= half_width_m


def assess_path(
    sightings: Sequence[Sighting],
    half_width_m: float,
    stop_distance_m: float,
    frame_captured_at: float,
    latency_s: float,
    now: float,
) -> ObstacleReport:
    ahead = [s for s in sightings if in_corridor(s, half_width_m)]
    nearest = min(ahead, key=lambda s: forward_and_lateral(s)[0], default=None)
    blocked = nearest is not None and forward_and_lateral(nearest)[0] <= stop_distance_m
    return ObstacleReport(
        state=PathState.BLOCKED if blocked else PathState.CLEAR,
        nearest=nearest,
        sightings=tuple(sightings),
        frame_captured_at=frame_captured_at,
        latency_s=latency_s,
        t=now,
    )


def unknown_report(now: float, captured_at: float | None = None) -> ObstacleReport:
    return ObstacleReport(PathState.UNKNOWN, None, (), now if captured_at is None else captured_at,
                          0.0, now)
