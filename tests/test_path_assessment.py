"""perception.path_assessment: which sightings are in the robot's corridor, and when the
path counts as blocked."""

from __future__ import annotations

import math

from alpha_n_daemon.messages import PathState, Sighting
from alpha_n_daemon.perception.path_assessment import assess_path, in_corridor


def ahead(forward: float, lateral: float, width: float = 0.2,
          span: tuple[float, float] | None = None) -> Sighting:
    return Sighting("box", 0.9, math.atan2(lateral, forward), math.hypot(forward, lateral),
                    width, lateral_span_m=span)


def test_without_a_span_the_width_is_centred_on_the_bearing() -> None:
    assert in_corridor(ahead(1.0, 0.0), 0.2)
    assert in_corridor(ahead(1.0, 0.29), 0.2)  # its near side at 0.19
    assert not in_corridor(ahead(1.0, 0.31), 0.2)
    assert not in_corridor(ahead(1.0, -0.31), 0.2)
    assert not in_corridor(ahead(-0.5, 0.0), 0.2)  # behind the camera


def test_a_span_decides_where_the_sides_are() -> None:
    # centre and width would say "in" (near side at 0.15); the sides say it is beside
    assert not in_corridor(ahead(1.0, 0.25, span=(0.21, 0.40)), 0.2)
    assert in_corridor(ahead(1.0, 0.25, span=(0.19, 0.40)), 0.2)
    assert in_corridor(ahead(1.0, -0.25, span=(-0.40, -0.19)), 0.2)
    assert not in_corridor(ahead(1.0, -0.25, span=(-0.40, -0.21)), 0.2)
    assert in_corridor(ahead(1.0, 0.0, span=(-0.5, 0.5)), 0.2)  # straddles the path


def test_blocked_when_the_nearest_in_corridor_sighting_is_within_the_stop_distance() -> None:
    beside = ahead(0.4, 0.25, span=(0.22, 0.5))
    in_path_far = ahead(1.2, 0.0)
    r = assess_path([beside, in_path_far], 0.2, 0.8, frame_captured_at=1.0, latency_s=0.05,
                    now=1.1)
    assert r.state is PathState.CLEAR and r.nearest is in_path_far
    r = assess_path([beside, in_path_far], 0.2, 1.5, 1.0, 0.05, 1.1)
    assert r.state is PathState.BLOCKED and r.nearest is in_path_far
    assert r.sightings == (beside, in_path_far) and r.latency_s == 0.05
