"""Where a tag lies, from where the reader's antenna entered and left its field.

The first read of a tag says little across the direction of travel: the antenna is
somewhere within the read range r of it. The whole pass says more. The antenna crossed
the field's edge (a circle of radius r about the tag) twice, at an entry point E and an exit
point X, so the tag lies on the perpendicular bisector of E-X, at

    h = sqrt(r^2 - |EX|^2 / 4)

from the chord's midpoint, on one side or the other. Which side: the path between E and X
ran inside the field, so the tag is within r of every point on it. Where the path turned
(a stop and a turn on a node tag, a turn back at a dead end) only one side satisfies that
and the tag is fixed in both directions: the pass measures the offset across the corridor
the robot came along, which no single read does. Along a straight pass both sides do: the
chord gives the tag's position along the way (its midpoint: no bias whatever the offset)
and the size of the offset, not its sign.

Each boundary point is known to within the distance the antenna moved between the two
polls that bracket it; the read range itself is only known to `range_sigma_m`.

Pure geometry (numpy); the pose filter turns a `PassGeometry` into a Kalman update.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: interior path points may lie this far outside a candidate's field (dead-reckoning error
#: over the pass, the field's soft edge) before it is ruled out
INSIDE_TOLERANCE_M = 0.01
#: a chord this short gives no direction (entered and left at the same point)
MIN_CHORD_M = 0.005


@dataclass(frozen=True, slots=True)
class Boundary:
    """Where the antenna crossed the field's edge: between two poll positions."""

    x: float
    y: float
    var: float  # isotropic position variance (uniform over the bracketing segment)

    @classmethod
    def between(cls, p0: tuple[float, float], p1: tuple[float, float]) -> Boundary:
        span2 = (p1[0] - p0[0]) ** 2 + (p1[1] - p0[1]) ** 2
        return cls(0.5 * (p0[0] + p1[0]), 0.5 * (p0[1] + p1[1]), span2 / 12.0)


@dataclass(frozen=True, slots=True)
class PassGeometry:
    """The tag's position as the pass saw it (in the estimate's frame).

    `candidates` holds one position when the pass fixes the tag, two (mirror images across
    the chord) when it cannot tell the side; `cov` is the measurement covariance of each,
    and `symmetric_cov` that of the chord's midpoint taken as the measurement when the side
    is left open (the offset's size becomes its spread)."""

    candidates: tuple[tuple[float, float], ...]
    cov: np.ndarray
    midpoint: tuple[float, float]
    symmetric_cov: np.ndarray
    offset_m: float  # h: the tag's distance from the chord


def pass_geometry(entry: Boundary, exit_: Boundary, interior: list[tuple[float, float]],
                  read_range_m: float, range_sigma_m: float) -> PassGeometry | None:
    """The tag's position from a pass, or None when the chord is too short to orient."""
    ex, ey = exit_.x - entry.x, exit_.y - entry.y
    chord = math.hypot(ex, ey)
    if chord < MIN_CHORD_M:
        return None
    u = np.array([ex / chord, ey / chord])  # along the chord
    n = np.array([-u[1], u[0]])  # across it
    r = read_range_m
    half = min(0.5 * chord, r)  # a chord longer than 2r: the field is a little larger
    h = math.sqrt(max(r * r - half * half, 0.0))
    mid = np.array([0.5 * (entry.x + exit_.x), 0.5 * (entry.y + exit_.y)])
    var_chord = entry.var + exit_.var
    var_along = 0.25 * var_chord
    # h's error from the chord's and the range's: dh/dchord = -chord / 4h, dh/dr = r / h;
    # near h = 0 those blow up while h itself stays within sqrt(r * error): bounded by h_floor
    h_floor = max(h, math.sqrt(r * (math.sqrt(var_chord) + range_sigma_m)))
    var_h = (half / (2.0 * h_floor)) ** 2 * var_chord + (r / h_floor) ** 2 * range_sigma_m ** 2
    var_h = min(var_h, r * r / 2.0)
    cov = var_along * np.outer(u, u) + var_h * np.outer(n, n)
    sym_cov = var_along * np.outer(u, u) + (h * h + var_h) * np.outer(n, n)
    sides = [mid + h * n, mid - h * n] if h > 0 else [mid]
    limit = r + INSIDE_TOLERANCE_M
    feasible = [c for c in sides
                if all(math.hypot(px - c[0], py - c[1]) <= limit for px, py in interior)]
    if not feasible:  # the path strayed out of both: keep both, the filter decides
        feasible = sides
    return PassGeometry(tuple((float(c[0]), float(c[1])) for c in feasible), cov,
                        (float(mid[0]), float(mid[1])), sym_cov, h)
