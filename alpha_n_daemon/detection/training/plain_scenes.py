"""A second, independent scene drawer: plain corridors for an honest held-out style family.

The main generator (synth_render and friends) is what the detector was trained on, so its
own held-out set shares every habit of that code: its textures, its shading, its edges.
This module draws corridor scenes along a separate, much simpler path, as an outside test
rig would: a flat floor, two walls, an end wall and a ceiling, and one plain primitive
(a box, a cylinder or a pair of legs) or nothing, each surface one flat-shaded colour,
filled as anti-aliased OpenCV polygons in painter's order (far to near). Nothing here calls
the main renderer, its meshes, textures or annotation code.

What it does share is what the labels must mean: the camera (`CameraModel`, i.e. the
`[camera]` height, pitch and field of view, projects every vertex), the box convention
(continuous pixels, x1 y1 x2 y2, exact geometric extent clipped to the image) and the
path rule of `render_view` (an obstacle blocks the path when its floor footprint overlaps
the rectangle `path_length_m` ahead, `2 * path_half_width_m` wide: `synth_geometry`'s
`convex_overlap` and `path_rect`). So `path_blocked` here is the same question the
evaluation asks of the generator's scenes.

Scenes (`random_plain_scene`): the obstacle stands 0.7-1.4 m ahead (centre) in the path,
or 0.5-1.3 m to one side of the centre line, 0.7-2.6 m ahead with its centre in view and
its footprint clear of the path rectangle, or there is none. Coordinates are the robot
frame: x forward, y left, z up, metres, origin on the floor under the reference point.
"""

from __future__ import annotations

import colorsys
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Literal, get_args

import cv2
import numpy as np

from alpha_n_daemon.detection.camera_model import CameraModel
from alpha_n_daemon.detection.classes import OBSTACLE_CLASSES
from alpha_n_daemon.detection.training.datasets import Sample
from alpha_n_daemon.detection.training.synth_geometry import (
    convex_overlap,
    path_rect,
    point_polygon_distance,
)
from alpha_n_daemon.detection.training.synth_world import BGR

PlainKind = Literal["box", "cylinder", "legs"]
PLAIN_KINDS: tuple[PlainKind, ...] = get_args(PlainKind)
#: The detector class each primitive stands for (a plain cylinder is a bin's shape).
KIND_LABELS: dict[PlainKind, str] = {"box": "box", "cylinder": "bin", "legs": "person_legs"}
#: Name of this drawer's family in evaluation reports.
PLAIN_STYLE = "plain"

_NEAR_M = 0.01  # near clipping plane (camera Z)
_SHIFT = 4  # fixed-point bits of cv2 polygon vertices
_CYLINDER_SIDES = 20
_LEG_SIDES = 12


# ----------------------------------------------------------------------------- scene


@dataclass(frozen=True)
class PlainObstacle:
    """A primitive standing on the floor, centred at (forward_m, lateral_m), turned by
    `yaw` (rad, CCW). Box: `length_m` along yaw, `width_m` across. Cylinder: `length_m` is
    the diameter (`width_m` ignored). Legs: two upright cylinders `length_m` thick whose
    axes are `width_m` apart across the yaw direction."""

    kind: PlainKind
    forward_m: float
    lateral_m: float
    length_m: float
    width_m: float
    height_m: float
    yaw: float = 0.0
    colour: BGR = (128, 128, 128)

    def __post_init__(self) -> None:
        if self.kind not in PLAIN_KINDS:
            raise ValueError(f"PlainObstacle: unknown kind {self.kind!r}")
        if min(self.length_m, self.width_m, self.height_m) <= 0:
            raise ValueError(f"PlainObstacle: sizes must be > 0, got {self}")

    @property
    def label(self) -> str:
        return KIND_LABELS[self.kind]

    def bases(self) -> list[np.ndarray]:
        """Floor polygons (K, 2), counter-clockwise, of its upright convex prisms."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        if self.kind == "box":
            hl, hw = self.length_m / 2, self.width_m / 2
            local = np.array([[hl, -hw], [hl, hw], [-hl, hw], [-hl, -hw]])
            centres, radius, sides = [np.zeros(2)], 0.0, 0
        elif self.kind == "cylinder":
            centres, radius, sides = [np.zeros(2)], self.length_m / 2, _CYLINDER_SIDES
        else:
            half = self.width_m / 2
            centres = [np.array([0.0, half]), np.array([0.0, -half])]
            radius, sides = self.length_m / 2, _LEG_SIDES
        rot = np.array([[c, -s], [s, c]])
        centre = np.array([self.forward_m, self.lateral_m])
        if sides == 0:
            return [local @ rot.T + centre]
        a = np.arange(sides) * (2 * math.pi / sides)
        ring = radius * np.column_stack([np.cos(a), np.sin(a)])
        return [(ring + k) @ rot.T + centre for k in centres]

    def footprint(self) -> list[tuple[float, float]]:
        """The convex floor area it occupies (the hull of its prisms' bases): what the path
        rule tests, as the main generator tests a pair of legs' bounding rectangle."""
        pts = np.concatenate(self.bases()).astype(np.float32)
        hull = cv2.convexHull(pts).reshape(-1, 2)
        return [(float(x), float(y)) for x, y in hull]


@dataclass(frozen=True)
class PlainScene:
    """A straight corridor ahead of the robot and what stands in it."""

    left_m: float  # distance of the left wall from the centre line (y = +left_m)
    right_m: float  # of the right wall (y = -right_m)
    length_m: float  # the end wall stands this far ahead
    wall_height_m: float
    floor_colour: BGR
    wall_colour: BGR
    ceiling_colour: BGR
    end_colour: BGR
    light_dir: tuple[float, float, float]  # towards the light, robot frame
    ambient: float
    obstacles: tuple[PlainObstacle, ...] = ()


@dataclass(frozen=True, eq=False)
class PlainFrame:
    """A drawn scene and its ground truth, one row per annotated obstacle (rows in the
    order of `PlainScene.obstacles`, hidden or out-of-view ones left out)."""

    image: np.ndarray
    boxes: np.ndarray  # float32 (N, 4)
    labels: list[str]
    distances: np.ndarray  # to the nearest footprint point, m
    in_path: np.ndarray  # bool
    truncated: np.ndarray  # bool: cut by the image border
    difficult: np.ndarray  # bool: under 8 px on a side or mostly hidden

    @property
    def path_blocked(self) -> bool:
        """Some annotated obstacle stands in the path rectangle (as `RenderedFrame`)."""
        return bool(self.in_path.any())

    def __len__(self) -> int:
        return len(self.labels)


# ----------------------------------------------------------------------------- drawing


class _Painter:
    """Projects robot-frame polygons through the camera and fills them."""

    def __init__(self, camera: CameraModel) -> None:
        self.cam = camera
        self.image = np.zeros((camera.height, camera.width, 3), np.uint8)
        self.ids = np.zeros((camera.height, camera.width), np.uint8)
        self.lens = camera.centre_robot

    def project(self, pts_robot: np.ndarray) -> np.ndarray | None:
        """Pixel polygon of a planar convex robot-frame polygon, clipped at the near
        plane; None when nothing is in front of the lens."""
        pc = self.cam.robot_to_camera(pts_robot)
        kept: list[np.ndarray] = []
        for i in range(len(pc)):
            p, q = pc[i], pc[(i + 1) % len(pc)]
            if p[2] >= _NEAR_M:
                kept.append(p)
            if (p[2] >= _NEAR_M) != (q[2] >= _NEAR_M):
                kept.append(p + (q - p) * ((_NEAR_M - p[2]) / (q[2] - p[2])))
        if len(kept) < 3:
            return None
        k = np.array(kept)
        c = self.cam
        return np.column_stack([c.fx * k[:, 0] / k[:, 2] + c.cx, c.fy * k[:, 1] / k[:, 2] + c.cy])

    def fill(self, uv: np.ndarray, colour: BGR, ident: int = 0) -> None:
        # cv2 puts integer coordinates on pixel centres, which are at i + 0.5 here.
        pts = [np.round((uv - 0.5) * (1 << _SHIFT)).astype(np.int32)]
        cv2.fillPoly(self.image, pts, colour, cv2.LINE_AA, _SHIFT)
        cv2.fillPoly(self.ids, pts, ident, cv2.LINE_8, _SHIFT)


def _shade(colour: BGR, normal: np.ndarray, light: np.ndarray, ambient: float) -> BGR:
    k = ambient + (1.0 - ambient) * max(0.0, float(normal @ light))
    b, g, r = (int(min(255, round(v * k))) for v in colour)
    return (b, g, r)


def _draw_room(p: _Painter, scene: PlainScene, light: np.ndarray) -> None:
    x0, x1 = -1.0, scene.length_m
    yl, yr, h = scene.left_m, -scene.right_m, scene.wall_height_m
    # (corners, colour, normal for the shading). The ceiling is lit by the room, not the
    # lamp: it is shaded as if it faced up.
    quads: list[tuple[list[tuple[float, float, float]], BGR, tuple[float, float, float]]] = [
        ([(x0, yr, h), (x1, yr, h), (x1, yl, h), (x0, yl, h)], scene.ceiling_colour, (0, 0, 1)),
        ([(x0, yr, 0), (x1, yr, 0), (x1, yl, 0), (x0, yl, 0)], scene.floor_colour, (0, 0, 1)),
        ([(x0, yl, 0), (x1, yl, 0), (x1, yl, h), (x0, yl, h)], scene.wall_colour, (0, -1, 0)),
        ([(x0, yr, 0), (x1, yr, 0), (x1, yr, h), (x0, yr, h)], scene.wall_colour, (0, 1, 0)),
        ([(x1, yr, 0), (x1, yl, 0), (x1, yl, h), (x1, yr, h)], scene.end_colour, (-1, 0, 0)),
    ]
    for corners, colour, normal in quads:
        uv = p.project(np.array(corners, np.float64))
        if uv is not None:
            p.fill(uv, _shade(colour, np.array(normal, np.float64), light, scene.ambient))


def _prism_faces(base: np.ndarray, height: float) -> list[tuple[np.ndarray, np.ndarray]]:
    """(corners (K, 3), outward normal) of each side face and the top of an upright prism
    over a counter-clockwise base polygon (the bottom is never seen from above the floor)."""
    faces = []
    n = len(base)
    for i in range(n):
        a, b = base[i], base[(i + 1) % n]
        d = b - a
        normal = np.array([d[1], -d[0], 0.0]) / max(1e-12, math.hypot(d[0], d[1]))
        faces.append((np.array([[a[0], a[1], 0.0], [b[0], b[1], 0.0],
                                [b[0], b[1], height], [a[0], a[1], height]]), normal))
    top = np.column_stack([base, np.full(n, height)])
    faces.append((top, np.array([0.0, 0.0, 1.0])))
    return faces


def _draw_obstacle(p: _Painter, ob: PlainObstacle, light: np.ndarray, ambient: float,
                   ident: int) -> list[np.ndarray]:
    """Draw its prisms far to near, camera-facing faces only (convex prisms need no other
    ordering); returns the pixel points of each prism, for its box."""
    prisms = sorted(ob.bases(), key=lambda b: -float(np.hypot(*(b.mean(0) - p.lens[:2]))))
    shapes = []
    for base in prisms:
        pts = []
        for corners, normal in _prism_faces(base, ob.height_m):
            uv = p.project(corners)
            if uv is None:
                continue
            pts.append(uv)
            if float(normal @ (p.lens - corners.mean(0))) > 0:
                p.fill(uv, _shade(ob.colour, normal, light, ambient), ident)
        if pts:
            shapes.append(np.concatenate(pts))
    return shapes


def _box_in_image(shapes: list[np.ndarray], width: int, height: int
                  ) -> tuple[np.ndarray, bool] | None:
    """Extent of the union of the shapes' convex hulls inside the image, and whether the
    border cut it; None when nothing of it is in the image."""
    frame = np.array([[0, 0], [width, 0], [width, height], [0, height]], np.float32)
    lo, hi = np.array([np.inf, np.inf]), np.array([-np.inf, -np.inf])
    cut = False
    for pts in shapes:
        hull = cv2.convexHull(pts.astype(np.float32))
        area, inside = cv2.intersectConvexConvex(hull, frame)
        if pts.min(0)[0] < 0 or pts.min(0)[1] < 0 or pts.max(0)[0] > width or \
                pts.max(0)[1] > height:
            cut = True
        if area <= 0 or inside is None:
            continue
        q = inside.reshape(-1, 2)
        lo, hi = np.minimum(lo, q.min(0)), np.maximum(hi, q.max(0))
    if not np.isfinite(lo).all():
        return None
    box = np.clip(np.concatenate([lo, hi]), 0.0, [width, height, width, height])
    return box, cut


def draw_plain_scene(
    scene: PlainScene,
    camera: CameraModel | None = None,
    *,
    path_half_width_m: float = 0.25,
    path_length_m: float = 3.0,
    min_visible_fraction: float = 0.3,
    min_box_px: float = 3.0,
    difficult_px: float = 8.0,
) -> PlainFrame:
    """Draw `scene` as the camera (default: the Pi camera) sees it and annotate it. The
    path flags use the rectangle `path_length_m` ahead, `2 * path_half_width_m` wide."""
    cam = camera if camera is not None else CameraModel.default()
    if len(scene.obstacles) > 254:
        raise ValueError("draw_plain_scene: at most 254 obstacles")
    p = _Painter(cam)
    p.image[:] = scene.end_colour
    light = np.asarray(scene.light_dir, np.float64)
    light = light / max(1e-12, float(np.linalg.norm(light)))
    _draw_room(p, scene, light)
    order = sorted(range(len(scene.obstacles)), key=lambda k: -math.hypot(
        scene.obstacles[k].forward_m - float(p.lens[0]), scene.obstacles[k].lateral_m))
    drawn: dict[int, tuple[list[np.ndarray], int]] = {}
    for k in order:
        shapes = _draw_obstacle(p, scene.obstacles[k], light, scene.ambient, k + 1)
        drawn[k] = (shapes, int(np.count_nonzero(p.ids == k + 1)))
    rect = path_rect(path_half_width_m, path_length_m)
    rows = []
    for k, ob in enumerate(scene.obstacles):
        shapes, silhouette = drawn[k]
        got = _box_in_image(shapes, cam.width, cam.height)
        if got is None or silhouette == 0:
            continue
        box, cut = got
        visible = np.count_nonzero(p.ids == k + 1) / silhouette
        if visible < min_visible_fraction or min(box[2] - box[0], box[3] - box[1]) < min_box_px:
            continue
        fp = ob.footprint()
        difficult = min(box[2] - box[0], box[3] - box[1]) < difficult_px or visible < 0.5
        rows.append((box, ob.label, point_polygon_distance(fp), convex_overlap(fp, rect),
                     cut, difficult))
    n = len(rows)
    return PlainFrame(
        image=p.image,
        boxes=np.array([r[0] for r in rows], np.float32).reshape(n, 4),
        labels=[r[1] for r in rows],
        distances=np.array([r[2] for r in rows], np.float32),
        in_path=np.array([r[3] for r in rows], bool),
        truncated=np.array([r[4] for r in rows], bool),
        difficult=np.array([r[5] for r in rows], bool),
    )


# ----------------------------------------------------------------------------- random scenes


def _plain_colour(rng: np.random.Generator, value: tuple[float, float],
                  saturation: tuple[float, float]) -> BGR:
    r, g, b = colorsys.hsv_to_rgb(float(rng.random()), float(rng.uniform(*saturation)),
                                  float(rng.uniform(*value)))
    return (int(round(255 * b)), int(round(255 * g)), int(round(255 * r)))


def _random_obstacle(rng: np.random.Generator, kind: PlainKind, forward: float,
                     lateral: float) -> PlainObstacle:
    colour = _plain_colour(rng, (0.25, 0.9), (0.1, 0.85))
    yaw = float(rng.uniform(0, math.pi))
    if kind == "box":
        size = (float(rng.uniform(0.25, 0.7)), float(rng.uniform(0.25, 0.6)),
                float(rng.uniform(0.2, 0.7)))
    elif kind == "cylinder":
        d = float(rng.uniform(0.2, 0.5))
        size = (d, d, float(rng.uniform(0.3, 0.9)))
    else:
        size = (float(rng.uniform(0.09, 0.14)), float(rng.uniform(0.16, 0.3)),
                float(rng.uniform(0.75, 0.95)))
    return PlainObstacle(kind, forward, lateral, *size, yaw=yaw, colour=colour)


def _reach(ob: PlainObstacle) -> float:
    """Largest lateral half extent of its footprint around its centre."""
    return max(abs(y - ob.lateral_m) for _, y in ob.footprint())


def random_plain_scene(
    rng: np.random.Generator,
    camera: CameraModel | None = None,
    *,
    kinds: Sequence[PlainKind] = PLAIN_KINDS,
    p_ahead: float = 0.4,
    p_beside: float = 0.4,
    path_half_width_m: float = 0.25,
    path_length_m: float = 3.0,
) -> PlainScene:
    """A corridor with one primitive of `kinds` in the path (probability `p_ahead`),
    beside it (`p_beside`) or none (the rest)."""
    if not kinds or any(k not in PLAIN_KINDS for k in kinds):
        raise ValueError(f"random_plain_scene: kinds must be some of {PLAIN_KINDS}, got {kinds}")
    if not (0 <= p_ahead and 0 <= p_beside and p_ahead + p_beside <= 1):
        raise ValueError("random_plain_scene: need p_ahead, p_beside >= 0 and a sum <= 1")
    cam = camera if camera is not None else CameraModel.default()
    rect = path_rect(path_half_width_m, path_length_m)
    half_fov = math.atan(cam.cx / cam.fx)
    case = float(rng.random())
    kind = kinds[int(rng.integers(len(kinds)))]
    obstacles: list[PlainObstacle] = []
    if case < p_ahead:
        ob = _random_obstacle(rng, kind, float(rng.uniform(0.7, 1.4)),
                              float(rng.uniform(-0.1, 0.1)))
        obstacles.append(ob)
    elif case < p_ahead + p_beside:
        for _ in range(100):
            side = 1.0 if rng.random() < 0.5 else -1.0
            lateral, forward = side * float(rng.uniform(0.5, 1.3)), float(rng.uniform(0.7, 2.6))
            ob = _random_obstacle(rng, kind, forward, lateral)
            in_view = abs(math.atan2(lateral, forward - float(cam.centre_robot[0]))) < half_fov
            if in_view and not convex_overlap(ob.footprint(), rect):
                obstacles.append(ob)
                break
    left, right = float(rng.uniform(0.7, 1.6)), float(rng.uniform(0.7, 1.6))
    for ob in obstacles:  # keep the walls clear of the obstacle
        need = abs(ob.lateral_m) + _reach(ob) + 0.1
        if ob.lateral_m >= 0:
            left = max(left, need)
        else:
            right = max(right, need)
    wall = _plain_colour(rng, (0.5, 0.95), (0.0, 0.5))
    end = wall if rng.random() < 0.5 else _plain_colour(rng, (0.1, 0.5), (0.0, 0.6))
    az, elevation = float(rng.uniform(0, 2 * math.pi)), float(rng.uniform(0.7, 1.4))
    return PlainScene(
        left_m=left, right_m=right, length_m=float(rng.uniform(5.0, 20.0)),
        wall_height_m=float(rng.uniform(2.2, 3.0)),
        floor_colour=_plain_colour(rng, (0.25, 0.8), (0.0, 0.6)),
        wall_colour=wall,
        ceiling_colour=_plain_colour(rng, (0.7, 1.0), (0.0, 0.2)),
        end_colour=end,
        light_dir=(math.cos(elevation) * math.cos(az), math.cos(elevation) * math.sin(az),
                   math.sin(elevation)),
        ambient=float(rng.uniform(0.45, 0.75)),
        obstacles=tuple(obstacles),
    )


# ----------------------------------------------------------------------------- dataset


class PlainSceneDataset:
    """`n` random plain scenes, drawn on demand; sample i is a pure function of (seed, i)
    and the arguments. Only primitives whose class is in `classes` are placed (a
    cylinder is a "bin", a pair of legs "person_legs"). Samples carry the same `meta` as
    `SyntheticDataset`'s (`path_blocked`, `truncated`) and `style` = "plain"."""

    def __init__(
        self,
        n: int,
        seed: int = 0,
        classes: Sequence[str] = OBSTACLE_CLASSES,
        image_size: tuple[int, int] = (320, 240),
        camera: CameraModel | None = None,
        *,
        p_ahead: float = 0.4,
        p_beside: float = 0.4,
        path_half_width_m: float = 0.25,
        path_length_m: float = 3.0,
    ) -> None:
        if n < 0:
            raise ValueError(f"PlainSceneDataset: n must be >= 0, got {n}")
        self.kinds = tuple(k for k in PLAIN_KINDS if KIND_LABELS[k] in classes)
        if not self.kinds:
            raise ValueError(
                f"PlainSceneDataset: none of the classes {list(classes)} can be drawn; it "
                f"draws {', '.join(sorted(set(KIND_LABELS.values())))}"
            )
        self.n = n
        self.seed = int(seed)
        base = camera if camera is not None else CameraModel.default()
        w, h = image_size
        self.camera = base if (base.width, base.height) == (w, h) else base.with_image_size(w, h)
        self.p_ahead, self.p_beside = p_ahead, p_beside
        self.path_half_width_m, self.path_length_m = path_half_width_m, path_length_m

    def __len__(self) -> int:
        return self.n

    def scene(self, i: int) -> PlainScene:
        if not 0 <= i < self.n:
            raise IndexError(f"PlainSceneDataset index {i} out of range 0..{self.n - 1}")
        # A stream of its own, so a seed shared with the main generator draws other scenes.
        rng = np.random.default_rng([self.seed, i, 0x91A1])
        return random_plain_scene(
            rng, self.camera, kinds=self.kinds, p_ahead=self.p_ahead, p_beside=self.p_beside,
            path_half_width_m=self.path_half_width_m, path_length_m=self.path_length_m,
        )

    def frame(self, i: int) -> PlainFrame:
        return draw_plain_scene(self.scene(i), self.camera,
                                path_half_width_m=self.path_half_width_m,
                                path_length_m=self.path_length_m)

    def __getitem__(self, i: int) -> Sample:
        f = self.frame(i)
        h, w = f.image.shape[:2]
        return Sample(
            boxes=f.boxes, labels=f.labels, difficult=f.difficult, image=f.image,
            width=w, height=h, image_id=f"plain-{self.seed}-{i:06d}", distances=f.distances,
            meta={"path_blocked": f.path_blocked, "truncated": f.truncated,
                  "style": PLAIN_STYLE},
        )

    def __iter__(self) -> Iterator[Sample]:
        for i in range(self.n):
            yield self[i]
