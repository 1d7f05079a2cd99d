"""What a synthetic scene is made of: walls (with doors), obstacles and the look of a scene.

Plain frozen dataclasses, so the daemon's simulated world and the random training-scene
generator describe the same thing, and meshes can be cached per object (they are hashable).

Coordinates are world metres on the floor plane (x east, y north, z up; yaw/heading CCW from
+x), as in `camera_model`. Colours are BGR tuples of 0-255 ints (OpenCV's order).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

# The class vocabulary is the detector's (`detection.classes`, the inference side); the
# generator draws it: the obstacles of OBSTACLE_CLASSES (see synth_meshes for their
# geometry), and doors and wall corners (DOOR_CLASS, CORNER_CLASS), parts of walls.
from alpha_n_daemon.detection.classes import KNOWN_CLASSES, OBSTACLE_CLASSES

BGR = tuple[int, int, int]

#: Everything `render_view` can put a box around: every class the detector knows.
RENDERABLE_CLASSES: tuple[str, ...] = KNOWN_CLASSES

#: Default (length, width, height) per class: length along the obstacle's yaw, width across.
DEFAULT_SIZES: dict[str, tuple[float, float, float]] = {
    "box": (0.40, 0.30, 0.30),
    "chair": (0.46, 0.46, 0.88),
    "bin": (0.32, 0.32, 0.50),
    "person_legs": (0.40, 0.36, 0.88),
    "cone": (0.32, 0.32, 0.50),
    "bag": (0.40, 0.25, 0.40),
    "table": (0.70, 0.70, 0.74),
}


def _check_colour(name: str, c: BGR | None) -> None:
    if c is None:
        return
    if len(c) != 3 or any((not isinstance(x, int)) or x < 0 or x > 255 for x in c):
        raise ValueError(f"{name}: colour must be three ints 0-255 (BGR), got {c!r}")


@dataclass(frozen=True)
class Door:
    """A door in a wall: a leaf `width_m` x `height_m` starting `offset_m` along the wall from
    its (x1, y1) end, surrounded by a frame `frame_width_m` wide. Drawn on both faces."""

    offset_m: float
    width_m: float = 0.9
    height_m: float = 2.0
    colour: BGR = (70, 110, 160)
    frame_colour: BGR = (225, 225, 225)
    frame_width_m: float = 0.06
    handle_colour: BGR = (150, 150, 150)

    def __post_init__(self) -> None:
        if self.width_m <= 0 or self.height_m <= 0 or self.frame_width_m < 0:
            raise ValueError(f"Door: width, height must be > 0 and frame >= 0, got {self!r}")
        _check_colour("Door.colour", self.colour)
        _check_colour("Door.frame_colour", self.frame_colour)
        _check_colour("Door.handle_colour", self.handle_colour)


@dataclass(frozen=True)
class Wall:
    """A vertical wall from floor to `height_m` over the segment (x1, y1)-(x2, y2), seen from
    both sides, with an optional baseboard strip and doors."""

    x1: float
    y1: float
    x2: float
    y2: float
    height_m: float = 2.5
    colour: BGR = (205, 210, 212)
    baseboard_colour: BGR | None = (95, 100, 105)
    baseboard_height_m: float = 0.08
    doors: tuple[Door, ...] = ()

    def __post_init__(self) -> None:
        if self.length < 1e-6:
            raise ValueError(f"Wall: zero length at ({self.x1}, {self.y1})")
        if self.height_m <= 0:
            raise ValueError(f"Wall: height_m must be > 0, got {self.height_m}")
        _check_colour("Wall.colour", self.colour)
        _check_colour("Wall.baseboard_colour", self.baseboard_colour)
        for d in self.doors:
            if d.offset_m - d.frame_width_m < -1e-9 or (
                d.offset_m + d.width_m + d.frame_width_m > self.length + 1e-9
            ):
                raise ValueError(
                    f"Wall ({self.x1},{self.y1})-({self.x2},{self.y2}): door at offset "
                    f"{d.offset_m} m, width {d.width_m} m (+frame) does not fit in "
                    f"{self.length:.3f} m"
                )
            if d.height_m + d.frame_width_m > self.height_m + 1e-9:
                raise ValueError(f"Wall: door height {d.height_m} m exceeds wall height")

    @property
    def length(self) -> float:
        return math.hypot(self.x2 - self.x1, self.y2 - self.y1)


@dataclass(frozen=True)
class Obstacle:
    """An object standing on the floor, centred at (x, y), rotated by `yaw` (rad, CCW).

    `size` is (length, width, height) in metres of its bounding box in its own frame
    (length along yaw); None takes the class default. `colour` is the main colour (None:
    class default); `variant` seeds the class's details (tape layout, leg pose, shoe colour,
    chair type), so two obstacles with the same fields look the same. `paint` (None: off)
    gives every face that one colour instead, without touching the shape (which `colour`
    may: the details are drawn after it): the "flat" style family's bare look.
    """

    cls: str
    x: float
    y: float
    yaw: float = 0.0
    size: tuple[float, float, float] | None = None
    colour: BGR | None = None
    variant: int = 0
    paint: BGR | None = None

    def __post_init__(self) -> None:
        if self.cls not in OBSTACLE_CLASSES:
            raise ValueError(
                f"Obstacle: unknown class {self.cls!r}; known: {', '.join(OBSTACLE_CLASSES)}"
            )
        if self.size is not None and (len(self.size) != 3 or min(self.size) <= 0):
            raise ValueError(
                f"Obstacle {self.cls}: size must be 3 positive metres, got {self.size}"
            )
        _check_colour(f"Obstacle {self.cls}.colour", self.colour)
        _check_colour(f"Obstacle {self.cls}.paint", self.paint)

    @property
    def dims(self) -> tuple[float, float, float]:
        """(length, width, height) actually used."""
        return self.size if self.size is not None else DEFAULT_SIZES[self.cls]

    def footprint(self) -> list[tuple[float, float]]:
        """Corners of the floor rectangle it occupies (world x, y), counter-clockwise."""
        length, width, _ = self.dims
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        out = []
        for a, b in ((0.5, 0.5), (-0.5, 0.5), (-0.5, -0.5), (0.5, -0.5)):
            lx, ly = a * length, b * width
            out.append((self.x + c * lx - s * ly, self.y + s * lx + c * ly))
        return out


@dataclass(frozen=True)
class SceneStyle:
    """Look of a scene: floor, lighting and camera artefacts. All fields have neutral
    defaults (no blur, no noise, no JPEG), which is what the daemon's simulated camera uses
    unless told otherwise."""

    floor: str = "tiles"  # tiles | wood | carpet | plain | flat (one uniform colour)
    floor_colour: BGR = (165, 170, 172)
    floor_colour2: BGR = (120, 125, 128)  # grout, plank contrast, carpet fleck
    floor_scale_m: float = 0.40  # tile side or plank width
    texture_seed: int = 0
    ceiling_colour: BGR = (215, 215, 210)
    far_colour: BGR = (60, 62, 65)  # what is seen through an open end, beyond every wall
    light_dir: tuple[float, float, float] = (0.35, 0.25, 0.90)  # towards the light, world
    ambient: float = 0.55
    fog_distance_m: float = 14.0  # far floor fades to its mean colour, far walls to far_colour
    contact_shadow: float = 0.4  # darkening of the floor right under a solid obstacle (0: none)
    gain: float = 1.0
    gradient: float = 0.0  # +- relative brightness change across the image
    gradient_angle_rad: float = 0.0  # direction of the brightness ramp in the image
    vignetting: float = 0.0  # relative darkening at the corners
    colour_cast: tuple[float, float, float] = (1.0, 1.0, 1.0)  # per-channel gain B, G, R
    motion_blur_px: float = 0.0  # length of the linear blur kernel
    motion_blur_angle_deg: float = 90.0  # 90: vertical streaks (driving forward), 0: turning
    noise_sigma: float = 0.0  # Gaussian sensor noise, grey levels
    jpeg_quality: int | None = None  # re-encode through JPEG at this quality (None: no)
    decals: bool = True  # tape, labels, soles, zips on obstacles (False: bare solids)
    gamma: float = 1.0  # tone curve out = in ** gamma after the noise (> 1: darker, harsher)

    def __post_init__(self) -> None:
        if self.floor not in ("tiles", "wood", "carpet", "plain", "flat"):
            raise ValueError(f"SceneStyle.floor: unknown floor {self.floor!r}")
        if not 0.02 <= self.floor_scale_m <= 5.0:
            raise ValueError(f"SceneStyle.floor_scale_m: {self.floor_scale_m} outside 0.02-5")
        if not 0.0 <= self.ambient <= 1.0:
            raise ValueError(f"SceneStyle.ambient: {self.ambient} outside 0-1")
        if self.jpeg_quality is not None and not 1 <= self.jpeg_quality <= 100:
            raise ValueError(f"SceneStyle.jpeg_quality: {self.jpeg_quality} outside 1-100")
        if self.motion_blur_px < 0 or self.noise_sigma < 0 or self.vignetting < 0:
            raise ValueError("SceneStyle: blur, noise and vignetting must be >= 0")
        if not 0.0 <= self.contact_shadow <= 1.0:
            raise ValueError(f"SceneStyle.contact_shadow: {self.contact_shadow} outside 0-1")
        if not 0.2 <= self.gamma <= 5.0:
            raise ValueError(f"SceneStyle.gamma: {self.gamma} outside 0.2-5")
        if self.fog_distance_m <= 0:
            raise ValueError(f"SceneStyle.fog_distance_m: must be > 0, got {self.fog_distance_m}")
        for name in ("floor_colour", "floor_colour2", "ceiling_colour", "far_colour"):
            _check_colour(f"SceneStyle.{name}", getattr(self, name))
