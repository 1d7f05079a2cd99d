"""3-D geometry of the obstacle classes, as flat-shaded convex parts.

Each obstacle becomes a `Mesh`: a few `Part`s (a cuboid, a lofted cylinder, ...), each a
closed polyhedron with planar convex faces, outward normals and a base colour per face, plus
"decals": coplanar polygons (tape, labels, shoe soles, zips) drawn
right after the face they sit on and only when it faces the camera. Decal vertices never
count towards the object's box, so the box is exactly the hull of the solid.

Local frame of an obstacle: x along its yaw (its "front"), y to its left, z up, origin at the
centre of its footprint on the floor; `build_mesh` moves it into the world.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import lru_cache

import numpy as np

from alpha_n_daemon.detection.training.synth_world import BGR, Obstacle

Colour = tuple[float, float, float]


@dataclass(frozen=True, eq=False)
class Part:
    """One closed convex-ish polyhedron in the obstacle's frame (build-time form)."""

    vertices: np.ndarray  # (V, 3) float64
    faces: tuple[np.ndarray, ...]  # vertex indices of each planar convex polygon
    normals: np.ndarray  # (F, 3) outward unit normals (decals: their parent's)
    points: np.ndarray  # (F, 3) a point on each face (its centroid)
    colours: np.ndarray  # (F, 3) float32 BGR before shading
    parent: np.ndarray  # (F,) int: -1 for a face of the solid, else the face it decorates
    body_vertex: np.ndarray  # (V,) bool: vertex of the solid (not of a decal)
    centre: np.ndarray  # (3,)


@dataclass(frozen=True, eq=False)
class Mesh:
    """All parts of one obstacle flattened into shared arrays, so a frame transforms and
    culls the whole object with a handful of vectorised operations."""

    vertices: np.ndarray  # (V, 3) world
    body_vertex: np.ndarray  # (V,) bool: belongs to the solid (counts for the box)
    faces: tuple[np.ndarray, ...]  # per face: indices into vertices
    face_part: np.ndarray  # (F,) part index of each face
    normals: np.ndarray  # (F, 3)
    points: np.ndarray  # (F, 3)
    colours: np.ndarray  # (F, 3) float32
    body_faces: np.ndarray  # indices of faces of the solid (not decals)
    decals: dict[int, tuple[int, ...]]  # solid face -> decals drawn right after it
    part_centres: np.ndarray  # (P, 3)
    part_body_vertices: tuple[np.ndarray, ...]  # per part: indices of its solid vertices

    @property
    def body_vertices(self) -> np.ndarray:
        return self.vertices[self.body_vertex]


class _PartBuilder:
    """Collects vertices and faces in the obstacle's local frame."""

    def __init__(self) -> None:
        self.verts: list[np.ndarray] = []
        self.n = 0
        self.faces: list[np.ndarray] = []
        self.colours: list[Colour] = []
        self.parent: list[int] = []
        self.body: list[bool] = []

    def add_vertices(self, pts: np.ndarray, body: bool = True) -> int:
        pts = np.asarray(pts, np.float64).reshape(-1, 3)
        base = self.n
        self.verts.append(pts)
        self.n += len(pts)
        self.body.extend([body] * len(pts))
        return base

    def add_face(self, idx: list[int] | np.ndarray, colour: Colour) -> int:
        self.faces.append(np.asarray(idx, np.int64))
        self.colours.append(colour)
        self.parent.append(-1)
        return len(self.faces) - 1

    def add_decal(self, parent: int, pts: np.ndarray, colour: Colour) -> int:
        base = self.add_vertices(pts, body=False)
        self.faces.append(np.arange(base, base + len(pts)))
        self.colours.append(colour)
        self.parent.append(parent)
        return len(self.faces) - 1

    def face_vertices(self, face: int) -> np.ndarray:
        allv = np.concatenate(self.verts)
        return allv[self.faces[face]]

    def quad_decal(
        self, parent: int, s0: float, s1: float, t0: float, t1: float, colour: Colour
    ) -> int:
        """Decal over the parameter rectangle [s0,s1] x [t0,t1] of a parallelogram face
        P(s, t) = P0 + s (P1 - P0) + t (P3 - P0)."""
        p = self.face_vertices(parent)
        e1, e2 = p[1] - p[0], p[3] - p[0]
        corners = [(s0, t0), (s1, t0), (s1, t1), (s0, t1)]
        pts = np.array([p[0] + s * e1 + t * e2 for s, t in corners])
        return self.add_decal(parent, pts, colour)

    def build(self) -> Part:
        """The finished part: normals point away from the solid's centre."""
        v = np.concatenate(self.verts)
        body = np.array(self.body, bool)
        centre = v[body].mean(0)
        normals = np.zeros((len(self.faces), 3))
        points = np.zeros((len(self.faces), 3))
        for i, f in enumerate(self.faces):
            fv = v[f]
            points[i] = fv.mean(0)
            if self.parent[i] >= 0:
                continue
            n = _newell_normal(fv)
            if np.dot(n, points[i] - centre) < 0:
                n = -n
            normals[i] = n
        for i, p in enumerate(self.parent):
            if p >= 0:
                normals[i] = normals[p]
        return Part(
            vertices=v,
            faces=tuple(self.faces),
            normals=normals,
            points=points,
            colours=np.asarray(self.colours, np.float32),
            parent=np.asarray(self.parent, np.int64),
            body_vertex=body,
            centre=centre,
        )


def _newell_normal(pts: np.ndarray) -> np.ndarray:
    n = np.zeros(3)
    for i in range(len(pts)):
        a, b = pts[i], pts[(i + 1) % len(pts)]
        n += np.array([
            (a[1] - b[1]) * (a[2] + b[2]),
            (a[2] - b[2]) * (a[0] + b[0]),
            (a[0] - b[0]) * (a[1] + b[1]),
        ])
    norm = np.linalg.norm(n)
    return n / norm if norm > 0 else np.array([0.0, 0.0, 1.0])


# ----------------------------------------------------------------------------- primitives

#: Face order returned by `_cuboid`: +x, -x, +y, -y, top, bottom.
PX, NX, PY, NY, TOP, BOTTOM = range(6)


def _cuboid(
    b: _PartBuilder,
    cx: float,
    cy: float,
    z0: float,
    length: float,
    width: float,
    height: float,
    colour: Colour | list[Colour],
    yaw: float = 0.0,
) -> list[int]:
    """Axis-aligned (in the part, then turned by `yaw`) box; returns its 6 face indices.
    Each face's vertices run P0, P1, P2, P3 so that `quad_decal` parameters are: +-x faces
    s along y, t up; +-y faces s along x, t up; top/bottom s along x, t along y."""
    c, s = math.cos(yaw), math.sin(yaw)
    corners = []
    for ix in (0, 1):
        for iy in (0, 1):
            for iz in (0, 1):
                lx, ly = (ix - 0.5) * length, (iy - 0.5) * width
                corners.append((cx + c * lx - s * ly, cy + s * lx + c * ly, z0 + iz * height))
    base = b.add_vertices(np.array(corners))

    def k(ix: int, iy: int, iz: int) -> int:
        return base + ix * 4 + iy * 2 + iz

    cols = colour if isinstance(colour, list) else [colour] * 6
    quads = [
        [k(1, 0, 0), k(1, 1, 0), k(1, 1, 1), k(1, 0, 1)],
        [k(0, 0, 0), k(0, 1, 0), k(0, 1, 1), k(0, 0, 1)],
        [k(0, 1, 0), k(1, 1, 0), k(1, 1, 1), k(0, 1, 1)],
        [k(0, 0, 0), k(1, 0, 0), k(1, 0, 1), k(0, 0, 1)],
        [k(0, 0, 1), k(1, 0, 1), k(1, 1, 1), k(0, 1, 1)],
        [k(0, 0, 0), k(1, 0, 0), k(1, 1, 0), k(0, 1, 0)],
    ]
    return [b.add_face(q, cols[i]) for i, q in enumerate(quads)]


def _ring(
    cx: float, cy: float, z: float, rx: float, ry: float, n: int, phase: float = 0.0
) -> np.ndarray:
    """n points of an ellipse at height z (a loft ring)."""
    a = phase + np.arange(n) * (2 * math.pi / n)
    return np.column_stack([cx + rx * np.cos(a), cy + ry * np.sin(a), np.full(n, z)])


def _loft(
    b: _PartBuilder,
    rings: list[np.ndarray],
    band_colours: list[Colour],
    top_colour: Colour | None,
    bottom_colour: Colour | None,
) -> list[list[int]]:
    """Solid through stacked rings of equal vertex count (band i between ring i and i+1).
    Returns the side face indices per band."""
    n = len(rings[0])
    bases = [b.add_vertices(r) for r in rings]
    bands = []
    for i in range(len(rings) - 1):
        lo, hi = bases[i], bases[i + 1]
        faces = []
        for j in range(n):
            j2 = (j + 1) % n
            faces.append(b.add_face([lo + j, lo + j2, hi + j2, hi + j], band_colours[i]))
        bands.append(faces)
    if bottom_colour is not None:
        b.add_face([bases[0] + j for j in range(n)], bottom_colour)
    if top_colour is not None:
        b.add_face([bases[-1] + j for j in range(n)], top_colour)
    return bands


def _jitter(rng: np.random.Generator, colour: BGR | Colour, amount: float = 10.0) -> Colour:
    c = np.clip(np.asarray(colour, np.float64) + rng.normal(0, amount, 3), 0, 255)
    return (float(c[0]), float(c[1]), float(c[2]))


def _scale(colour: Colour, k: float) -> Colour:
    return (min(255.0, colour[0] * k), min(255.0, colour[1] * k), min(255.0, colour[2] * k))


def _pick(rng: np.random.Generator, palette: list[BGR]) -> Colour:
    c = palette[int(rng.integers(len(palette)))]
    return (float(c[0]), float(c[1]), float(c[2]))


# ----------------------------------------------------------------------------- classes

CARDBOARD = [(95, 140, 185), (80, 125, 170), (110, 155, 195), (70, 110, 150), (120, 160, 190)]
TAPE = [(120, 165, 200), (60, 100, 140), (215, 215, 215), (40, 40, 40)]
TROUSERS = [(130, 80, 40), (40, 35, 35), (110, 160, 185), (110, 110, 110), (80, 45, 25),
            (60, 90, 60), (160, 120, 90), (30, 30, 110)]
SHOES = [(30, 30, 30), (235, 235, 235), (40, 60, 90), (90, 90, 90), (30, 30, 150)]
SKIN = [(150, 180, 225), (110, 150, 200), (80, 110, 160), (60, 80, 115)]
CHAIR_FRAME = [(40, 40, 40), (60, 95, 140), (180, 180, 180), (45, 70, 110)]
CHAIR_SEAT = [(60, 95, 140), (40, 40, 40), (150, 80, 40), (40, 40, 170), (200, 200, 200),
              (60, 130, 60)]
BIN = [(110, 110, 110), (35, 35, 35), (150, 90, 30), (60, 130, 50), (220, 220, 220),
       (40, 40, 180), (160, 160, 150)]
CONE = [(20, 100, 245), (30, 80, 230), (20, 130, 250), (40, 60, 210)]
BAG = [(35, 35, 35), (90, 50, 30), (40, 40, 160), (100, 100, 100), (50, 100, 50),
       (120, 70, 140), (60, 150, 200)]
TABLE_TOP = [(70, 110, 160), (225, 225, 225), (50, 80, 120), (110, 110, 110), (40, 40, 40)]


def _box(b: _PartBuilder, o: Obstacle, rng: np.random.Generator) -> None:
    length, width, height = o.dims
    card = _jitter(rng, o.colour or _pick(rng, CARDBOARD), 6)
    faces = _cuboid(b, 0, 0, 0, length, width, height, [_jitter(rng, card, 4) for _ in range(6)])
    tape = _jitter(rng, _pick(rng, TAPE), 5)
    tw = min(0.048, 0.3 * width)
    # Tape over the flap seam along the length, down both end faces.
    drop = min(0.07, 0.4 * height)
    s0, s1 = 0.5 - tw / (2 * width), 0.5 + tw / (2 * width)
    b.quad_decal(faces[TOP], 0, 1, s0, s1, tape)
    for f in (PX, NX):
        b.quad_decal(faces[f], s0, s1, 1 - drop / height, 1, tape)
    if rng.random() < 0.4:  # second strip across
        tl = min(0.048, 0.3 * length)
        s0, s1 = 0.5 - tl / (2 * length), 0.5 + tl / (2 * length)
        b.quad_decal(faces[TOP], s0, s1, 0, 1, tape)
        for f in (PY, NY):
            b.quad_decal(faces[f], s0, s1, 1 - drop / height, 1, tape)
    # A shipping label or printed marks on some side faces.
    for f in (PX, NX, PY, NY):
        r = rng.random()
        if r < 0.25:
            s0, t0 = rng.uniform(0.1, 0.5), rng.uniform(0.15, 0.45)
            b.quad_decal(faces[f], s0, s0 + 0.3, t0, t0 + 0.25, (235.0, 235.0, 235.0))
        elif r < 0.45:
            s0, t0 = rng.uniform(0.1, 0.6), rng.uniform(0.1, 0.5)
            b.quad_decal(faces[f], s0, s0 + 0.25, t0, t0 + 0.12, _scale(card, 0.35))


def _chair(b_parts: list[_PartBuilder], o: Obstacle, rng: np.random.Generator) -> None:
    length, width, height = o.dims
    frame = _jitter(rng, _pick(rng, CHAIR_FRAME), 6)
    seat_c = _jitter(rng, o.colour or _pick(rng, CHAIR_SEAT), 6)
    seat_h = min(0.47, 0.52 * height)
    if rng.random() < 0.3:  # office chair: five-star base on casters, one column
        r = 0.5 * min(length, width)
        for k in range(5):
            a = 2 * math.pi * k / 5 + rng.uniform(0, 0.3)
            arm = _PartBuilder()
            _cuboid(arm, 0.5 * (r - 0.03) * math.cos(a), 0.5 * (r - 0.03) * math.sin(a), 0.05,
                    r - 0.03, 0.04, 0.035, frame, yaw=a)
            b_parts.append(arm)
            caster = _PartBuilder()
            _cuboid(caster, (r - 0.03) * math.cos(a), (r - 0.03) * math.sin(a), 0.0, 0.05, 0.03,
                    0.05, (25.0, 25.0, 25.0), yaw=a)
            b_parts.append(caster)
        col = _PartBuilder()
        rings = [_ring(0, 0, 0.085, 0.028, 0.028, 8), _ring(0, 0, seat_h - 0.07, 0.022, 0.022, 8)]
        _loft(col, rings, [_scale(frame, 1.2)], None, None)
        b_parts.append(col)
        seat = _PartBuilder()
        _cuboid(seat, 0, 0, seat_h - 0.07, 0.8 * length, 0.85 * width, 0.07, seat_c)
        b_parts.append(seat)
        back = _PartBuilder()
        _cuboid(back, -0.4 * length + 0.03, 0, seat_h + 0.08, 0.05, 0.8 * width,
                max(0.1, height - seat_h - 0.08), seat_c)
        b_parts.append(back)
        bar = _PartBuilder()
        _cuboid(bar, -0.4 * length + 0.03, 0, seat_h - 0.02, 0.03, 0.06, 0.11, frame)
        b_parts.append(bar)
        return
    leg = 0.03 if rng.random() < 0.6 else 0.02
    thick = 0.035
    inset = 0.02
    for ix in (-1, 1):
        for iy in (-1, 1):
            p = _PartBuilder()
            top = seat_h - thick if ix > 0 else height  # rear legs run up into the back posts
            _cuboid(p, ix * (length / 2 - inset - leg / 2), iy * (width / 2 - inset - leg / 2), 0,
                    leg, leg, top, frame)
            b_parts.append(p)
    seat = _PartBuilder()
    _cuboid(seat, 0, 0, seat_h - thick, length, width, thick, seat_c)
    b_parts.append(seat)
    back = _PartBuilder()
    back_h = min(0.3, 0.8 * (height - seat_h))
    _cuboid(back, -length / 2 + inset + leg / 2, 0, height - back_h, 0.025,
            width - 2 * inset - leg, back_h, seat_c if rng.random() < 0.5 else frame)
    b_parts.append(back)
    if rng.random() < 0.6:  # stretcher rail between the front legs
        rail = _PartBuilder()
        x = length / 2 - inset - leg / 2
        _cuboid(rail, x, 0, 0.15, leg * 0.7, width - 2 * inset, leg * 0.7, frame)
        b_parts.append(rail)


def _table(b_parts: list[_PartBuilder], o: Obstacle, rng: np.random.Generator) -> None:
    length, width, height = o.dims
    top_c = _jitter(rng, o.colour or _pick(rng, TABLE_TOP), 6)
    leg_c = top_c if rng.random() < 0.5 else _jitter(rng, _pick(rng, CHAIR_FRAME), 6)
    leg = float(rng.uniform(0.035, 0.06))
    thick = float(rng.uniform(0.025, 0.045))
    for ix in (-1, 1):
        for iy in (-1, 1):
            p = _PartBuilder()
            x, y = ix * (length / 2 - 0.05), iy * (width / 2 - 0.05)
            _cuboid(p, x, y, 0, leg, leg, height - thick, leg_c)
            b_parts.append(p)
    top = _PartBuilder()
    _cuboid(top, 0, 0, height - thick, length, width, thick, top_c)
    b_parts.append(top)


def _bin(b: _PartBuilder, o: Obstacle, rng: np.random.Generator) -> None:
    length, width, height = o.dims
    body = _jitter(rng, o.colour or _pick(rng, BIN), 6)
    rim = _scale(body, 0.7) if rng.random() < 0.6 else (30.0, 30.0, 30.0)  # bin-bag fold
    rim_h = min(0.05, 0.15 * height)
    taper = float(rng.uniform(0.78, 0.95))
    if rng.random() < 0.3:  # square bin: a 4-gon ring turned 45 degrees, corners at the box
        rx, ry, q = length / 2 * math.sqrt(2), width / 2 * math.sqrt(2), math.pi / 4
        rings = [
            _ring(0, 0, 0, taper * rx, taper * ry, 4, q),
            _ring(0, 0, height - rim_h, 0.99 * rx, 0.99 * ry, 4, q),
            _ring(0, 0, height, rx, ry, 4, q),
        ]
    else:
        n = 14
        rings = [
            _ring(0, 0, 0, taper * length / 2, taper * width / 2, n),
            _ring(0, 0, height - rim_h, 0.985 * length / 2, 0.985 * width / 2, n),
            _ring(0, 0, height, length / 2, width / 2, n),
        ]
    _loft(b, rings, [body, rim], (25.0, 25.0, 25.0), _scale(body, 0.5))


def _cone(b_parts: list[_PartBuilder], o: Obstacle, rng: np.random.Generator) -> None:
    length, width, height = o.dims
    orange = _jitter(rng, o.colour or _pick(rng, CONE), 5)
    white = (225.0, 225.0, 225.0)
    plate_h = 0.025
    plate = _PartBuilder()
    plate_c = _scale(orange, 0.55) if rng.random() < 0.5 else (30.0, 30.0, 30.0)
    _cuboid(plate, 0, 0, 0, length, width, plate_h, plate_c)
    b_parts.append(plate)
    r0, r1 = 0.36 * min(length, width), 0.035
    zs = [plate_h, 0.45 * height, 0.6 * height, 0.72 * height, 0.82 * height, height]
    two_bands = rng.random() < 0.6
    cols = [orange, white, orange, white if two_bands else orange, orange]
    n = 16
    rings = [_ring(0, 0, z, r0 + (r1 - r0) * (z - plate_h) / (height - plate_h),
                   r0 + (r1 - r0) * (z - plate_h) / (height - plate_h), n) for z in zs]
    body = _PartBuilder()
    _loft(body, rings, cols, orange, orange)
    b_parts.append(body)


def _person_legs(b_parts: list[_PartBuilder], o: Obstacle, rng: np.random.Generator) -> None:
    length, width, height = o.dims
    trousers = _jitter(rng, o.colour or _pick(rng, TROUSERS), 6)
    shoe_c = _jitter(rng, _pick(rng, SHOES), 5)
    sole_c = (230.0, 230.0, 230.0) if shoe_c[0] < 128 and rng.random() < 0.5 else (35.0, 35.0, 35.0)
    shorts = rng.random() < 0.15
    skin = _jitter(rng, _pick(rng, SKIN), 5)
    shoe_l = min(0.28, 0.9 * length)
    shoe_w = min(0.1, 0.28 * width)
    shoe_h = 0.085
    stride = max(0.0, length - shoe_l)  # feet apart front-to-back, walking or standing
    lead = 1 if rng.random() < 0.5 else -1
    hip_y = width / 2 - 0.09
    for side in (-1, 1):
        fx = lead * side * stride / 2
        fy = side * (width / 2 - shoe_w / 2)
        shoe = _PartBuilder()
        sf = _cuboid(shoe, fx, fy, 0, shoe_l, shoe_w, shoe_h, shoe_c)
        for f in (PX, NX, PY, NY):
            shoe.quad_decal(sf[f], 0, 1, 0, 0.3, sole_c)
        b_parts.append(shoe)
        ankle_x = fx - 0.18 * shoe_l  # the ankle sits over the heel half of the shoe
        # Shin and thigh as two convex frusta meeting at the knee.
        knee_z = 0.52 * height
        knee_x = 0.5 * ankle_x
        knee_y = 0.5 * (fy + side * hip_y)
        shin = _PartBuilder()
        lower = skin if shorts else trousers
        _loft(shin, [_ring(ankle_x, fy, shoe_h * 0.7, 0.05, 0.045, 10),
                     _ring(knee_x, knee_y, knee_z, 0.062, 0.058, 10)], [lower], None, None)
        b_parts.append(shin)
        thigh = _PartBuilder()
        _loft(thigh, [_ring(knee_x, knee_y, knee_z - 0.02, 0.063, 0.06, 10),
                      _ring(0.0, side * hip_y, height, 0.09, 0.085, 10)],
              [trousers], trousers, None)
        b_parts.append(thigh)


def _bag(b_parts: list[_PartBuilder], o: Obstacle, rng: np.random.Generator) -> None:
    length, width, height = o.dims
    main = _jitter(rng, o.colour or _pick(rng, BAG), 6)
    pocket_d = min(0.06, 0.25 * width)
    body_w = width - pocket_d
    by = -pocket_d / 2
    def rect(half_l: float, half_w: float, z: float) -> np.ndarray:
        corners = ((half_l, half_w), (-half_l, half_w), (-half_l, -half_w), (half_l, -half_w))
        return np.array([[x, by + y, z] for x, y in corners])

    # Straight sides, then a narrower rounded-off top.
    rings = [
        rect(length / 2, body_w / 2, 0.0),
        rect(length / 2, body_w / 2, 0.65 * height),
        rect(0.38 * length, 0.3 * body_w, height),
    ]
    body = _PartBuilder()
    _loft(body, rings, [main, _scale(main, 1.05)], _scale(main, 1.1), _scale(main, 0.6))
    b_parts.append(body)
    pocket = _PartBuilder()
    pf = _cuboid(pocket, 0, body_w / 2 + by + pocket_d / 2, 0.06 * height, 0.7 * length, pocket_d,
                 0.45 * height, _scale(main, 0.85))
    zip_c = _scale(main, 0.45)
    pocket.quad_decal(pf[PY], 0.08, 0.92, 0.9, 0.95, zip_c)
    pocket.quad_decal(pf[TOP], 0.0, 1.0, 0.45, 0.55, zip_c)
    b_parts.append(pocket)


_SINGLE = {"box": _box, "bin": _bin}
_MULTI = {"chair": _chair, "cone": _cone, "person_legs": _person_legs, "bag": _bag, "table": _table}


def _flatten(parts: list[Part]) -> Mesh:
    faces: list[np.ndarray] = []
    face_part: list[int] = []
    decals: dict[int, tuple[int, ...]] = {}
    v_off = 0
    f_off = 0
    for k, p in enumerate(parts):
        faces.extend(f + v_off for f in p.faces)
        face_part.extend([k] * len(p.faces))
        for i, par in enumerate(p.parent):
            if par >= 0:
                key = int(par) + f_off
                decals[key] = (*decals.get(key, ()), i + f_off)
        v_off += len(p.vertices)
        f_off += len(p.faces)
    parent = np.concatenate([p.parent for p in parts])
    offsets = np.cumsum([0] + [len(p.vertices) for p in parts[:-1]])
    mesh = Mesh(
        vertices=np.concatenate([p.vertices for p in parts]),
        body_vertex=np.concatenate([p.body_vertex for p in parts]),
        faces=tuple(faces),
        face_part=np.asarray(face_part, np.int64),
        normals=np.concatenate([p.normals for p in parts]),
        points=np.concatenate([p.points for p in parts]),
        colours=np.concatenate([p.colours for p in parts]),
        body_faces=np.flatnonzero(parent < 0),
        decals=decals,
        part_centres=np.array([p.centre for p in parts]),
        part_body_vertices=tuple(
            np.flatnonzero(p.body_vertex) + int(off) for p, off in zip(parts, offsets)
        ),
    )
    for arr in (mesh.vertices, mesh.normals, mesh.points, mesh.colours):
        arr.setflags(write=False)
    return mesh


@lru_cache(maxsize=512)
def _local_mesh(
    cls: str, size: tuple[float, float, float], colour: BGR | None, variant: int
) -> Mesh:
    """The obstacle at the origin, unturned: its shape depends on these fields only."""
    o = Obstacle(cls, 0.0, 0.0, 0.0, size, colour, variant)
    rng = np.random.default_rng([variant, sum(map(ord, cls))])
    builders: list[_PartBuilder] = []
    if cls in _SINGLE:
        b = _PartBuilder()
        _SINGLE[cls](b, o, rng)
        builders.append(b)
    else:
        _MULTI[cls](builders, o, rng)
    return _flatten([b.build() for b in builders])


@lru_cache(maxsize=1024)
def build_mesh(o: Obstacle) -> Mesh:
    """The obstacle in world coordinates. Cached twice over: per obstacle (they are
    immutable), and per shape, so an obstacle that moves only costs a rigid transform
    (or a repaint: `paint` replaces the colours, never the shape)."""
    local = _local_mesh(o.cls, o.dims, o.colour, o.variant)
    c, s = math.cos(o.yaw), math.sin(o.yaw)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    shift = np.array([o.x, o.y, 0.0])
    colours = local.colours
    if o.paint is not None:
        colours = np.broadcast_to(np.asarray(o.paint, np.float32), local.colours.shape)
    moved = replace(
        local,
        vertices=local.vertices @ rot.T + shift,
        normals=local.normals @ rot.T,
        points=local.points @ rot.T + shift,
        part_centres=local.part_centres @ rot.T + shift,
        colours=colours,
    )
    for arr in (moved.vertices, moved.normals, moved.points):
        arr.setflags(write=False)
    return moved
