"""A simulated camera that renders what the robot would see in the simulated world.

The same renderer as the detector's training data (`render_view` of
`detection.training.synth_render`) draws the corridors of the floor map and the world's
obstacles from the robot's true pose, through the configured camera model, so the real
detector can run in a simulated mission.

The building: every corridor is a strip `width_m` wide centred on its grid line, running
half a width past each end node so that corridors meeting at a node overlap there; the walls
are the outline of the union of those strips. Junctions therefore open into every corridor
that leaves them, a dead end is closed by a wall, and corridors of different widths meet
with a step. Obstacles (discs in the simulated world) are drawn as their class's model,
axis-aligned, with a footprint `2 r x 2 r` (the disc fits inside, so what the camera shows
covers what the robot would collide with) and the class's usual height.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from itertools import pairwise

import numpy as np

from alpha_n_daemon.detection.camera_model import CameraConfig, CameraModel
from alpha_n_daemon.detection.classes import OBSTACLE_CLASSES

# The renderer and its scene description: the only training-side modules the simulator uses,
# imported straight from their modules (not through `synth`, which brings in the dataset
# readers and the random scene generator). The daemon imports this module only where it
# builds the rendered camera (`[camera] sim_detector = "model"`, runtime/devices.py), so the
# robot backend, and the simulator with its ground-truth detector, never load the renderer.
from alpha_n_daemon.detection.training.synth_render import RenderedFrame, render_view
from alpha_n_daemon.detection.training.synth_world import DEFAULT_SIZES, Obstacle, SceneStyle, Wall
from alpha_n_daemon.drivers.base import Camera
from alpha_n_daemon.drivers.sim.world import SimObstacleState, SimWorld
from alpha_n_daemon.planning.floor_map import FloorMap

Rect = tuple[float, float, float, float]  # x_min, y_min, x_max, y_max


def corridor_rects(floor_map: FloorMap) -> list[Rect]:
    """One floor rectangle per physical corridor (world metres)."""
    rects = []
    for arc in floor_map.corridors():
        (ax, ay), (bx, by) = floor_map.position_m(arc.from_id), floor_map.position_m(arc.to_id)
        h = 0.5 * arc.width_m
        rects.append((min(ax, bx) - h, min(ay, by) - h, max(ax, bx) + h, max(ay, by) + h))
    return rects


def outline_segments(rects: Sequence[Rect]) -> list[tuple[float, float, float, float]]:
    """The boundary of a union of axis-aligned rectangles, as maximal straight segments.

    On the grid of all rectangle edges every cell is wholly inside or outside the union; a
    cell edge is on the boundary where the cells on its two sides differ. Runs of such edges
    along one grid line, with the inside on the same side, join into one segment (a wall
    does not stop at every grid line it crosses).
    """
    if not rects:
        return []
    xs = sorted({v for r in rects for v in (r[0], r[2])})
    ys = sorted({v for r in rects for v in (r[1], r[3])})
    cx = [(a + b) / 2 for a, b in pairwise(xs)]
    cy = [(a + b) / 2 for a, b in pairwise(ys)]
    inside = np.zeros((len(cx) + 2, len(cy) + 2), bool)  # padded: outside all around
    for x0, y0, x1, y1 in rects:
        i = [k for k, c in enumerate(cx) if x0 < c < x1]
        j = [k for k, c in enumerate(cy) if y0 < c < y1]
        if i and j:
            inside[i[0] + 1:i[-1] + 2, j[0] + 1:j[-1] + 2] = True
    segments = []
    # vertical grid lines x = xs[a]: cells (a - 1, j) and (a, j) (padded indices a, a + 1)
    for a, x in enumerate(xs):
        side = inside[a + 1, 1:-1].astype(np.int8) - inside[a, 1:-1].astype(np.int8)
        segments += [(x, ys[s], x, ys[e]) for s, e in _runs(side)]
    for b, y in enumerate(ys):
        side = inside[1:-1, b + 1].astype(np.int8) - inside[1:-1, b].astype(np.int8)
        segments += [(xs[s], y, xs[e], y) for s, e in _runs(side)]
    return segments


def _runs(side: np.ndarray) -> list[tuple[int, int]]:
    """(start, end) grid indices of runs of equal non-zero values."""
    runs = []
    start = None
    for k in range(len(side) + 1):
        value = side[k] if k < len(side) else 0
        if start is not None and value != side[start]:
            runs.append((start, k))
            start = None
        if start is None and value != 0:
            start = k
    return runs


def corridor_walls(floor_map: FloorMap, height_m: float = 2.5) -> list[Wall]:
    """The walls of the map's corridors (see the module doc)."""
    return [Wall(x1, y1, x2, y2, height_m=height_m)
            for x1, y1, x2, y2 in outline_segments(corridor_rects(floor_map))]


def render_obstacle(ob: SimObstacleState, index: int,
                    paint: tuple[int, int, int] | None = None) -> Obstacle:
    """The renderer's model of a simulated obstacle disc where it is now (see the module
    doc); `paint`: drawn bare in that one colour (`[simulation] obstacles` `paint`). A
    walker gets a new Obstacle each frame; the renderer caches its mesh by shape, so moving
    it costs only a rigid transform."""
    if ob.cls not in OBSTACLE_CLASSES:
        raise ValueError(
            f"simulation.obstacles[{index}]: class {ob.cls!r} cannot be rendered for the "
            f"camera; use one of {', '.join(OBSTACLE_CLASSES)}")
    side = 2.0 * ob.radius_m
    return Obstacle(ob.cls, ob.x, ob.y, 0.0, (side, side, DEFAULT_SIZES[ob.cls][2]),
                    variant=index, paint=paint)


def _segment_distance(wall: Wall, x: float, y: float) -> float:
    dx, dy = wall.x2 - wall.x1, wall.y2 - wall.y1
    t = ((x - wall.x1) * dx + (y - wall.y1) * dy) / (dx * dx + dy * dy)
    t = min(1.0, max(0.0, t))
    return math.hypot(wall.x1 + t * dx - x, wall.y1 + t * dy - y)


class RenderedSimCamera(Camera):
    """`read()` renders the simulated world from the robot's current true pose.

    `last_frame` keeps the last RenderedFrame (boxes, classes, distances: the ground truth
    of the image), for tests and debugging. Walls farther than the fog are left out: they
    would be drawn in the far colour anyway, and the cost grows with the number of walls.
    """

    def __init__(self, world: SimWorld, camera: CameraConfig, style: SceneStyle | None = None,
                 wall_height_m: float = 2.5):
        self.world = world
        self.camera = CameraModel(camera)
        self.style = style if style is not None else SceneStyle()
        self.walls = corridor_walls(world.floor_map, wall_height_m)
        configured = world.cfg.simulation.obstacles
        #: the BGR paint of each obstacle (None: its class's usual look)
        self.paints = [configured[i].paint if i < len(configured) else None
                       for i in range(len(world.obstacles))]
        for i, ob in enumerate(world.obstacles):
            render_obstacle(ob, i)  # an obstacle the renderer cannot draw fails here, at setup
        self._rng = np.random.default_rng([world.cfg.simulation.seed, 0xCA])
        self.view_range_m = self.style.fog_distance_m + 1.0
        self.last_frame: RenderedFrame | None = None
        self.frames = 0

    @property
    def pose(self) -> tuple[float, float, float]:
        return self.world.x, self.world.y, self.world.theta

    def read(self) -> np.ndarray:
        w = self.world
        w.sync()
        walls = [wall for wall in self.walls
                 if _segment_distance(wall, w.x, w.y) <= self.view_range_m]
        obstacles = [render_obstacle(ob, i, self.paints[i]) for i, ob in enumerate(w.obstacles)
                     if ob.present(w.t)]
        self.last_frame = render_view(self.camera, self.pose, walls, obstacles, self.style,
                                      self._rng)
        self.frames += 1
        return self.last_frame.image
