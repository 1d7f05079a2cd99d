"""Render what the robot's camera sees in a world of walls and obstacles, with exact boxes.

One frame, step by step:

1. Background: far colour above the horizon, then the floor texture warped onto the floor
   plane by its homography (world-anchored, so it slides correctly as the robot drives),
   one blur level per distance band, fading to its mean colour far away.
2. Walls and obstacles, far to near (painter's algorithm). Every item stands on the floor
   and is a vertical extrusion of a 2-D footprint (a wall segment, an obstacle rectangle),
   so "A hides B" is decided in 2-D: along a ray through both footprints' common angular
   range, the nearer one is drawn later. Non-crossing footprints give a consistent order,
   which a topological sort turns into a drawing order (distance order if a cycle shows up,
   e.g. for overlapping footprints). Inside an obstacle, parts go far to near and each
   part's faces are back-face culled, then drawn far to near with their decals.
   Each polygon is also drawn into an instance-id buffer.
3. Camera artefacts: linear motion blur, lighting (gain, gradient, vignetting, colour cast),
   sensor noise, JPEG re-encoding.

Boxes come from geometry, not pixels: the min/max of the projected solid vertices (after
clipping at the near plane), clipped to the image. The id buffer then says how much of each
object is still visible; an object under `min_visible_fraction` of its in-image silhouette is
dropped, and a box is shrunk to the visible pixels only where they stop more than a pixel
short of the geometric edge (so unoccluded boxes stay exact to sub-pixel precision).

Pixel convention: continuous coordinates, pixel (i, j) covers [i, i+1) x [j, j+1); boxes are
x1, y1, x2, y2 in that frame, within [0, W] x [0, H].
"""

from __future__ import annotations

import math
from collections.abc import Collection, Sequence
from dataclasses import dataclass
from functools import lru_cache
from graphlib import CycleError, TopologicalSorter

import cv2
import numpy as np

from alpha_n_daemon.detection.camera_model import CameraConfig, CameraModel
from alpha_n_daemon.detection.synth_meshes import Mesh, build_mesh
from alpha_n_daemon.detection.synth_textures import (
    FLOOR_LEVELS,
    floor_texture,
    lighting_map,
    motion_blur_kernel,
    noise_bank,
)
from alpha_n_daemon.detection.synth_world import DOOR_CLASS, Door, Obstacle, SceneStyle, Wall

NEAR_M = 0.03  # near clipping plane (camera Z), metres
_SHIFT = 4  # fixed-point bits for cv2 polygon vertices (1/16 px)
_ONE = 1 << _SHIFT
WALL_ID = 1
FIRST_OBJECT_ID = 2


@dataclass(frozen=True, eq=False)
class RenderedFrame:
    """A rendered image and its ground truth (one row per annotated object).

    `distances`: horizontal distance (m) from the robot's reference point to the nearest
    point of the object's footprint (doors: to the doorway's middle). `bearings`: bearing
    (rad, positive left) of the footprint centre. `in_path`: the footprint overlaps the
    path rectangle ahead (`path_length_m` x 2 `path_half_width_m`); always False for doors.
    `source_indices`: index into the `obstacles` argument, or -1-k for the k-th door
    (counting doors over `walls` in order). `instance_mask`: 0 floor/ceiling/far, 1 wall,
    2+i obstacle i, 2+len(obstacles)+k door k (ids of what is visible per pixel).
    """

    image: np.ndarray
    boxes: np.ndarray
    labels: list[str]
    distances: np.ndarray
    bearings: np.ndarray
    visible_fractions: np.ndarray
    truncated: np.ndarray
    in_path: np.ndarray
    source_indices: np.ndarray
    instance_mask: np.ndarray

    @property
    def path_blocked(self) -> bool:
        """Some annotated obstacle stands in the path rectangle ahead."""
        return bool(self.in_path.any())

    def __len__(self) -> int:
        return len(self.labels)


# ----------------------------------------------------------------------------- 2-D helpers


def _cross(ax: float, ay: float, bx: float, by: float) -> float:
    return ax * by - ay * bx


def _clip_front_2d(pts: list[tuple[float, float]], closed: bool, near: float) -> list[tuple[float, float]]:
    """Clip a polyline/polygon in the camera's (forward, left) plane to forward >= near."""
    if not closed:
        (f1, l1), (f2, l2) = pts
        if f1 < near and f2 < near:
            return []
        if f1 < near:
            a = (near - f1) / (f2 - f1)
            f1, l1 = near, l1 + a * (l2 - l1)
        elif f2 < near:
            a = (near - f2) / (f1 - f2)
            f2, l2 = near, l2 + a * (l1 - l2)
        return [(f1, l1), (f2, l2)]
    out: list[tuple[float, float]] = []
    n = len(pts)
    for i in range(n):
        p, q = pts[i], pts[(i + 1) % n]
        pin, qin = p[0] >= near, q[0] >= near
        if pin:
            out.append(p)
        if pin != qin:
            a = (near - p[0]) / (q[0] - p[0])
            out.append((near, p[1] + a * (q[1] - p[1])))
    return out


def _ray_distance(pts: list[tuple[float, float]], closed: bool, theta: float) -> float:
    """Distance along the ray from the camera at angle `theta` to the first crossing of the
    footprint outline (inf if it misses)."""
    dx, dy = math.cos(theta), math.sin(theta)
    best = math.inf
    n = len(pts)
    for i in range(n if closed else n - 1):
        px, py = pts[i]
        qx, qy = pts[(i + 1) % n]
        ex, ey = qx - px, qy - py
        den = _cross(dx, dy, ex, ey)
        if abs(den) < 1e-12:
            continue
        t = _cross(px, py, ex, ey) / den
        s = _cross(px, py, dx, dy) / den
        if -1e-9 <= s <= 1 + 1e-9 and 0 < t < best:
            best = t
    return best


def _convex_overlap(a: list[tuple[float, float]], b: list[tuple[float, float]]) -> bool:
    """Separating-axis test for two small convex polygons."""
    for poly in (a, b):
        n = len(poly)
        for i in range(n):
            (px, py), (qx, qy) = poly[i], poly[(i + 1) % n]
            ax, ay = py - qy, qx - px  # edge normal
            pa = [ax * x + ay * y for x, y in a]
            pb = [ax * x + ay * y for x, y in b]
            if max(pa) < min(pb) or max(pb) < min(pa):
                return False
    return True


def _point_polygon_distance(poly: list[tuple[float, float]]) -> float:
    """Distance from the origin to a convex polygon (0 when the origin is inside)."""
    n = len(poly)
    signs = set()
    best = math.inf
    for i in range(n):
        (px, py), (qx, qy) = poly[i], poly[(i + 1) % n]
        ex, ey = qx - px, qy - py
        c = _cross(ex, ey, -px, -py)
        if c != 0.0:
            signs.add(c > 0)
        t = min(1.0, max(0.0, -(px * ex + py * ey) / max(1e-12, ex * ex + ey * ey)))
        best = min(best, math.hypot(px + t * ex, py + t * ey))
    return 0.0 if len(signs) <= 1 else best


# ----------------------------------------------------------------------------- projection


class _Canvas:
    """The frame being drawn: image, id buffer and the world->camera transform."""

    def __init__(self, camera: CameraModel, pose: Sequence[float]) -> None:
        self.cam = camera
        self.W, self.H = camera.width, camera.height
        self.R, self.t = camera.world_extrinsics(pose)
        self.cam_pos = camera.camera_position_world(pose)
        self.image = np.empty((self.H, self.W, 3), np.uint8)
        self.ids = np.zeros((self.H, self.W), np.uint16)
        # Polygons beyond this get clipped in 2-D first so cv2's fixed point cannot overflow.
        self.guard = 8.0 * max(self.W, self.H)

    def to_camera(self, pts_world: np.ndarray) -> np.ndarray:
        return pts_world @ self.R.T + self.t

    def to_pixels(self, pc: np.ndarray) -> np.ndarray:
        cam = self.cam
        z = pc[:, 2]
        return np.column_stack([cam.fx * pc[:, 0] / z + cam.cx, cam.fy * pc[:, 1] / z + cam.cy])

    def polygon_uv(self, pc: np.ndarray) -> np.ndarray | None:
        """Camera-frame convex polygon -> pixel polygon, clipped at the near plane and,
        when huge, to a guard box. None when nothing is left."""
        if pc[:, 2].min() < NEAR_M:
            pc = _clip_near(pc)
            if pc is None:
                return None
        uv = self.to_pixels(pc)
        if np.abs(uv).max() > self.guard:
            uv = _clip_box(uv, -self.guard / 2, -self.guard / 2, self.guard / 2 + self.W, self.guard / 2 + self.H)
            if uv is None:
                return None
        return uv

    def fill(self, uv: np.ndarray, colour: Sequence[float], ident: int) -> None:
        # cv2 puts integer coordinates at pixel centres; ours are at i + 0.5.
        pts = np.round((uv - 0.5) * _ONE).astype(np.int32)
        cv2.fillConvexPoly(self.image, pts, colour, cv2.LINE_8, _SHIFT)
        cv2.fillConvexPoly(self.ids, pts, ident, cv2.LINE_8, _SHIFT)

    def fill_fixed(self, pts: np.ndarray, colour: Sequence[float], ident: int) -> None:
        cv2.fillConvexPoly(self.image, pts, colour, cv2.LINE_8, _SHIFT)
        cv2.fillConvexPoly(self.ids, pts, ident, cv2.LINE_8, _SHIFT)


def _clip_near(pc: np.ndarray) -> np.ndarray | None:
    """Sutherland-Hodgman against camera Z >= NEAR_M."""
    out = []
    n = len(pc)
    for i in range(n):
        p, q = pc[i], pc[(i + 1) % n]
        pin, qin = p[2] >= NEAR_M, q[2] >= NEAR_M
        if pin:
            out.append(p)
        if pin != qin:
            a = (NEAR_M - p[2]) / (q[2] - p[2])
            out.append(p + a * (q - p))
    return np.array(out) if len(out) >= 3 else None


def _clip_box(uv: np.ndarray, x0: float, y0: float, x1: float, y1: float) -> np.ndarray | None:
    """Sutherland-Hodgman of a 2-D polygon against an axis-aligned box."""
    poly = [tuple(p) for p in uv]
    for axis, bound, keep_greater in ((0, x0, True), (0, x1, False), (1, y0, True), (1, y1, False)):
        out = []
        n = len(poly)
        for i in range(n):
            p, q = poly[i], poly[(i + 1) % n]
            pin = (p[axis] >= bound) if keep_greater else (p[axis] <= bound)
            qin = (q[axis] >= bound) if keep_greater else (q[axis] <= bound)
            if pin:
                out.append(p)
            if pin != qin:
                a = (bound - p[axis]) / (q[axis] - p[axis])
                out.append((p[0] + a * (q[0] - p[0]), p[1] + a * (q[1] - p[1])))
        poly = out
        if len(poly) < 3:
            return None
    return np.array(poly)


# ----------------------------------------------------------------------------- background


@dataclass(frozen=True, eq=False)
class _FloorRows:
    """Per camera: which image rows show floor, their forward distance and texture level."""

    r0: int  # first floor row
    distance: np.ndarray  # (H - r0,) forward distance of each floor row, m
    bands: tuple[tuple[int, int, int], ...]  # (first row, end row, texture level)


@lru_cache(maxsize=16)
def _floor_rows(config: CameraConfig) -> _FloorRows:
    cam = CameraModel(config)
    H = cam.height
    # First floor row: the first whose centre is a pixel below the horizon (rows nearer to
    # it are 100+ m away and belong to the fog anyway).
    r0 = min(H, max(0, int(math.floor(cam.horizon_v + 1.0))))
    dist = np.array([cam.forward_distance_of_row(r + 0.5) or 1e6 for r in range(r0, H)])
    level = np.zeros(len(dist), np.int64)
    for k, spec in enumerate(FLOOR_LEVELS):
        level[dist >= spec.from_m] = k
    bands = []
    start = 0
    while start < len(dist):
        end = start
        while end < len(dist) and level[end] == level[start]:
            end += 1
        bands.append((r0 + start, r0 + end, int(level[start])))
        start = end
    return _FloorRows(r0=r0, distance=dist, bands=tuple(bands))


@lru_cache(maxsize=64)
def _fog_rows(config: CameraConfig, fog_distance_m: float) -> tuple[slice, np.ndarray] | None:
    rows = _floor_rows(config)
    fog = 1.0 - np.exp(-rows.distance / fog_distance_m)
    far = np.flatnonzero(fog > 0.08)
    if far.size == 0:
        return None
    sl = slice(rows.r0 + int(far[0]), rows.r0 + int(far[-1]) + 1)
    return sl, fog[far[0] : far[-1] + 1].astype(np.float32)[:, None, None]


def _draw_background(canvas: _Canvas, pose: Sequence[float], style: SceneStyle) -> None:
    cam, img = canvas.cam, canvas.image
    rows = _floor_rows(cam.config)
    np.copyto(img[: rows.r0], _sky(style.ceiling_colour, style.far_colour, cam.config)[: rows.r0])
    if not rows.bands:
        return
    tex = floor_texture(style)
    to_img = np.linalg.inv(cam.floor_homography(pose))
    cx, cy = float(canvas.cam_pos[0]), float(canvas.cam_pos[1])
    for ra, rb, k in rows.bands:
        level = tex.levels[k]
        ox, oy = level.origin(cx, cy)
        s = 1.0 / level.metres_per_texel
        to_tex = np.array([[s, 0, -ox * s - 0.5], [0, s, -oy * s - 0.5], [0, 0, 1.0]])
        # dst pixel (X, Y) of this band has its centre at (X + 0.5, ra + Y + 0.5).
        shift = np.array([[1, 0, 0.5], [0, 1, ra + 0.5], [0, 0, 1.0]])
        cv2.warpPerspective(
            level.image, to_tex @ to_img @ shift, (canvas.W, rb - ra), dst=img[ra:rb],
            flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_CONSTANT,
            borderValue=tex.border,
        )
    fog = _fog_rows(cam.config, style.fog_distance_m)
    if fog is not None:
        sl, w = fog
        img[sl] = (img[sl].astype(np.float32) * (1 - w) + tex.mean_colour * w).astype(np.uint8)


@lru_cache(maxsize=64)
def _sky(ceiling: tuple[int, int, int], far: tuple[int, int, int], config: CameraConfig) -> np.ndarray:
    """What is seen where nothing is drawn: the far colour, turning to the ceiling colour
    towards the top of the image above the horizon."""
    cam = CameraModel(config)
    out = np.empty((cam.height, cam.width, 3), np.uint8)
    out[:] = far
    top = int(min(cam.height, max(0, math.floor(cam.horizon_v))))
    if top > 0:
        a = np.linspace(0.0, 1.0, top, dtype=np.float32)[:, None, None]
        grad = np.asarray(ceiling, np.float32) * (1 - a) + np.asarray(far, np.float32) * a
        out[:top] = grad.astype(np.uint8)
    out.setflags(write=False)
    return out


#: How dark the contact shadow under an obstacle is, relative to a solid block.
_SHADOW_WEIGHT = {"chair": 0.45, "table": 0.4, "person_legs": 0.6}
_SHADOW_RINGS = ((1.35, 0.25), (1.18, 0.55), (1.04, 1.0))  # (footprint scale, darkness)


def _draw_contact_shadows(canvas: _Canvas, obstacles: Sequence[Obstacle], style: SceneStyle) -> None:
    """Darken the floor under each obstacle (soft, stepped rings), so objects sit on the
    floor instead of floating over it. Drawn before walls and obstacles cover it."""
    if not obstacles:
        return
    H, W = canvas.H, canvas.W
    mask = np.zeros((H, W), np.uint8)
    lo = np.array([W, H], np.int64)
    hi = np.array([0, 0], np.int64)
    strength = 0.15 + 0.55 * (1.0 - style.ambient)
    for o in obstacles:
        fp = np.asarray(_footprint(o))
        centre = fp.mean(0)
        weight = _SHADOW_WEIGHT.get(o.cls, 1.0)
        for scale, dark in _SHADOW_RINGS:
            ring = centre + (fp - centre) * scale
            pts = np.column_stack([ring, np.zeros(4)])
            uv = canvas.polygon_uv(canvas.to_camera(pts))
            if uv is None:
                break
            cv2.fillConvexPoly(mask, np.round((uv - 0.5) * _ONE).astype(np.int32), int(255 * dark * weight), cv2.LINE_8, _SHIFT)
            if scale == _SHADOW_RINGS[0][0]:
                lo = np.minimum(lo, np.floor(uv.min(0)).astype(np.int64))
                hi = np.maximum(hi, np.ceil(uv.max(0)).astype(np.int64))
    x0, y0 = max(0, int(lo[0]) - 2), max(0, int(lo[1]) - 2)
    x1, y1 = min(W, int(hi[0]) + 2), min(H, int(hi[1]) + 2)
    if x1 <= x0 or y1 <= y0:
        return
    m = cv2.blur(mask[y0:y1, x0:x1], (3, 3)).astype(np.float32) * (strength / 255.0)
    crop = canvas.image[y0:y1, x0:x1]
    crop[:] = (crop.astype(np.float32) * (1.0 - m[..., None])).astype(np.uint8)


# ----------------------------------------------------------------------------- ordering


@lru_cache(maxsize=4096)
def _footprint(o: Obstacle) -> tuple[tuple[float, float], ...]:
    return tuple(o.footprint())


def footprint_in_robot_frame(o: Obstacle, pose: Sequence[float]) -> list[tuple[float, float]]:
    """The obstacle's footprint corners in the robot frame (x forward, y left) at `pose`."""
    ch, sh = math.cos(pose[2]), math.sin(pose[2])
    out = []
    for x, y in _footprint(o):
        dx, dy = x - pose[0], y - pose[1]
        out.append((ch * dx + sh * dy, -sh * dx + ch * dy))
    return out


def _path_rect(half_width_m: float, length_m: float) -> list[tuple[float, float]]:
    return [(0.0, -half_width_m), (length_m, -half_width_m), (length_m, half_width_m), (0.0, half_width_m)]


def in_path(o: Obstacle, pose: Sequence[float], half_width_m: float = 0.25, length_m: float = 3.0) -> bool:
    """Does the obstacle's footprint overlap the rectangle the robot would sweep driving
    `length_m` straight ahead (2 `half_width_m` wide, from its reference point)?"""
    return _convex_overlap(footprint_in_robot_frame(o, pose), _path_rect(half_width_m, length_m))


def distance_to(o: Obstacle, pose: Sequence[float]) -> float:
    """Horizontal distance from the robot's reference point to the obstacle's footprint."""
    return _point_polygon_distance(footprint_in_robot_frame(o, pose))


@dataclass
class _Item:
    kind: str  # "wall" | "obstacle"
    index: int
    pts: list[tuple[float, float]]  # footprint in (forward, left) from the camera, clipped
    closed: bool
    amin: float
    amax: float
    mid_distance: float


def _make_items(
    canvas: _Canvas, pose: Sequence[float], walls: Sequence[Wall], obstacles: Sequence[Obstacle]
) -> list[_Item]:
    cx, cy = float(canvas.cam_pos[0]), float(canvas.cam_pos[1])
    ch, sh = math.cos(pose[2]), math.sin(pose[2])
    lim = min(math.pi / 2, math.atan(canvas.cam.cx / canvas.cam.fx) + 0.25)
    near2d = 0.01

    def rel(x: float, y: float) -> tuple[float, float]:
        dx, dy = x - cx, y - cy
        return ch * dx + sh * dy, -sh * dx + ch * dy

    items: list[_Item] = []
    for kind, seq in (("wall", walls), ("obstacle", obstacles)):
        for i, obj in enumerate(seq):
            if kind == "wall":
                raw = [rel(obj.x1, obj.y1), rel(obj.x2, obj.y2)]
                closed = False
            else:
                raw = [rel(x, y) for x, y in _footprint(obj)]
                closed = True
            pts = _clip_front_2d(raw, closed, near2d)
            if len(pts) < 2:
                continue
            angles = [math.atan2(l_, f) for f, l_ in pts]
            amin, amax = min(angles), max(angles)
            if amax < -lim or amin > lim:
                continue
            mid = 0.5 * (max(amin, -lim) + min(amax, lim))
            d = _ray_distance(pts, closed, mid)
            if not math.isfinite(d):
                d = min(math.hypot(f, l_) for f, l_ in pts)
            items.append(_Item(kind, i, pts, closed, amin, amax, d))
    return items


def _painter_order(items: list[_Item], lim: float) -> list[_Item]:
    """Far-to-near drawing order from pairwise 2-D occlusion tests."""
    ts: TopologicalSorter[int] = TopologicalSorter()
    for i in range(len(items)):
        ts.add(i)
    for i in range(len(items)):
        a = items[i]
        for j in range(i + 1, len(items)):
            b = items[j]
            lo = max(a.amin, b.amin, -lim)
            hi = min(a.amax, b.amax, lim)
            if hi - lo <= 1e-9:
                continue
            theta = 0.5 * (lo + hi)
            da = _ray_distance(a.pts, a.closed, theta)
            db = _ray_distance(b.pts, b.closed, theta)
            if not (math.isfinite(da) and math.isfinite(db)) or abs(da - db) < 1e-9:
                continue
            if da > db:
                ts.add(j, i)  # a is farther: draw a before b
            else:
                ts.add(i, j)
    try:
        return [items[k] for k in ts.static_order()]
    except CycleError:
        return sorted(items, key=lambda it: -it.mid_distance)


# ----------------------------------------------------------------------------- drawing


def _light(style: SceneStyle) -> np.ndarray:
    v = np.asarray(style.light_dir, np.float64)
    n = np.linalg.norm(v)
    return v / n if n > 0 else np.array([0.0, 0.0, 1.0])


WALL_SEGMENT_M = 1.0  # walls are shaded per segment of about this length


def _haze(style: SceneStyle, distance: np.ndarray | float) -> np.ndarray | float:
    """Fraction of the far colour mixed into a surface at `distance`: far things fade."""
    return 1.0 - np.exp(-np.asarray(distance) / style.fog_distance_m)


def _draw_wall(
    canvas: _Canvas, wall: Wall, style: SceneStyle, light: np.ndarray, door_ids: list[int]
) -> list[tuple[int, np.ndarray | None]]:
    """Draw a wall (in segments, each fading with its distance), its baseboard and doors
    (coplanar, drawn in that order); returns (door id, pixel polygon of the door with its
    frame) per door, the polygon None when the door is wholly behind the camera."""
    p1 = np.array([wall.x1, wall.y1, 0.0])
    d = np.array([wall.x2 - wall.x1, wall.y2 - wall.y1, 0.0]) / wall.length
    n = np.array([d[1], -d[0], 0.0])
    if np.dot(n, canvas.cam_pos - p1) < 0:
        n = -n
    shade = style.ambient + (1 - style.ambient) * max(0.0, float(n @ light))

    n_seg = max(1, int(math.ceil(wall.length / WALL_SEGMENT_M)))
    edges = np.linspace(0.0, wall.length, n_seg + 1)
    # (s0, s1, z0, z1) along the wall and up, colour, id; later entries are drawn on top.
    quads: list[tuple[float, float, float, float, tuple[int, int, int], int]] = [
        (float(edges[i]), float(edges[i + 1]), 0.0, wall.height_m, wall.colour, WALL_ID)
        for i in range(n_seg)
    ]
    if wall.baseboard_colour is not None and wall.baseboard_height_m > 0:
        quads += [
            (float(edges[i]), float(edges[i + 1]), 0.0, wall.baseboard_height_m, wall.baseboard_colour, WALL_ID)
            for i in range(n_seg)
        ]
    frames: list[int] = []
    for door, ident in zip(wall.doors, door_ids):
        fw, o, w = door.frame_width_m, door.offset_m, door.width_m
        frames.append(len(quads))
        quads.append((o - fw, o + w + fw, 0.0, door.height_m + fw, door.frame_colour, ident))
        quads.append((o, o + w, 0.0, door.height_m, door.colour, ident))
        hs = o + w - 0.1
        quads.append((hs, hs + 0.04, 0.95, 1.1, door.handle_colour, ident))
    q = np.array([qq[:4] for qq in quads])
    corners = np.empty((len(quads), 4, 3))
    corners[:, :, :2] = p1[:2] + q[:, [0, 1, 1, 0], None] * d[:2]
    corners[:, :, 2] = q[:, [2, 2, 3, 3]]
    pc = canvas.to_camera(corners.reshape(-1, 3)).reshape(-1, 4, 3)
    # Colour: shade by orientation, then haze by the horizontal distance of the quad's middle.
    mid = p1[:2] + (0.5 * (q[:, 0] + q[:, 1]))[:, None] * d[:2]
    haze = _haze(style, np.hypot(*(mid - canvas.cam_pos[:2]).T))[:, None]
    base = np.array([qq[4] for qq in quads], np.float64) * shade
    colours = (base * (1 - haze) + np.asarray(style.far_colour, np.float64) * haze).tolist()

    polys: list[np.ndarray | None] = [None] * len(quads)
    zmin = pc[..., 2].min(1)
    front = np.flatnonzero(zmin >= NEAR_M)
    if front.size:
        uv = canvas.to_pixels(pc[front].reshape(-1, 3)).reshape(-1, 4, 2)
        big = np.abs(uv).reshape(len(front), -1).max(1) > canvas.guard
        for k, i in enumerate(front.tolist()):
            polys[i] = canvas.polygon_uv(pc[i]) if big[k] else uv[k]
    for i in np.flatnonzero((zmin < NEAR_M) & (pc[..., 2].max(1) > NEAR_M)).tolist():
        polys[i] = canvas.polygon_uv(pc[i])
    for poly, colour, qq in zip(polys, colours, quads):
        if poly is not None:
            canvas.fill(poly, colour, qq[5])
    return [(ident, polys[k]) for ident, k in zip(door_ids, frames)]


def _draw_obstacle(
    canvas: _Canvas, mesh: Mesh, style: SceneStyle, light: np.ndarray, ident: int
) -> np.ndarray | None:
    """Draw an obstacle: parts far to near, inside a part its camera-facing faces far to
    near, each followed by its decals. Returns its geometric box (u0, v0, u1, v1), not yet
    clipped to the image, or None when it is wholly behind the near plane."""
    cam = canvas.cam_pos
    pc = canvas.to_camera(mesh.vertices)
    to_cam = cam - mesh.points
    facing = np.einsum("ij,ij->i", to_cam, mesh.normals) > 0
    shade = style.ambient + (1 - style.ambient) * np.clip(mesh.normals @ light, 0.0, 1.0)
    haze = float(_haze(style, math.hypot(*(mesh.part_centres[:, :2].mean(0) - cam[:2]))))
    colours = (
        mesh.colours * (shade[:, None] * (1 - haze)) + np.asarray(style.far_colour, np.float32) * haze
    ).tolist()
    fast = bool(pc[:, 2].min() >= NEAR_M)
    if fast:
        uv = canvas.to_pixels(pc)
        fast = bool(np.abs(uv).max() <= canvas.guard)
    if fast:
        body_uv = uv[mesh.body_vertex]
        box = np.concatenate([body_uv.min(0), body_uv.max(0)])
        fixed = np.round((uv - 0.5) * _ONE).astype(np.int32)
    else:
        lo = np.array([np.inf, np.inf])
        hi = -lo
        for f in mesh.body_faces:
            fuv = canvas.polygon_uv(pc[mesh.faces[f]])
            if fuv is not None:
                lo = np.minimum(lo, fuv.min(0))
                hi = np.maximum(hi, fuv.max(0))
        if not np.isfinite(lo).all():
            return None
        box = np.concatenate([lo, hi])
    body = mesh.body_faces[facing[mesh.body_faces]]
    if body.size == 0:
        return box
    part_d = np.einsum("ij,ij->i", mesh.part_centres - cam, mesh.part_centres - cam)
    part_rank = np.empty(len(part_d), np.int64)
    part_rank[np.argsort(-part_d, kind="stable")] = np.arange(len(part_d))
    depth = np.einsum("ij,ij->i", to_cam[body], to_cam[body])
    order = body[np.lexsort((-depth, part_rank[mesh.face_part[body]]))]
    faces, decals = mesh.faces, mesh.decals
    for f in order.tolist():
        for g in (f, *decals.get(f, ())):
            if fast:
                canvas.fill_fixed(fixed[faces[g]], colours[g], ident)
            else:
                fuv = canvas.polygon_uv(pc[faces[g]])
                if fuv is not None:
                    canvas.fill(fuv, colours[g], ident)
    return box


# ----------------------------------------------------------------------------- post


def _post_process(img: np.ndarray, style: SceneStyle, rng: np.random.Generator | None) -> np.ndarray:
    H, W = img.shape[:2]
    if style.motion_blur_px >= 1.0:
        k = motion_blur_kernel(round(style.motion_blur_px, 1), round(style.motion_blur_angle_deg))
        img = cv2.filter2D(img, -1, k, borderType=cv2.BORDER_REPLICATE)
    gain = lighting_map(style, W, H)
    if gain is not None or style.noise_sigma > 0:
        f = img.astype(np.float32)
        if gain is not None:
            f *= gain
        if style.noise_sigma > 0:
            bank = noise_bank(W, H)
            g = rng if rng is not None else np.random.default_rng(0)
            oy, ox = int(g.integers(0, H + 1)), int(g.integers(0, W + 1))
            f += style.noise_sigma * bank[oy : oy + H, ox : ox + W]
        np.clip(f, 0, 255, out=f)
        img = f.astype(np.uint8)
    if style.jpeg_quality is not None:
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(style.jpeg_quality)])
        if ok:
            img = cv2.imdecode(buf, cv2.IMREAD_COLOR)
    return img


# ----------------------------------------------------------------------------- entry point


def render_view(
    camera: CameraModel,
    pose: Sequence[float],
    walls: Sequence[Wall],
    obstacles: Sequence[Obstacle],
    style: SceneStyle | None = None,
    rng: np.random.Generator | None = None,
    *,
    annotate: Collection[str] | None = None,
    min_visible_fraction: float = 0.3,
    min_box_px: float = 3.0,
    path_half_width_m: float = 0.25,
    path_length_m: float = 3.0,
) -> RenderedFrame:
    """Render the view of a robot at `pose` = (x, y, heading) and annotate what it sees.

    `annotate`: class names to put boxes around (None: every obstacle class and doors);
    other obstacles are still drawn (distractors). `rng` only drives the sensor noise, so
    the same arguments give the same image. An object is annotated when at least
    `min_visible_fraction` of its in-image silhouette survives occlusion and its box is at
    least `min_box_px` wide and tall.
    """
    style = style if style is not None else SceneStyle()
    canvas = _Canvas(camera, pose)
    light = _light(style)
    _draw_background(canvas, pose, style)

    n_obs = len(obstacles)
    door_ids: list[list[int]] = []
    next_id = FIRST_OBJECT_ID + n_obs
    for w in walls:
        door_ids.append(list(range(next_id, next_id + len(w.doors))))
        next_id += len(w.doors)
    if next_id > np.iinfo(np.uint16).max:
        raise ValueError(f"render_view: too many objects ({next_id}) for the id buffer")

    lim = min(math.pi / 2, math.atan(camera.cx / camera.fx) + 0.25)
    items = _painter_order(_make_items(canvas, pose, walls, obstacles), lim)
    _draw_contact_shadows(canvas, [obstacles[it.index] for it in items if it.kind == "obstacle"], style)

    # (id, label, source index, geometric box, silhouette pixels at draw time)
    drawn: list[tuple[int, str, int, np.ndarray, int]] = []
    W, H = canvas.W, canvas.H
    want = None if annotate is None else set(annotate)

    def silhouette(ident: int, box: np.ndarray) -> tuple[np.ndarray, int] | None:
        cb = np.array([max(0.0, box[0]), max(0.0, box[1]), min(W, box[2]), min(H, box[3])])
        if cb[2] <= cb[0] or cb[3] <= cb[1]:
            return None
        x0, y0 = int(math.floor(cb[0])), int(math.floor(cb[1]))
        x1, y1 = int(math.ceil(cb[2])), int(math.ceil(cb[3]))
        return cb, int(np.count_nonzero(canvas.ids[y0:y1, x0:x1] == ident))

    door_counter = 0
    door_source: dict[int, int] = {}
    for wi, w in enumerate(walls):
        for ident in door_ids[wi]:
            door_source[ident] = door_counter
            door_counter += 1

    for item in items:
        if item.kind == "wall":
            doors = _draw_wall(canvas, walls[item.index], style, light, door_ids[item.index])
            if want is not None and DOOR_CLASS not in want:
                continue
            for ident, poly in doors:
                if poly is None:
                    continue
                box = np.concatenate([poly.min(0), poly.max(0)])
                sil = silhouette(ident, box)
                if sil is not None:
                    drawn.append((ident, DOOR_CLASS, -1 - door_source[ident], box, sil[1]))
        else:
            ob = obstacles[item.index]
            ident = FIRST_OBJECT_ID + item.index
            box = _draw_obstacle(canvas, build_mesh(ob), style, light, ident)
            if box is None or (want is not None and ob.cls not in want):
                continue
            sil = silhouette(ident, box)
            if sil is not None:
                drawn.append((ident, ob.cls, item.index, box, sil[1]))

    rows: list[tuple[np.ndarray, str, float, float, float, bool, bool, int]] = []
    ch, sh = math.cos(pose[2]), math.sin(pose[2])
    path_rect = _path_rect(path_half_width_m, path_length_m)
    for ident, label, src, box, sil_px in drawn:
        if sil_px <= 0:
            continue
        cb = np.array([max(0.0, box[0]), max(0.0, box[1]), min(W, box[2]), min(H, box[3])])
        x0, y0 = int(math.floor(cb[0])), int(math.floor(cb[1]))
        x1, y1 = int(math.ceil(cb[2])), int(math.ceil(cb[3]))
        m = canvas.ids[y0:y1, x0:x1] == ident
        frac = int(np.count_nonzero(m)) / sil_px
        if frac < min_visible_fraction:
            continue
        truncated = bool(
            cb[0] > box[0] + 1e-6 or cb[1] > box[1] + 1e-6
            or cb[2] < box[2] - 1e-6 or cb[3] < box[3] - 1e-6
        )
        ys = np.flatnonzero(m.any(1))
        xs = np.flatnonzero(m.any(0))
        if xs.size == 0:
            continue
        vx0, vx1 = x0 + xs[0], x0 + xs[-1] + 1.0
        vy0, vy1 = y0 + ys[0], y0 + ys[-1] + 1.0
        # Shrink to the visible pixels only where they stop well short of the geometry.
        if vx0 > cb[0] + 1.0:
            cb[0] = vx0
        if vx1 < cb[2] - 1.0:
            cb[2] = vx1
        if vy0 > cb[1] + 1.0:
            cb[1] = vy0
        if vy1 < cb[3] - 1.0:
            cb[3] = vy1
        if cb[2] - cb[0] < min_box_px or cb[3] - cb[1] < min_box_px:
            continue
        # Ground truth geometry in the robot frame.
        if src >= 0:
            fp_list = footprint_in_robot_frame(obstacles[src], pose)
            dist = _point_polygon_distance(fp_list)
            centre = np.mean(fp_list, axis=0)
            in_path = _convex_overlap(fp_list, path_rect)
        else:
            wall, door = _door_by_source(walls, -1 - src)
            dvec = np.array([wall.x2 - wall.x1, wall.y2 - wall.y1]) / wall.length
            mid = np.array([wall.x1, wall.y1]) + dvec * (door.offset_m + door.width_m / 2) - [pose[0], pose[1]]
            centre = np.array([ch * mid[0] + sh * mid[1], -sh * mid[0] + ch * mid[1]])
            dist = float(np.hypot(*centre))
            in_path = False
        rows.append((cb, label, dist, math.atan2(centre[1], centre[0]), frac, truncated, in_path, src))

    image = _post_process(canvas.image, style, rng)
    n = len(rows)
    return RenderedFrame(
        image=image,
        boxes=np.array([r[0] for r in rows], np.float32).reshape(n, 4),
        labels=[r[1] for r in rows],
        distances=np.array([r[2] for r in rows], np.float32),
        bearings=np.array([r[3] for r in rows], np.float32),
        visible_fractions=np.array([r[4] for r in rows], np.float32),
        truncated=np.array([r[5] for r in rows], bool),
        in_path=np.array([r[6] for r in rows], bool),
        source_indices=np.array([r[7] for r in rows], np.int64),
        instance_mask=canvas.ids,
    )


def _door_by_source(walls: Sequence[Wall], k: int) -> tuple[Wall, Door]:
    for w in walls:
        if k < len(w.doors):
            return w, w.doors[k]
        k -= len(w.doors)
    raise IndexError(k)
