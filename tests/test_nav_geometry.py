"""Free space of corridor maps, wall segments, point-segment distances, kinematics.

Reference values come from an independent brute force: point-in-axis-aligned-rectangle
tests written here and ray marching to find the distance to the boundary of the union.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from alpha_n_daemon.navigation.geometry import (
    CorridorSpec,
    FreeSpace,
    free_space_from_floor_map,
    point_segment_distances,
    point_segment_offsets,
)
from alpha_n_daemon.navigation.kinematics import (
    integrate_pose,
    twist_from_wheel_rpm,
    unicycle_arcs,
    wheel_rpm_from_twist,
    wrap_angle,
)

W = 1.2  # corridor width
H = W / 2


def _axis_rects(corridors: list[tuple[tuple[float, float], tuple[float, float]]]):
    """Independent model: each axis-aligned corridor as (xmin, xmax, ymin, ymax), extended
    by half the width past both nodes."""
    rects = []
    for (ax, ay), (bx, by) in corridors:
        rects.append(
            (min(ax, bx) - H, max(ax, bx) + H, min(ay, by) - H, max(ay, by) + H)
        )
    return rects


def _inside(rects, x: float, y: float) -> bool:
    return any(x0 <= x <= x1 and y0 <= y <= y1 for x0, x1, y0, y1 in rects)


def _brute_clearance(rects, x: float, y: float) -> float:
    """Distance to the boundary of the union by marching rays in 360 directions, refined
    by bisection: at least the true distance, and within a few mm of it (1 degree rays)."""
    best = math.inf
    for a in np.linspace(0.0, 2.0 * math.pi, 360, endpoint=False):
        c, s = math.cos(a), math.sin(a)
        lo, hi = 0.0, None
        r = 0.0
        while r < 1.5:
            r += 0.02
            if not _inside(rects, x + c * r, y + s * r):
                hi = r
                break
            lo = r
        if hi is None:
            continue
        for _ in range(16):
            mid = 0.5 * (lo + hi)
            if _inside(rects, x + c * mid, y + s * mid):
                lo = mid
            else:
                hi = mid
        best = min(best, hi)
    return best


L_MAP = [((0.0, 0.0), (4.0, 0.0)), ((4.0, 0.0), (4.0, 4.0))]
T_MAP = [((0.0, 0.0), (4.0, 0.0)), ((4.0, 0.0), (8.0, 0.0)), ((4.0, 0.0), (4.0, 3.0))]
PLUS_MAP = [
    ((0.0, 0.0), (3.0, 0.0)),
    ((3.0, 0.0), (6.0, 0.0)),
    ((3.0, -3.0), (3.0, 0.0)),
    ((3.0, 0.0), (3.0, 3.0)),
]


@pytest.mark.parametrize("corridors", [L_MAP, T_MAP, PLUS_MAP], ids=["L", "T", "plus"])
def test_clearance_matches_brute_force_boundary_distance(corridors):
    space = FreeSpace.from_corridors([CorridorSpec(a, b, W) for a, b in corridors])
    rects = _axis_rects(corridors)
    rng = np.random.default_rng(7)
    # points around the junction at (4, 0) / (3, 0), where openings matter most
    jx = corridors[1][0][0]
    pts = np.column_stack(
        [rng.uniform(jx - 1.0, jx + 1.0, 16), rng.uniform(-1.0, 1.0, 16)]
    )
    got = space.clearance(pts)
    for (x, y), g in zip(pts, got):
        inside = _inside(rects, x, y)
        assert bool(space.contains(np.array([x, y]))) == inside
        if inside:
            # sampled directions can only miss the nearest point, never go below it
            ref = _brute_clearance(rects, x, y)
            assert ref - 5e-3 <= g <= ref + 1e-3
        else:
            assert g < 0.0


def test_junction_has_no_wall_across_the_turn_and_inner_corner_is_exact():
    space = FreeSpace.from_corridors([CorridorSpec(a, b, W) for a, b in L_MAP])
    # the node centre of an L: 0.6 m to the outer walls, nothing closer
    assert space.clearance(np.array([4.0, 0.0])) == pytest.approx(H)
    # near the inner corner (3.4, 0.6) the nearest boundary is the corner point itself;
    # a max-over-rectangles estimate would say 0.1 here
    assert space.clearance(np.array([3.5, 0.5])) == pytest.approx(math.hypot(0.1, 0.1))
    # just outside, in the wall: 0.1 above the horizontal corridor's top wall
    assert space.clearance(np.array([3.3, 0.7])) == pytest.approx(-0.1)
    # no wall segment passes through the open junction square's inner edges
    mid_open = np.array([[4.0, H - 0.01], [H + 3.4 - 0.01, 0.0]])
    assert (space.wall_distance(mid_open) > 0.3).all()


def test_dead_end_gets_a_cap_wall_half_a_width_behind_the_node():
    space = FreeSpace.from_corridors([((0.0, 0.0), (5.0, 0.0))], default_width_m=W)
    assert space.clearance(np.array([-0.5, 0.0])) == pytest.approx(0.1)
    assert space.clearance(np.array([5.5, 0.0])) == pytest.approx(0.1)
    assert space.clearance(np.array([2.5, 0.2])) == pytest.approx(0.4)
    assert space.clearance(np.array([2.5, 0.7])) == pytest.approx(-0.1)


def test_collinear_corridors_share_walls_without_a_seam():
    space = FreeSpace.from_corridors(
        [((0.0, 0.0), (2.0, 0.0), W), ((2.0, 0.0), (4.0, 0.0), W)]
    )
    # at the shared node, the caps of both rectangles lie inside the other: no wall there
    assert space.clearance(np.array([2.0, 0.0])) == pytest.approx(H)
    assert space.clearance(np.array([2.55, 0.0])) == pytest.approx(H)


def test_diagonal_corridor_uses_its_own_axis():
    space = FreeSpace.from_corridors([((0.0, 0.0), (3.0, 3.0), 1.0)])
    # on the centre line, half a width from the side walls
    assert space.clearance(np.array([1.5, 1.5])) == pytest.approx(0.5)
    # 0.3 m off the centre line, perpendicular
    n = np.array([-1.0, 1.0]) / math.sqrt(2.0)
    assert space.clearance(np.array([1.5, 1.5]) + 0.3 * n) == pytest.approx(0.2)


def test_local_crop_answers_like_the_whole_map():
    # a 5 x 5 grid map: big enough that `local` really crops
    corridors = []
    for i in range(5):
        for j in range(4):
            corridors.append(((2.0 * j, 2.0 * i), (2.0 * j + 2.0, 2.0 * i)))
            corridors.append(((2.0 * i, 2.0 * j), (2.0 * i, 2.0 * j + 2.0)))
    space = FreeSpace.from_corridors(corridors, default_width_m=W)
    centre = (4.3, 3.9)
    local = space.local(centre, 2.0)
    assert len(local.walls) < len(space.walls)
    rng = np.random.default_rng(3)
    ang = rng.uniform(0, 2 * math.pi, 200)
    rad = rng.uniform(0, 1.0, 200)
    pts = np.column_stack(
        [centre[0] + rad * np.cos(ang), centre[1] + rad * np.sin(ang)]
    )
    full = space.clearance(pts)
    crop = local.clearance(pts)
    close = np.abs(full) < 1.0  # exact within the distance to the crop disc's edge
    np.testing.assert_allclose(crop[close], full[close], atol=1e-12)
    np.testing.assert_array_equal(local.contains(pts), space.contains(pts))


class _Arc:
    def __init__(self, a: str, b: str, width_m: float) -> None:
        self.from_id, self.to_id, self.width_m = a, b, width_m


class _FloorMap:
    """The two methods of planning.floor_map.FloorMap that the conversion uses."""

    def __init__(self) -> None:
        self._pos = {"A": (0.0, 0.0), "B": (4.0, 0.0), "C": (4.0, -3.0)}

    def corridors(self):
        return [_Arc("A", "B", 1.2), _Arc("B", "C", 1.0)]

    def position_m(self, node_id: str):
        return self._pos[node_id]


def test_free_space_from_a_floor_map_uses_node_positions_and_widths():
    space = free_space_from_floor_map(_FloorMap())
    assert len(space.centers) == 2
    assert space.clearance(np.array([2.0, 0.0])) == pytest.approx(0.6)
    assert space.clearance(np.array([4.0, -1.5])) == pytest.approx(0.5)
    assert not space.contains(np.array([2.0, -1.5]))


def test_unbounded_space_is_all_free():
    space = FreeSpace.unbounded()
    pts = np.array([[0.0, 0.0], [1e3, -1e3]])
    assert space.contains(pts).all()
    assert np.isinf(space.clearance(pts)).all()


@pytest.mark.parametrize(
    "corridor, message",
    [
        (((1.0, 1.0), (1.0, 1.0), 1.0), "coincide"),
        (((0.0, 0.0), (1.0, 0.0), 0.0), "width_m must be > 0"),
        (((0.0, 0.0), (float("nan"), 0.0), 1.0), "finite"),
    ],
)
def test_bad_corridors_are_rejected_with_the_reason(corridor, message):
    with pytest.raises(ValueError, match=message):
        FreeSpace.from_corridors([corridor])


def test_point_segment_distance_matches_a_scalar_reference():
    rng = np.random.default_rng(11)
    pts = rng.uniform(-2, 2, (40, 2))
    a = rng.uniform(-2, 2, (7, 2))
    b = rng.uniform(-2, 2, (7, 2))
    b[3] = a[3]  # a degenerate segment is a point

    def ref(p, a_, b_):
        # closest point by dense sampling of the segment, then exact refinement of t
        ts = np.linspace(0.0, 1.0, 2001)
        q = a_[None, :] + ts[:, None] * (b_ - a_)[None, :]
        return float(np.min(np.hypot(*(q - p).T)))

    got = point_segment_distances(pts, a, b)
    assert got.shape == (40, 7)
    for i in range(40):
        for m in range(7):
            assert got[i, m] == pytest.approx(ref(pts[i], a[m], b[m]), abs=1e-3)
    off = point_segment_offsets(pts, a, b)
    np.testing.assert_allclose(np.hypot(off[..., 0], off[..., 1]), got, atol=1e-12)


# --------------------------------------------------------------------------- kinematics


def test_wheel_rpm_known_values_and_round_trip():
    d, track = 0.065, 0.16
    left, right = wheel_rpm_from_twist(0.5, 0.0, d, track)
    assert left == pytest.approx(right) == pytest.approx(0.5 / (math.pi * d) * 60.0)
    left, right = wheel_rpm_from_twist(0.0, 2.0, d, track)
    # turning left in place: left wheel backwards, right forwards at omega * track / 2
    assert right == pytest.approx(2.0 * 0.08 / (math.pi * d) * 60.0)
    assert left == pytest.approx(-right)
    for v, w in [(0.3, 0.7), (-0.1, -1.2), (0.0, 0.0)]:
        assert twist_from_wheel_rpm(
            *wheel_rpm_from_twist(v, w, d, track), d, track
        ) == (
            pytest.approx(v),
            pytest.approx(w),
        )
    with pytest.raises(ValueError, match="wheel_diameter_m"):
        wheel_rpm_from_twist(0.1, 0.0, 0.0, track)
    with pytest.raises(ValueError, match="track_width_m"):
        twist_from_wheel_rpm(10.0, 10.0, d, -1.0)


def test_unicycle_arcs_match_fine_euler_integration():
    v = np.array([0.3, 0.4, 0.0, 0.2])
    w = np.array([0.0, 0.8, 1.0, -1e-12])
    t = np.array([0.5, 1.0, 2.0])
    xs, ys, ths = unicycle_arcs(1.0, -2.0, 0.3, v, w, t)
    for k in range(len(v)):
        x, y, th = 1.0, -2.0, 0.3
        n = 20000
        dt = 2.0 / n
        marks = {round(tt / dt): j for j, tt in enumerate(t)}
        for i in range(1, n + 1):
            x += v[k] * dt * math.cos(th + 0.5 * w[k] * dt)
            y += v[k] * dt * math.sin(th + 0.5 * w[k] * dt)
            th += w[k] * dt
            if i in marks:
                j = marks[i]
                assert xs[k, j] == pytest.approx(x, abs=1e-6)
                assert ys[k, j] == pytest.approx(y, abs=1e-6)
                assert wrap_angle(ths[k, j] - th) == pytest.approx(0.0, abs=1e-9)
    # one step of integrate_pose lands where the arc does
    p = integrate_pose((1.0, -2.0, 0.3), 0.4, 0.8, 1.0)
    assert p[0] == pytest.approx(xs[1, 1]) and p[1] == pytest.approx(ys[1, 1])
