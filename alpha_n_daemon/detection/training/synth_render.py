"""Render what the robot's camera sees in a world of walls and obstacles, with exact boxes.

One frame, step by step:

1. Background: far colour above the horizon, then the floor texture warped onto the floor
   plane by its homography (world-anchored, so it slides correctly as the robot drives),
   one blur level per distance band, fading to its mean colour far away; then a soft
   contact shadow under each obstacle.
2. Walls and obstacles, far to near (painter's algorithm). Every item stands on the floor
   and is a vertical extrusion of a 2-D footprint (a wall segment, an obstacle rectangle),
   so "A hides B" is decided in 2-D: along a ray through both footprints' common angular
   range, the nearer one is drawn later. Non-crossing footprints give a consistent order,
   which a topological sort turns into a drawing order (distance order if a cycle shows up,
   e.g. for overlapping footprints: a box under a table is not handled). Inside an obstacle,
   parts go far to near and each part's faces are back-face culled, then drawn far to near
   with their decals. Surfaces are flat-shaded and fade towards the far colour with
   distance. Each polygon is also drawn into an instance-id buffer.
3. Camera artefacts: linear motion blur, lighting (gain, gradient, vignetting, colour cast),
   sensor noise, a tone curve, JPEG re-encoding. None of them moves a box.

Boxes come from geometry, not pixels: the min/max of the projected solid vertices (after
clipping at the near plane); for an object cut by the image border, the extent of its
silhouette (convex hulls of its parts) clipped to the image. The id buffer then says how
much of each object is still visible: an object under `min_visible_fraction` of its
in-image silhouette is dropped, and a box is shrunk to the visible pixels only where they
stop more than a pixel short of the geometric edge (so unoccluded boxes stay exact to
sub-pixel precision).

Pixel convention: continuous coordinates, pixel (i, j) covers [i, i+1) x [j, j+1); boxes are
x1, y1, x2, y2 in that frame, within [0, W] x [0, H].
"""

from __future__ import annotations

import math
from collections.abc import Collection, Iterator, Sequence
from dataclasses import dataclass
from functools import lru_cache
from graphlib import CycleError, TopologicalSorter
from typing import overload

import cv2
import numpy as np

from alpha_n_daemon.detection.camera_model import CameraConfig, CameraModel
from alpha_n_daemon.detection.classes import CORNER_CLASS, DOOR_CLASS
from alpha_n_daemon.detection.training.synth_annotate import (
    Drawn,
    Row,
    assign_ids,
    corner_drawn,
    door_centre,
    drawn_by_id,
    finish,
    is_difficult,
    wall_corners,
)
from alpha_n_daemon.detection.training.synth_geometry import (
    FIXED_ONE,
    FIXED_SHIFT,
    NEAR_M,
    clip_box,
    clip_front_2d,
    clip_near,
    convex_overlap,
    footprint_cached,
    footprint_in_robot_frame,
    path_rect,
    point_polygon_distance,
    ray_distance,
    to_robot,
)
from alpha_n_daemon.detection.training.synth_meshes import Mesh, build_mesh
from alpha_n_daemon.detection.training.synth_textures import (
    FLOOR_LEVELS,
    floor_texture,
    gamma_lut,
    lighting_map,
    motion_blur_kernel,
    noise_bank,
)
from alpha_n_daemon.detection.training.synth_world import Obstacle, SceneStyle, Wall


@dataclass(frozen=True, eq=False)
class RenderedFrame:
    """A rendered image and its ground truth (one row per annotated object).

    `distances`: horizontal distance (m) from the robot's reference point to the nearest
    point of the object's footprint (doors: to the doorway's middle; corners: to the
    corner). `bearings`: bearing
    (rad, positive left) of the footprint centre. `in_path`: the footprint overlaps the
    path rectangle ahead (`path_length_m` x 2 `path_half_width_m`); always False for doors
    and corners.
    `difficult`: hard to see (box under `difficult_px` on a side, or less than half of
    it visible), for evaluations that ignore such objects as VOC does.
    `source_kinds` / `source_indices`: what each row is: ("obstacle", index into
    `obstacles`), ("door", k-th door counting over `walls` in order) or ("corner", k-th
    place where two walls meet at an angle). `instance_mask` (H, W) uint16 says what each
    pixel shows: 0 floor, ceiling or far colour; 1 + w wall w; 1 + len(walls) + i obstacle
    i; then doors in order. `instance_ids` gives each row's value in it (0 for corners,
    which are made of their two walls' pixels).
    """

    image: np.ndarray
    boxes: np.ndarray
    labels: list[str]
    distances: np.ndarray
    bearings: np.ndarray
    visible_fractions: np.ndarray
    truncated: np.ndarray
    in_path: np.ndarray
    difficult: np.ndarray
    source_kinds: list[str]
    source_indices: np.ndarray
    instance_ids: np.ndarray
    instance_mask: np.ndarray

    @property
    def path_blocked(self) -> bool:
        """Some annotated obstacle stands in the path rectangle ahead."""
        return bool(self.in_path.any())

    def __len__(self) -> int:
        return len(self.labels)


# ----------------------------------------------------------------------------- 2-D helpers












# ----------------------------------------------------------------------------- projection


class Canvas:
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
        self.bearing_limit = _bearing_limit(camera.config)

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
            clipped = clip_near(pc)
            if clipped is None:
                return None
            pc = clipped
        uv = self.to_pixels(pc)
        if np.abs(uv).max() > self.guard:
            g = self.guard / 2
            boxed = clip_box(uv, -g, -g, g + self.W, g + self.H)
            if boxed is None:
                return None
            uv = boxed
        return uv

    def fill(self, uv: np.ndarray, colour: Sequence[float], ident: int) -> None:
        # cv2 puts integer coordinates at pixel centres; ours are at i + 0.5.
        pts = np.round((uv - 0.5) * FIXED_ONE).astype(np.int32)
        cv2.fillConvexPoly(self.image, pts, colour, cv2.LINE_8, FIXED_SHIFT)
        cv2.fillConvexPoly(self.ids, pts, ident, cv2.LINE_8, FIXED_SHIFT)

    def fill_fixed(self, pts: np.ndarray, colour: Sequence[float], ident: int) -> None:
        cv2.fillConvexPoly(self.image, pts, colour, cv2.LINE_8, FIXED_SHIFT)
        cv2.fillConvexPoly(self.ids, pts, ident, cv2.LINE_8, FIXED_SHIFT)


@lru_cache(maxsize=16)
def _bearing_limit(config: CameraConfig) -> float:
    """Largest |bearing| any pixel of the image looks along, plus a margin: footprints
    wholly beyond it cannot be seen. (With the camera pitched, image columns fan out, so
    the corners see wider than the horizontal field of view.)"""
    cam = CameraModel(config)
    edge = [(0.0, 0.0), (cam.width, 0.0), (0.0, cam.height), (cam.width, cam.height)]
    edge += [(0.0, min(cam.height, max(0.0, cam.horizon_v))), (cam.width, cam.cy)]
    widest = max(abs(cam.bearing_of_pixel(u, v)) for u, v in edge)
    return min(math.pi / 2, widest + 0.1)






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


def _draw_background(canvas: Canvas, pose: Sequence[float], style: SceneStyle) -> None:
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


@lru_cache(maxsize=16)
def _sky(
    ceiling: tuple[int, int, int], far: tuple[int, int, int], config: CameraConfig
) -> np.ndarray:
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


def _draw_contact_shadows(
    canvas: Canvas, obstacles: Sequence[Obstacle], style: SceneStyle
) -> None:
    """Darken the floor under each obstacle (soft, stepped rings), so objects sit on the
    floor instead of floating over it. Drawn before walls and obstacles cover it."""
    if not obstacles or style.contact_shadow <= 0:
        return
    H, W = canvas.H, canvas.W
    fps = np.array([footprint_cached(o) for o in obstacles])  # (n, 4, 2)
    centres = fps.mean(1, keepdims=True)
    scales = np.array([r[0] for r in _SHADOW_RINGS])[None, :, None, None]
    rings = centres[:, None] + (fps[:, None] - centres[:, None]) * scales  # (n, r, 4, 2)
    pts = np.concatenate([rings.reshape(-1, 2), np.zeros((rings.size // 2, 1))], axis=1)
    pc = canvas.to_camera(pts).reshape(len(obstacles), len(_SHADOW_RINGS), 4, 3)
    mask: np.ndarray | None = None
    lo = np.array([W, H], np.int64)
    hi = np.array([0, 0], np.int64)
    for i, o in enumerate(obstacles):
        weight = _SHADOW_WEIGHT.get(o.cls, 1.0)
        for r, (_, dark) in enumerate(_SHADOW_RINGS):
            uv = canvas.polygon_uv(pc[i, r])
            if uv is None or _outside(uv, W, H):
                break
            if mask is None:
                mask = np.zeros((H, W), np.uint8)
            pts = np.round((uv - 0.5) * FIXED_ONE).astype(np.int32)
            cv2.fillConvexPoly(mask, pts, int(255 * dark * weight), cv2.LINE_8, FIXED_SHIFT)
            if r == 0:  # the outermost ring bounds what changes
                lo = np.minimum(lo, np.floor(uv.min(0)).astype(np.int64))
                hi = np.maximum(hi, np.ceil(uv.max(0)).astype(np.int64))
    if mask is None:
        return
    x0, y0 = max(0, int(lo[0]) - 2), max(0, int(lo[1]) - 2)
    x1, y1 = min(W, int(hi[0]) + 2), min(H, int(hi[1]) + 2)
    if x1 <= x0 or y1 <= y0:
        return
    m = cv2.blur(mask[y0:y1, x0:x1], (3, 3))
    # image *= 1 - strength * m / 255, in 8-bit: cv2.multiply saturates and rounds.
    keep = (255 - np.round(m.astype(np.float32) * style.contact_shadow)).astype(np.uint8)
    crop = canvas.image[y0:y1, x0:x1]
    cv2.multiply(crop, cv2.merge([keep, keep, keep]), dst=crop, scale=1.0 / 255.0)


# ----------------------------------------------------------------------------- ordering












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
    canvas: Canvas, pose: Sequence[float], walls: Sequence[Wall], obstacles: Sequence[Obstacle]
) -> list[_Item]:
    cx, cy = float(canvas.cam_pos[0]), float(canvas.cam_pos[1])
    ch, sh = math.cos(pose[2]), math.sin(pose[2])
    lim = canvas.bearing_limit
    near2d = 0.01

    def rel(x: float, y: float) -> tuple[float, float]:
        dx, dy = x - cx, y - cy
        return ch * dx + sh * dy, -sh * dx + ch * dy

    def outlines() -> Iterator[tuple[str, int, list[tuple[float, float]], bool]]:
        """(kind, index, outline relative to the camera, closed) of each wall, then each
        obstacle."""
        for i, wall in enumerate(walls):
            yield "wall", i, [rel(wall.x1, wall.y1), rel(wall.x2, wall.y2)], False
        for i, obstacle in enumerate(obstacles):
            yield "obstacle", i, [rel(x, y) for x, y in footprint_cached(obstacle)], True

    items: list[_Item] = []
    for kind, i, raw, closed in outlines():
        pts = clip_front_2d(raw, closed, near2d)
        if len(pts) < 2:
            continue
        angles = [math.atan2(l_, f) for f, l_ in pts]
        amin, amax = min(angles), max(angles)
        if amax < -lim or amin > lim:
            continue
        mid = 0.5 * (max(amin, -lim) + min(amax, lim))
        d = ray_distance(pts, closed, mid)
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
            da = ray_distance(a.pts, a.closed, theta)
            db = ray_distance(b.pts, b.closed, theta)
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


@overload
def _haze(style: SceneStyle, distance: np.ndarray) -> np.ndarray: ...
@overload
def _haze(style: SceneStyle, distance: float) -> float: ...
def _haze(style: SceneStyle, distance: np.ndarray | float) -> np.ndarray | float:
    """Fraction of the far colour mixed into a surface at `distance`: far things fade."""
    return 1.0 - np.exp(-np.asarray(distance) / style.fog_distance_m)


@dataclass(frozen=True, eq=False)
class _WallGeometry:
    """A wall's quads in world coordinates, in drawing order (segments, baseboard
    segments, then per door: frame, leaf, handle)."""

    corners: np.ndarray  # (Q, 4, 3)
    colours: np.ndarray  # (Q, 3) float, before shading
    mids: np.ndarray  # (Q, 2) middle of each quad on the floor plane
    door_of_quad: np.ndarray  # (Q,) -1 for the wall itself, else the door's index
    frames: tuple[int, ...]  # quad index of each door's frame (its outline)
    p1: np.ndarray  # (3,) the wall's first end
    normal: np.ndarray  # (3,) one of its horizontal normals


@lru_cache(maxsize=1024)
def _wall_geometry(wall: Wall) -> _WallGeometry:
    d = np.array([wall.x2 - wall.x1, wall.y2 - wall.y1]) / wall.length
    n_seg = max(1, int(math.ceil(wall.length / WALL_SEGMENT_M)))
    edges = np.linspace(0.0, wall.length, n_seg + 1)
    # (s0, s1, z0, z1) along the wall and up, colour, door index
    spans = [(float(edges[i]), float(edges[i + 1])) for i in range(n_seg)]
    quads: list[tuple[float, float, float, float, tuple[int, int, int], int]] = [
        (s0, s1, 0.0, wall.height_m, wall.colour, -1) for s0, s1 in spans
    ]
    if wall.baseboard_colour is not None and wall.baseboard_height_m > 0:
        bb_h, bb_c = wall.baseboard_height_m, wall.baseboard_colour
        quads += [(s0, s1, 0.0, bb_h, bb_c, -1) for s0, s1 in spans]
    frames: list[int] = []
    for k, door in enumerate(wall.doors):
        fw, o, w = door.frame_width_m, door.offset_m, door.width_m
        frames.append(len(quads))
        quads.append((o - fw, o + w + fw, 0.0, door.height_m + fw, door.frame_colour, k))
        quads.append((o, o + w, 0.0, door.height_m, door.colour, k))
        hs = o + w - 0.1
        quads.append((hs, hs + 0.04, 0.95, 1.1, door.handle_colour, k))
    q = np.array([qq[:4] for qq in quads])
    p1 = np.array([wall.x1, wall.y1])
    corners = np.empty((len(quads), 4, 3))
    corners[:, :, :2] = p1 + q[:, [0, 1, 1, 0], None] * d
    corners[:, :, 2] = q[:, [2, 2, 3, 3]]
    return _WallGeometry(
        corners=corners,
        colours=np.array([qq[4] for qq in quads], np.float64),
        mids=p1 + (0.5 * (q[:, 0] + q[:, 1]))[:, None] * d,
        door_of_quad=np.array([qq[5] for qq in quads], np.int64),
        frames=tuple(frames),
        p1=np.array([wall.x1, wall.y1, 0.0]),
        normal=np.array([d[1], -d[0], 0.0]),
    )


def _draw_wall(
    canvas: Canvas, wall: Wall, style: SceneStyle, light: np.ndarray, wall_id: int,
    door_ids: list[int],
) -> list[tuple[int, np.ndarray | None]]:
    """Draw a wall (in segments, each fading with its distance), its baseboard and doors
    (coplanar, drawn in that order); returns (door id, pixel polygon of the door with its
    frame) per door, the polygon None when the door is wholly behind the camera."""
    g = _wall_geometry(wall)
    n = g.normal if np.dot(g.normal, canvas.cam_pos - g.p1) >= 0 else -g.normal
    shade = style.ambient + (1 - style.ambient) * max(0.0, float(n @ light))
    nq = len(g.colours)
    pc = canvas.to_camera(g.corners.reshape(-1, 3)).reshape(nq, 4, 3)
    # Colour: shade by orientation, then haze by the horizontal distance of the quad's middle.
    delta = g.mids - canvas.cam_pos[:2]
    haze = _haze(style, np.sqrt(np.einsum("ij,ij->i", delta, delta)))[:, None]
    far = np.asarray(style.far_colour, np.float64)
    colours = (g.colours * (shade * (1 - haze)) + far * haze).tolist()
    ids = [wall_id if k < 0 else door_ids[k] for k in g.door_of_quad.tolist()]

    polys: list[np.ndarray | None] = [None] * nq
    zmin = pc[..., 2].min(1)
    zmax = pc[..., 2].max(1)
    W, H = canvas.W, canvas.H
    # Quads wholly in front of the near plane are projected in one batch; the rest are
    # clipped one by one. Drawing goes in quad order (decals after what they sit on).
    front = zmin >= NEAR_M
    if front.any():
        uv = canvas.to_pixels(pc[front].reshape(-1, 3)).reshape(-1, 4, 2)
        lo, hi = uv.min(1), uv.max(1)
        off = ((hi[:, 0] < 0) | (lo[:, 0] > W) | (hi[:, 1] < 0) | (lo[:, 1] > H)).tolist()
        big = (np.maximum(np.abs(lo), np.abs(hi)).max(1) > canvas.guard).tolist()
        fx = np.round((uv - 0.5) * FIXED_ONE).astype(np.int32)
    k = 0
    for i, is_front in enumerate(front.tolist()):
        if is_front:
            if big[k]:
                poly = polys[i] = canvas.polygon_uv(pc[i])
                if poly is not None and not _outside(poly, W, H):
                    canvas.fill(poly, colours[i], ids[i])
            else:
                polys[i] = uv[k]
                if not off[k]:
                    canvas.fill_fixed(fx[k], colours[i], ids[i])
            k += 1
        elif zmax[i] > NEAR_M:
            poly = polys[i] = canvas.polygon_uv(pc[i])
            if poly is not None and not _outside(poly, W, H):
                canvas.fill(poly, colours[i], ids[i])
    return [(door_ids[k], polys[i]) for k, i in enumerate(g.frames)]


def _outside(uv: np.ndarray, W: int, H: int) -> bool:
    lo, hi = uv.min(0), uv.max(0)
    return bool(hi[0] < 0 or lo[0] > W or hi[1] < 0 or lo[1] > H)


def _draw_obstacle(
    canvas: Canvas, mesh: Mesh, style: SceneStyle, light: np.ndarray, ident: int
) -> tuple[np.ndarray, list[np.ndarray]] | None:
    """Draw an obstacle: parts far to near, inside a part its camera-facing faces far to
    near, each followed by its decals. Returns its geometric box (u0, v0, u1, v1), not yet
    clipped to the image, and pixel point sets whose convex hulls make up its silhouette
    (one per convex part, or per near-clipped face); None when it is wholly behind the
    near plane."""
    cam = canvas.cam_pos
    pc = canvas.to_camera(mesh.vertices)
    to_cam = cam - mesh.points
    facing = np.einsum("ij,ij->i", to_cam, mesh.normals) > 0
    shade = style.ambient + (1 - style.ambient) * np.clip(mesh.normals @ light, 0.0, 1.0)
    # A little view-dependent light too: faces turned away from the lens darken, so two
    # sides of a box under a ceiling light do not merge into one flat patch.
    facing_cos = np.abs(np.einsum("ij,ij->i", to_cam, mesh.normals)) / np.maximum(
        1e-9, np.sqrt(np.einsum("ij,ij->i", to_cam, to_cam)))
    shade = shade * (0.72 + 0.28 * facing_cos)
    haze = float(_haze(style, math.hypot(*(mesh.part_centres[:, :2].mean(0) - cam[:2]))))
    far = np.asarray(style.far_colour, np.float32)
    colours = (mesh.colours * (shade[:, None] * (1 - haze)) + far * haze).tolist()
    fast = bool(pc[:, 2].min() >= NEAR_M)
    if fast:
        uv = canvas.to_pixels(pc)
        fast = bool(np.abs(uv).max() <= canvas.guard)
    if fast:
        body_uv = uv[mesh.body_vertex]
        box = np.concatenate([body_uv.min(0), body_uv.max(0)])
        fixed = np.round((uv - 0.5) * FIXED_ONE).astype(np.int32)
        silhouette = [uv[idx] for idx in mesh.part_body_vertices]
    else:
        silhouette = []
        for f in mesh.body_faces:
            fuv = canvas.polygon_uv(pc[mesh.faces[f]])
            if fuv is not None:
                silhouette.append(fuv)
        if not silhouette:
            return None
        allp = np.concatenate(silhouette)
        box = np.concatenate([allp.min(0), allp.max(0)])
    body = mesh.body_faces[facing[mesh.body_faces]]
    if body.size == 0:
        return box, silhouette
    part_d = np.einsum("ij,ij->i", mesh.part_centres - cam, mesh.part_centres - cam)
    part_rank = np.empty(len(part_d), np.int64)
    part_rank[np.argsort(-part_d, kind="stable")] = np.arange(len(part_d))
    depth = np.einsum("ij,ij->i", to_cam[body], to_cam[body])
    order = body[np.lexsort((-depth, part_rank[mesh.face_part[body]]))]
    faces = mesh.faces
    decals = mesh.decals if style.decals else {}
    for f in order.tolist():
        for g in (f, *decals.get(f, ())):
            if fast:
                canvas.fill_fixed(fixed[faces[g]], colours[g], ident)
            else:
                fuv = canvas.polygon_uv(pc[faces[g]])
                if fuv is not None:
                    canvas.fill(fuv, colours[g], ident)
    return box, silhouette




# ----------------------------------------------------------------------------- post


def _post_process(
    img: np.ndarray, style: SceneStyle, rng: np.random.Generator | None
) -> np.ndarray:
    """Camera artefacts, in the order the light meets them: motion blur, lighting and lens
    falloff, sensor noise, the tone curve, then JPEG compression."""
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
    if style.gamma != 1.0:
        img = cv2.LUT(img, gamma_lut(style.gamma))
    if style.jpeg_quality is not None:
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(style.jpeg_quality)])
        decoded = cv2.imdecode(buf, cv2.IMREAD_COLOR) if ok else None
        if decoded is not None:
            img = decoded
    return img


# ----------------------------------------------------------------------------- entry point














# ----------------------------------------------------------------------------- wall corners









# ----------------------------------------------------------------------------- annotation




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
    difficult_px: float = 8.0,
    path_half_width_m: float = 0.25,
    path_length_m: float = 3.0,
) -> RenderedFrame:
    """Render the view of a robot at `pose` = (x, y, heading) and annotate what it sees.

    `annotate`: class names to put boxes around (None: every obstacle class, doors and wall
    corners); other obstacles are still drawn (distractors). `rng` only drives the sensor
    noise, so the same arguments give the same image. An object is annotated when at least
    `min_visible_fraction` of its in-image silhouette survives occlusion and its box is at
    least `min_box_px` wide and tall. Path flags use the rectangle `path_length_m` ahead of
    the robot's reference point, `2 * path_half_width_m` wide.
    """
    style = style if style is not None else SceneStyle()
    canvas = Canvas(camera, pose)
    light = _light(style)
    want = None if annotate is None else set(annotate)
    ids = assign_ids(walls, len(obstacles))

    _draw_background(canvas, pose, style)
    items = _painter_order(_make_items(canvas, pose, walls, obstacles), canvas.bearing_limit)
    in_view = [obstacles[it.index] for it in items if it.kind == "obstacle"]
    _draw_contact_shadows(canvas, in_view, style)

    drawn: list[Drawn | None] = []
    for item in items:
        if item.kind == "wall":
            w = item.index
            doors = _draw_wall(canvas, walls[w], style, light, ids.walls[w], ids.doors[w])
            if want is not None and DOOR_CLASS not in want:
                continue
            for ident, poly in doors:
                if poly is not None:
                    box = np.concatenate([poly.min(0), poly.max(0)])
                    k = ids.door_index[ident]
                    drawn.append(drawn_by_id(canvas, "door", k, DOOR_CLASS, box, [poly], ident))
        else:
            ob = obstacles[item.index]
            ident = ids.obstacles[item.index]
            result = _draw_obstacle(canvas, build_mesh(ob), style, light, ident)
            if result is not None and (want is None or ob.cls in want):
                box, shapes = result
                rec = drawn_by_id(canvas, "obstacle", item.index, ob.cls, box, shapes, ident)
                drawn.append(rec)
    if want is None or CORNER_CLASS in want:
        for k, corner in enumerate(wall_corners(tuple(walls))):
            drawn.append(corner_drawn(canvas, k, corner, ids))

    rows: list[Row] = []
    path_box = path_rect(path_half_width_m, path_length_m)
    for d in drawn:
        done = None if d is None else finish(canvas, d, min_visible_fraction, min_box_px)
        if d is None or done is None:
            continue
        box, visible, truncated = done
        blocked = False
        if d.kind == "obstacle":
            fp = footprint_in_robot_frame(obstacles[d.index], pose)
            dist = point_polygon_distance(fp)
            cx, cy = float(np.mean([p[0] for p in fp])), float(np.mean([p[1] for p in fp]))
            blocked = convex_overlap(fp, path_box)
        else:
            if d.kind == "door":
                wx, wy = door_centre(walls, d.index)
            else:
                wx, wy = wall_corners(tuple(walls))[d.index].point
            cx, cy = to_robot(wx, wy, pose)
            dist = math.hypot(cx, cy)
        bearing = math.atan2(cy, cx)
        rows.append(Row(box, d.label, dist, bearing, visible, truncated, blocked, d.kind,
                         d.index, d.ident))

    n = len(rows)
    return RenderedFrame(
        image=_post_process(canvas.image, style, rng),
        boxes=np.array([r.box for r in rows], np.float32).reshape(n, 4),
        labels=[r.label for r in rows],
        distances=np.array([r.distance for r in rows], np.float32),
        bearings=np.array([r.bearing for r in rows], np.float32),
        visible_fractions=np.array([r.visible for r in rows], np.float32),
        truncated=np.array([r.truncated for r in rows], bool),
        in_path=np.array([r.in_path for r in rows], bool),
        difficult=np.array([is_difficult(r, difficult_px) for r in rows], bool),
        source_kinds=[r.kind for r in rows],
        source_indices=np.array([r.index for r in rows], np.int64),
        instance_ids=np.array([r.ident for r in rows], np.int64),
        instance_mask=canvas.ids,
    )






