"""Turning the painter's pass into annotations: which objects are visible enough, and
their final boxes (geometric, clipped exactly at the image border, shrunk only where
something nearer hides part of them); wall corners as annotatable objects.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import TYPE_CHECKING

import cv2
import numpy as np

from alpha_n_daemon.detection.classes import CORNER_CLASS
from alpha_n_daemon.detection.training.synth_geometry import FIXED_ONE, FIXED_SHIFT, clip_box
from alpha_n_daemon.detection.training.synth_world import Wall

if TYPE_CHECKING:
    from alpha_n_daemon.detection.training.synth_render import Canvas


@dataclass
class Drawn:
    """An annotatable object as it left the painter's pass."""

    kind: str  # "obstacle" | "door" | "corner"
    index: int  # into obstacles / doors (over all walls) / corners
    label: str
    box: np.ndarray  # geometric (u0, v0, u1, v1), not clipped
    shapes: list[np.ndarray]  # silhouette pieces (convex), for exact clipping at the border
    # What is visible inside the crop starting at (x0, y0): a bool mask, or a live view of
    # the id buffer (compared with `ident` once everything is drawn).
    mask: np.ndarray
    x0: int
    y0: int
    silhouette_px: int  # its in-image pixels before anything nearer covered it
    ident: int  # its value in the instance mask (0 for corners: they are parts of walls)


@dataclass
class Row:
    """One annotated object of a finished frame (a row of `RenderedFrame`)."""

    box: np.ndarray
    label: str
    distance: float
    bearing: float
    visible: float
    truncated: bool
    in_path: bool
    kind: str
    index: int
    ident: int


@dataclass(frozen=True)
class Ids:
    """Instance-mask values: 0 nothing drawn (floor, ceiling, far), then one per wall, one
    per obstacle, one per door."""

    walls: list[int]
    obstacles: list[int]
    doors: list[list[int]]  # per wall, the ids of its doors
    door_index: dict[int, int]  # door id -> running door index over all walls
    end: int


def assign_ids(walls: Sequence[Wall], n_obstacles: int) -> Ids:
    wall_ids = list(range(1, 1 + len(walls)))
    first = 1 + len(walls)
    obstacle_ids = list(range(first, first + n_obstacles))
    ident = first + n_obstacles
    per_wall: list[list[int]] = []
    index: dict[int, int] = {}
    for w in walls:
        per_wall.append(list(range(ident, ident + len(w.doors))))
        for k in range(len(w.doors)):
            index[ident + k] = len(index)
        ident += len(w.doors)
    if ident > np.iinfo(np.uint16).max:
        raise ValueError(f"render_view: too many objects ({ident}) for the id buffer")
    return Ids(wall_ids, obstacle_ids, per_wall, index, ident)


def crop_window(canvas: Canvas, box: np.ndarray) -> tuple[int, int, int, int] | None:
    """Integer pixel window (x0, y0, x1, y1) of a box, inside the image; None if empty."""
    x0, y0 = max(0, int(math.floor(box[0]))), max(0, int(math.floor(box[1])))
    x1, y1 = min(canvas.W, int(math.ceil(box[2]))), min(canvas.H, int(math.ceil(box[3])))
    if x1 <= x0 or y1 <= y0:
        return None
    return x0, y0, x1, y1


def drawn_by_id(
    canvas: Canvas, kind: str, index: int, label: str, box: np.ndarray,
    shapes: list[np.ndarray], ident: int,
) -> Drawn | None:
    """Record an object just drawn with `ident`: its pixels now are its silhouette; the
    mask is a view, so it shows what is left visible once nearer things are drawn."""
    win = crop_window(canvas, box)
    if win is None:
        return None
    x0, y0, x1, y1 = win
    crop = canvas.ids[y0:y1, x0:x1]
    px = int(np.count_nonzero(crop == ident))
    return Drawn(kind, index, label, box, shapes, crop, x0, y0, px, ident)


CORNER_FLAP_M = 0.2  # a corner's box covers this much of each wall next to the corner


@dataclass(frozen=True)
class Corner:
    point: tuple[float, float]
    walls: tuple[int, int]
    dirs: tuple[tuple[float, float], tuple[float, float]]  # along each wall, away from it
    flaps: tuple[float, float]
    height: float


@lru_cache(maxsize=256)
def wall_corners(walls: tuple[Wall, ...]) -> tuple[Corner, ...]:
    """Where two walls meet end to end at an angle (not straight on, not folded back)."""
    ends = []
    for i, w in enumerate(walls):
        dx, dy = (w.x2 - w.x1) / w.length, (w.y2 - w.y1) / w.length
        ends.append((i, (w.x1, w.y1), (dx, dy), w))
        ends.append((i, (w.x2, w.y2), (-dx, -dy), w))
    out = []
    for a in range(len(ends)):
        for b in range(a + 1, len(ends)):
            (i, p, u, wi), (j, q, v, wj) = ends[a], ends[b]
            if i == j or math.hypot(p[0] - q[0], p[1] - q[1]) > 0.01:
                continue
            cos = u[0] * v[0] + u[1] * v[1]
            if cos < -0.94 or cos > 0.94:  # within 20 degrees of straight on / folded
                continue
            out.append(Corner(
                point=p, walls=(i, j), dirs=(u, v),
                flaps=(min(CORNER_FLAP_M, 0.5 * wi.length), min(CORNER_FLAP_M, 0.5 * wj.length)),
                height=min(wi.height_m, wj.height_m),
            ))
    return tuple(out)


def corner_drawn(canvas: Canvas, k: int, c: Corner, ids: Ids) -> Drawn | None:
    """A corner as an object: the two wall flaps next to it, visible where those walls are
    what the camera sees (after everything is drawn)."""
    shapes = []
    for (ux, uy), flap in zip(c.dirs, c.flaps):
        x, y = c.point
        quad = np.array([[x, y, 0.0], [x + ux * flap, y + uy * flap, 0.0],
                         [x + ux * flap, y + uy * flap, c.height], [x, y, c.height]])
        uv = canvas.polygon_uv(canvas.to_camera(quad))
        if uv is not None:
            shapes.append(uv)
    if not shapes:
        return None
    allp = np.concatenate(shapes)
    box = np.concatenate([allp.min(0), allp.max(0)])
    win = crop_window(canvas, box)
    if win is None:
        return None
    x0, y0, x1, y1 = win
    region = np.zeros((y1 - y0, x1 - x0), np.uint8)
    for uv in shapes:
        pts = np.round((uv - [x0 + 0.5, y0 + 0.5]) * FIXED_ONE).astype(np.int32)
        cv2.fillConvexPoly(region, pts, 1, cv2.LINE_8, FIXED_SHIFT)
    crop = canvas.ids[y0:y1, x0:x1]
    wa, wb = ids.walls[c.walls[0]], ids.walls[c.walls[1]]
    visible = (region > 0) & ((crop == wa) | (crop == wb))
    return Drawn("corner", k, CORNER_CLASS, box, shapes, visible, x0, y0,
                  int(np.count_nonzero(region)), 0)


def extent_in_image(point_sets: list[np.ndarray], W: int, H: int) -> np.ndarray | None:
    """Exact extent (x1, y1, x2, y2) of the union of the point sets' convex hulls inside the
    image: what a truncated object's box should be."""
    lo = np.array([np.inf, np.inf])
    hi = -lo
    for pts in point_sets:
        if len(pts) < 3:
            continue
        if len(pts) > 4:  # a part's vertex cloud: take its hull (quads are already convex)
            pts = pts[cv2.convexHull(pts.astype(np.float32), returnPoints=False).ravel()]
        clipped = clip_box(pts, 0.0, 0.0, float(W), float(H)) if len(pts) >= 3 else None
        if clipped is not None:
            lo = np.minimum(lo, clipped.min(0))
            hi = np.maximum(hi, clipped.max(0))
    if not np.isfinite(lo).all():
        return None
    return np.concatenate([lo, hi])


def finish(
    canvas: Canvas, d: Drawn, min_visible_fraction: float, min_box_px: float
) -> tuple[np.ndarray, float, bool] | None:
    """Final box, visible fraction and truncation of a drawn object; None to drop it."""
    W, H = canvas.W, canvas.H
    if d.silhouette_px <= 0:
        return None
    m = d.mask if d.mask.dtype == bool else d.mask == d.ident
    visible = int(np.count_nonzero(m)) / d.silhouette_px
    if visible < min_visible_fraction or visible == 0:
        return None
    box = d.box
    cb = np.array([max(0.0, box[0]), max(0.0, box[1]), min(W, box[2]), min(H, box[3])])
    truncated = bool(cb[0] > box[0] or cb[1] > box[1] or cb[2] < box[2] or cb[3] < box[3])
    if truncated:
        # The silhouette's widest points may lie outside the image: clip the shapes
        # themselves, not just the box.
        exact = extent_in_image(d.shapes, W, H)
        if exact is None:
            return None
        cb = np.clip(exact, 0.0, [W, H, W, H])  # clipping arithmetic can leave -1e-14
    ys = np.flatnonzero(m.any(1))
    xs = np.flatnonzero(m.any(0))
    # Shrink to the visible pixels only where they stop well short of the geometry
    # (occlusion); otherwise keep the sub-pixel geometric edge.
    x0, y0 = d.x0, d.y0
    vis = (x0 + xs[0], y0 + ys[0], x0 + xs[-1] + 1.0, y0 + ys[-1] + 1.0)
    for k in (0, 1):
        if vis[k] > cb[k] + 1.0:
            cb[k] = vis[k]
        if vis[k + 2] < cb[k + 2] - 1.0:
            cb[k + 2] = vis[k + 2]
    if cb[2] - cb[0] < min_box_px or cb[3] - cb[1] < min_box_px:
        return None
    return cb, visible, truncated


def is_difficult(r: Row, difficult_px: float) -> bool:
    """VOC-style 'difficult': a tiny box, or an object more than half hidden."""
    return bool(min(r.box[2] - r.box[0], r.box[3] - r.box[1]) < difficult_px or r.visible < 0.5)


def door_centre(walls: Sequence[Wall], k: int) -> tuple[float, float]:
    """World floor point in the middle of the k-th door (counting over all walls)."""
    for w in walls:
        if k < len(w.doors):
            door = w.doors[k]
            s = (door.offset_m + door.width_m / 2) / w.length
            return w.x1 + s * (w.x2 - w.x1), w.y1 + s * (w.y2 - w.y1)
        k -= len(w.doors)
    raise IndexError(k)

