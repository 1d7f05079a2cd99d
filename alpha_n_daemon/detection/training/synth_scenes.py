"""Random indoor scenes for training: a layout (corridor, room or junction), obstacles placed
where the camera sees them, and a random look (floor, lighting, camera artefacts).

A layout is built in its own frame (robot near the origin looking along +x), checked for
free space there, then turned and moved by a random rigid transform, so world headings and
positions vary too. About half of the non-empty scenes put one obstacle in the robot's path
ahead; the others keep every obstacle out of it, so `RenderedFrame.path_blocked` is a clean
label.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import TypeVar

import numpy as np

from alpha_n_daemon.detection.camera_model import CameraModel, Pose2D
from alpha_n_daemon.detection.classes import OBSTACLE_CLASSES
from alpha_n_daemon.detection.training.synth_geometry import distance_to, in_path
from alpha_n_daemon.detection.training.synth_styles import (
    DEFAULT_STYLE,
    StyleFamily,
    apply_style_family,
)
from alpha_n_daemon.detection.training.synth_world import (
    BGR,
    RENDERABLE_CLASSES,
    Door,
    Obstacle,
    SceneStyle,
    Wall,
)

#: (min, max) of (length, width, height) per class, metres.
SIZE_RANGES: dict[str, tuple[tuple[float, float], tuple[float, float], tuple[float, float]]] = {
    "box": ((0.2, 0.7), (0.2, 0.6), (0.15, 0.6)),
    "chair": ((0.40, 0.58), (0.40, 0.58), (0.78, 1.0)),
    "bin": ((0.22, 0.45), (0.22, 0.45), (0.3, 0.7)),
    "person_legs": ((0.28, 0.65), (0.30, 0.42), (0.80, 0.95)),
    "cone": ((0.25, 0.40), (0.25, 0.40), (0.30, 0.75)),
    "bag": ((0.28, 0.6), (0.15, 0.35), (0.25, 0.55)),
    "table": ((0.6, 1.4), (0.5, 0.9), (0.70, 0.78)),
}

WALL_COLOURS: list[BGR] = [(205, 210, 212), (190, 215, 225), (215, 215, 215), (200, 200, 185),
                           (215, 205, 190), (185, 205, 190), (170, 190, 210), (225, 225, 220),
                           (150, 160, 165)]
BASEBOARDS: list[BGR | None] = [(95, 100, 105), (50, 70, 100), (230, 230, 230), (40, 40, 40),
                                (120, 120, 120), None]
DOOR_COLOURS: list[BGR] = [(70, 110, 160), (40, 70, 110), (160, 160, 160), (225, 225, 225),
                           (120, 80, 50), (60, 110, 60), (50, 50, 150), (90, 140, 190)]
FRAME_COLOURS: list[BGR] = [(225, 225, 225), (150, 150, 150), (50, 80, 120), (60, 60, 60)]
FLOORS: dict[str, list[tuple[BGR, BGR]]] = {
    "tiles": [((165, 170, 172), (120, 125, 128)), ((190, 200, 205), (150, 155, 160)),
              ((150, 175, 195), (110, 130, 150)), ((90, 110, 160), (70, 85, 120)),
              ((200, 200, 200), (90, 90, 90))],
    "wood": [((80, 120, 165), (50, 80, 120)), ((100, 145, 190), (70, 110, 150)),
             ((60, 85, 115), (40, 55, 80))],
    "carpet": [((110, 110, 110), (80, 80, 80)), ((120, 80, 60), (90, 60, 45)),
               ((70, 70, 120), (50, 50, 90)), ((90, 120, 100), (60, 90, 70))],
    "plain": [((140, 140, 135), (110, 110, 105)), ((150, 170, 180), (120, 135, 145)),
              ((110, 130, 120), (90, 105, 95))],
}


_T = TypeVar("_T")


def _choice(rng: np.random.Generator, seq: Sequence[_T]) -> _T:
    return seq[int(rng.integers(len(seq)))]


def _bgr(channels: Iterable[int]) -> BGR:
    """Three channel values as a BGR triple."""
    b, g, r = channels
    return (b, g, r)


def random_style(rng: np.random.Generator) -> SceneStyle:
    """A random floor, light and set of camera artefacts."""
    floor = _choice(rng, ["tiles", "tiles", "wood", "carpet", "plain"])
    c1, c2 = _choice(rng, FLOORS[floor])
    jit = rng.normal(0, 8, 3)
    c1 = _bgr(int(np.clip(c + j, 0, 255)) for c, j in zip(c1, jit))
    c2 = _bgr(int(np.clip(c + j, 0, 255)) for c, j in zip(c2, jit))
    scale = {"tiles": rng.uniform(0.25, 0.6), "wood": rng.uniform(0.1, 0.2),
             "carpet": rng.uniform(0.3, 0.6), "plain": rng.uniform(0.4, 1.0)}[floor]
    az = rng.uniform(0, 2 * math.pi)
    horiz = rng.uniform(0.1, 0.6)
    warm = rng.uniform(-0.08, 0.08)
    blur = 0.0 if rng.random() < 0.4 else float(rng.uniform(1.5, 7.0))
    angle = float(rng.normal(90, 15)) if rng.random() < 0.65 else float(rng.normal(0, 10))
    cb, cg, cr = np.array([1.0 - warm, 1.0, 1.0 + warm]) + rng.normal(0, 0.03, 3)
    cast = (float(cb), float(cg), float(cr))
    return SceneStyle(
        floor=floor,
        floor_colour=c1,
        floor_colour2=c2,
        floor_scale_m=float(scale),
        texture_seed=int(rng.integers(2**31)),
        ceiling_colour=_choice(rng, [(215, 215, 210), (235, 235, 235), (190, 195, 200)]),
        far_colour=_bgr(int(x) for x in rng.integers(25, 90, 3)),
        light_dir=(horiz * math.cos(az), horiz * math.sin(az), 1.0),
        ambient=float(rng.uniform(0.4, 0.7)),
        fog_distance_m=float(rng.uniform(8, 25)),
        contact_shadow=float(rng.uniform(0.15, 0.6)),
        gain=float(np.clip(rng.normal(1.0, 0.18), 0.55, 1.45)),
        gradient=float(rng.uniform(-0.35, 0.35)),
        gradient_angle_rad=float(rng.uniform(0, 2 * math.pi)),
        vignetting=float(rng.uniform(0.0, 0.45)),
        colour_cast=cast,
        motion_blur_px=blur,
        motion_blur_angle_deg=angle,
        noise_sigma=float(rng.uniform(0, 8)),
        jpeg_quality=None if rng.random() < 0.4 else int(rng.integers(35, 92)),
    )


# ----------------------------------------------------------------------------- layouts


@dataclass
class _Layout:
    walls: list[Wall]
    free: list[tuple[float, float, float, float]]  # axis-aligned free rectangles x0, y0, x1, y1
    pose: Pose2D


def _doors(
    rng: np.random.Generator, length: float, wall_h: float, max_doors: int
) -> tuple[Door, ...]:
    """Up to `max_doors` non-overlapping doors along a wall of `length`."""
    doors = []
    pos = 0.3
    for _ in range(max_doors):
        width = float(rng.uniform(0.75, 1.0))
        gap = float(rng.uniform(0.3, 3.5))
        offset = pos + gap
        if offset + width + 0.3 > length:
            break
        frame = float(rng.uniform(0.03, 0.09))
        doors.append(Door(
            offset_m=offset,
            width_m=width,
            height_m=min(float(rng.uniform(1.95, 2.15)), wall_h - frame - 0.05),
            colour=_choice(rng, DOOR_COLOURS),
            frame_colour=_choice(rng, FRAME_COLOURS),
            frame_width_m=frame,
        ))
        pos = offset + width + frame
    return tuple(doors)


def _wall_factory(rng: np.random.Generator) -> Callable[..., Wall]:
    colour = _choice(rng, WALL_COLOURS)
    base = _choice(rng, BASEBOARDS)
    height = float(rng.uniform(2.3, 3.0))

    def make(x1: float, y1: float, x2: float, y2: float, max_doors: int = 0) -> Wall:
        length = math.hypot(x2 - x1, y2 - y1)
        doors = _doors(rng, length, height, max_doors) if max_doors else ()
        return Wall(x1, y1, x2, y2, height_m=height, colour=colour, baseboard_colour=base,
                    baseboard_height_m=float(rng.uniform(0.05, 0.12)), doors=doors)

    return make


def _corridor(rng: np.random.Generator) -> _Layout:
    wall = _wall_factory(rng)
    w = float(rng.uniform(1.2, 2.6))
    length = float(rng.uniform(6, 18))
    x0 = -1.0
    hw = w / 2
    walls: list[Wall] = []
    free = [(x0, -hw, length, hw)]
    for side in (1, -1):
        y = side * hw
        if rng.random() < 0.35:  # an alcove / side room opening
            a = float(rng.uniform(1.5, max(1.6, length - 3)))
            b = a + float(rng.uniform(1.0, 2.0))
            depth = float(rng.uniform(1.5, 3.0))
            walls += [wall(x0, y, a, y, 2), wall(a, y, a, y + side * depth),
                      wall(a, y + side * depth, b, y + side * depth, 1),
                      wall(b, y + side * depth, b, y), wall(b, y, length, y, 2)]
            free.append((a, min(y, y + side * depth), b, max(y, y + side * depth)))
        else:
            walls.append(wall(x0, y, length, y, 3))
    walls.append(wall(x0, -hw, x0, hw))
    if rng.random() < 0.65:
        walls.append(wall(length, -hw, length, hw, 1 if w > 1.3 else 0))
    x, y = float(rng.uniform(-0.5, 1.5)), float(rng.uniform(-0.35, 0.35) * w)
    pose = Pose2D(x, y, float(rng.normal(0, 0.2)))
    return _Layout(walls, free, pose)


def _room(rng: np.random.Generator) -> _Layout:
    wall = _wall_factory(rng)
    d = float(rng.uniform(3.0, 8.0))
    w = float(rng.uniform(3.0, 8.0))
    hw = w / 2
    walls = [
        wall(0, -hw, d, -hw, 2),
        wall(d, -hw, d, hw, 2),
        wall(d, hw, 0, hw, 2),
        wall(0, hw, 0, -hw, 1),
    ]
    x = float(rng.uniform(0.4, max(0.5, 0.45 * d)))
    y = float(rng.uniform(-hw + 0.5, hw - 0.5))
    # Look into the room, towards a point on its far half.
    tx, ty = float(rng.uniform(0.6 * d, d)), float(rng.uniform(-hw, hw))
    heading = math.atan2(ty - y, tx - x) + float(rng.normal(0, 0.15))
    return _Layout(walls, [(0, -hw, d, hw)], Pose2D(x, y, heading))


def _junction(rng: np.random.Generator) -> _Layout:
    wall = _wall_factory(rng)
    w = float(rng.uniform(1.3, 2.4))
    w2 = float(rng.uniform(1.3, 2.6))
    length = float(rng.uniform(3.5, 9.0))
    span = float(rng.uniform(3.0, 8.0))
    hw, x0 = w / 2, -1.0
    walls = [
        wall(x0, hw, length, hw, 2), wall(x0, -hw, length, -hw, 2), wall(x0, -hw, x0, hw),
        wall(length, hw, length, span), wall(length, -hw, length, -span),
        wall(length + w2, -span, length + w2, span, 3),
        wall(length, span, length + w2, span), wall(length, -span, length + w2, -span),
    ]
    free = [(x0, -hw, length, hw), (length, -span, length + w2, span)]
    pose = Pose2D(
        float(rng.uniform(-0.5, 1.5)), float(rng.uniform(-0.3, 0.3) * w), float(rng.normal(0, 0.2))
    )
    return _Layout(walls, free, pose)


# ----------------------------------------------------------------------------- obstacles


def _random_size(rng: np.random.Generator, cls: str) -> tuple[float, float, float]:
    (l0, l1), (w0, w1), (h0, h1) = SIZE_RANGES[cls]
    length, width = float(rng.uniform(l0, l1)), float(rng.uniform(w0, w1))
    if cls in ("bin", "cone"):
        width = length  # round things
    return (length, width, float(rng.uniform(h0, h1)))


def _inside(
    free: list[tuple[float, float, float, float]], pts: list[tuple[float, float]], margin: float
) -> bool:
    """Every point lies in some free rectangle, `margin` away from its edges."""
    m = margin
    return all(
        any(x0 + m <= x <= x1 - m and y0 + m <= y <= y1 - m for x0, y0, x1, y1 in free)
        for x, y in pts
    )


class _Placer:
    """Rejection sampler for obstacles in the layout frame."""

    def __init__(
        self, layout: _Layout, camera: CameraModel, half_width: float, path_len: float
    ) -> None:
        self.layout = layout
        self.camera = camera
        self.half_width = half_width
        self.path_len = path_len
        self.placed: list[Obstacle] = []

    def try_place(self, rng: np.random.Generator, cls: str, forward: float, lateral: float,
                  want_in_path: bool) -> Obstacle | None:
        p = self.layout.pose
        c, s = math.cos(p.heading), math.sin(p.heading)
        x, y = p.x + c * forward - s * lateral, p.y + s * forward + c * lateral
        o = Obstacle(cls, x, y, yaw=float(rng.uniform(0, 2 * math.pi)), size=_random_size(rng, cls),
                     variant=int(rng.integers(2**31)))
        if not _inside(self.layout.free, o.footprint(), 0.04):
            return None
        if distance_to(o, p) < 0.25:
            return None
        if in_path(o, p, self.half_width, self.path_len) != want_in_path:
            return None
        r = 0.5 * math.hypot(*o.dims[:2])
        for q in self.placed:
            if math.hypot(q.x - o.x, q.y - o.y) < r + 0.5 * math.hypot(*q.dims[:2]) + 0.05:
                return None
        self.placed.append(o)
        return o


def random_scene(
    rng: np.random.Generator,
    classes: Sequence[str] = OBSTACLE_CLASSES,
    *,
    camera: CameraModel | None = None,
    p_empty: float = 0.12,
    p_in_path: float = 0.5,
    max_obstacles: int = 5,
    path_half_width_m: float = 0.25,
    path_length_m: float = 3.0,
    style: StyleFamily = DEFAULT_STYLE,
) -> tuple[Pose2D, list[Wall], list[Obstacle], SceneStyle]:
    """One random scene: (pose, walls, obstacles, style), all in world coordinates.

    `classes`: obstacle classes to place ("door" and "wall_corner" may be listed too; they
    are always part of the walls). With probability `p_empty` there are no obstacles;
    overall about `p_in_path` of the scenes have an obstacle in the path rectangle ahead
    (the same rectangle `render_view` uses for `in_path`), all other obstacles being kept
    out of it. `camera` (default: the Pi camera) decides which bearings are in view.
    `style`: the look's family (synth_styles); the layout does not depend on it.
    """
    obstacle_classes = [c for c in classes if c in OBSTACLE_CLASSES]
    unknown = [c for c in classes if c not in RENDERABLE_CLASSES]
    if unknown:
        raise ValueError(
            f"random_scene: unknown classes {unknown}; known: {', '.join(RENDERABLE_CLASSES)}"
        )
    if not 0 <= p_empty <= 1 or not 0 <= p_in_path <= 1 - p_empty + 1e-12:
        raise ValueError(
            f"random_scene: need 0 <= p_in_path ({p_in_path}) <= 1 - p_empty ({p_empty})"
        )
    camera = camera if camera is not None else CameraModel.default()
    kind = rng.random()
    layout = _corridor(rng) if kind < 0.45 else _room(rng) if kind < 0.85 else _junction(rng)
    look = random_style(rng)
    placer = _Placer(layout, camera, path_half_width_m, path_length_m)
    half_fov = math.atan(camera.cx / camera.fx)
    if obstacle_classes and rng.random() >= p_empty:
        blocked = rng.random() < p_in_path / max(1e-9, 1 - p_empty)
        # A blocked scene has the blocker plus 0..max-1 others; a clear one 1..max.
        lo = 0 if blocked else 1
        n_other = int(rng.integers(lo, max_obstacles + lo))
        if blocked:
            for _ in range(30):
                fwd = 0.45 + 2.5 * float(rng.random()) ** 1.3
                lateral = float(rng.uniform(-0.15, 0.15))
                if placer.try_place(rng, _choice(rng, obstacle_classes), fwd, lateral, True):
                    break
        for _ in range(n_other):
            for _ in range(30):
                placed = placer.placed
                if placed and rng.random() < 0.3:  # hide it partly behind an earlier one
                    ref = _choice(rng, placed)
                    p = layout.pose
                    dx, dy = ref.x - p.x, ref.y - p.y
                    rng_, brg = math.hypot(dx, dy), math.atan2(dy, dx) - p.heading
                    brg += float(rng.normal(0, 0.08))
                    rng_ += float(rng.uniform(0.5, 2.0))
                else:
                    rng_ = float(rng.uniform(0.4, 5.5))
                    brg = float(rng.uniform(-half_fov - 0.12, half_fov + 0.12))
                cls = _choice(rng, obstacle_classes)
                if placer.try_place(rng, cls, rng_ * math.cos(brg), rng_ * math.sin(brg), False):
                    break
    pose, walls, obstacles, look = _transform(rng, layout, placer.placed, look)
    # After everything the textured look draws, so that stream stays as it was.
    walls, obstacles, look = apply_style_family(style, rng, walls, obstacles, look)
    return pose, walls, obstacles, look


def _transform(
    rng: np.random.Generator, layout: _Layout, obstacles: list[Obstacle], style: SceneStyle
) -> tuple[Pose2D, list[Wall], list[Obstacle], SceneStyle]:
    """Move the whole scene by a random rotation and translation."""
    phi = float(rng.uniform(-math.pi, math.pi))
    tx, ty = (float(v) for v in rng.uniform(-20, 20, 2))
    c, s = math.cos(phi), math.sin(phi)

    def move(x: float, y: float) -> tuple[float, float]:
        return c * x - s * y + tx, s * x + c * y + ty

    walls = []
    for w in layout.walls:
        (x1, y1), (x2, y2) = move(w.x1, w.y1), move(w.x2, w.y2)
        walls.append(Wall(
            x1, y1, x2, y2, w.height_m, w.colour, w.baseboard_colour, w.baseboard_height_m, w.doors
        ))
    obs = []
    for o in obstacles:
        x, y = move(o.x, o.y)
        obs.append(Obstacle(o.cls, x, y, o.yaw + phi, o.size, o.colour, o.variant, o.paint))
    px, py = move(layout.pose.x, layout.pose.y)
    heading = math.remainder(layout.pose.heading + phi, 2 * math.pi)
    return Pose2D(px, py, heading), walls, obs, style
