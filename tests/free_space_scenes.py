"""Hand-made camera frames for the free-space check: numpy and OpenCV, nothing else.

A tiny painter of its own (it does not use the project's scene generator or plain-scene
drawer): robot-frame polygons (x forward, y left, z up, metres) projected through a
`CameraModel`, clipped at a near plane and filled far to near; textured floors are a
world-anchored texture warped onto the floor plane by its homography, so gravel is coarse
near the robot and fine far away, as a camera sees it.
"""

from __future__ import annotations

import cv2
import numpy as np

from alpha_n_daemon.detection.camera_model import CameraModel

NEAR = 0.02
SHIFT = 4


class Painter:
    def __init__(self, camera: CameraModel | None = None, background=(90, 90, 95)):
        self.cam = camera if camera is not None else CameraModel.default()
        self.image = np.zeros((self.cam.height, self.cam.width, 3), np.uint8)
        self.image[:] = background

    def _uv(self, pts) -> np.ndarray | None:
        pc = self.cam.robot_to_camera(np.asarray(pts, np.float64))
        kept = []
        for i in range(len(pc)):
            p, q = pc[i], pc[(i + 1) % len(pc)]
            if p[2] >= NEAR:
                kept.append(p)
            if (p[2] >= NEAR) != (q[2] >= NEAR):
                kept.append(p + (q - p) * ((NEAR - p[2]) / (q[2] - p[2])))
        if len(kept) < 3:
            return None
        k = np.array(kept)
        c = self.cam
        return np.column_stack([c.fx * k[:, 0] / k[:, 2] + c.cx, c.fy * k[:, 1] / k[:, 2] + c.cy])

    def polygon(self, pts, colour) -> None:
        uv = self._uv(pts)
        if uv is not None:
            fixed = [np.round((uv - 0.5) * (1 << SHIFT)).astype(np.int32)]
            cv2.fillPoly(self.image, fixed, tuple(int(c) for c in colour), cv2.LINE_AA, SHIFT)

    def mask(self, pts) -> np.ndarray:
        """Pixels covered by a robot-frame polygon (float 0..1, anti-aliased)."""
        m = np.zeros(self.image.shape[:2], np.uint8)
        uv = self._uv(pts)
        if uv is not None:
            fixed = [np.round((uv - 0.5) * (1 << SHIFT)).astype(np.int32)]
            cv2.fillPoly(m, fixed, 255, cv2.LINE_AA, SHIFT)
        return m.astype(np.float32) / 255.0

    # ------------------------------------------------------------------ building blocks

    def floor(self, colour, x0=-0.5, x1=30.0, y0=-3.0, y1=3.0) -> None:
        self.polygon([(x0, y0, 0), (x1, y0, 0), (x1, y1, 0), (x0, y1, 0)], colour)

    def textured_floor(self, texture: np.ndarray, metres_per_px: float,
                       origin=(-0.5, -3.0), x1=30.0, y1=3.0) -> None:
        """A floor texture (rows: lateral y from origin[1] up, columns: forward x from
        origin[0]) warped onto the floor plane."""
        ox, oy = origin
        # texture pixel (i, j) centre -> floor point (ox + (i + .5) m, oy + (j + .5) m)
        a = np.array([[metres_per_px, 0, ox], [0, metres_per_px, oy], [0, 0, 1.0]])
        h_world = self.cam.floor_homography((0.0, 0.0, 0.0))  # robot frame = world at origin
        # pixel coordinates are continuous with centres at +0.5; warpPerspective maps
        # integer destination pixel centres
        shift = np.array([[1, 0, -0.5], [0, 1, -0.5], [0, 0, 1.0]])
        src_shift = np.array([[1, 0, 0.5], [0, 1, 0.5], [0, 0, 1.0]])
        m = shift @ h_world @ a @ src_shift
        warped = cv2.warpPerspective(texture, m, (self.cam.width, self.cam.height),
                                     flags=cv2.INTER_AREA, borderMode=cv2.BORDER_REPLICATE)
        floor = self.mask([(ox, oy, 0), (x1, oy, 0), (x1, y1, 0), (ox, y1, 0)])[..., None]
        self.image[:] = (warped * floor + self.image * (1 - floor)).astype(np.uint8)

    def wall(self, x0, y0, x1, y1, height, colour) -> None:
        self.polygon([(x0, y0, 0), (x1, y1, 0), (x1, y1, height), (x0, y0, height)], colour)

    def walls(self, left=0.6, right=0.6, end=None, colour=(200, 205, 210), height=2.4,
              ceiling=(230, 230, 230)) -> None:
        far = 30.0 if end is None else end
        self.polygon([(-0.5, -right, height), (far, -right, height), (far, left, height),
                      (-0.5, left, height)], ceiling)
        self.wall(-0.5, left, far, left, height, colour)
        self.wall(-0.5, -right, far, -right, height, colour)
        if end is not None:
            self.wall(end, -right, end, left, height, tuple(int(c * 0.9) for c in colour))

    def box(self, x, y, length, width, height, colour, light=(0.3, 0.5, 0.8)) -> None:
        """An axis-aligned box centred at (x, y), faces flat-shaded (far faces first)."""
        x0, x1, y0, y1 = x - length / 2, x + length / 2, y - width / 2, y + width / 2
        lens = self.cam.centre_robot
        lt = np.asarray(light, float) / np.linalg.norm(light)
        faces = [
            ([(x0, y0, 0), (x0, y1, 0), (x0, y1, height), (x0, y0, height)], (-1, 0, 0)),
            ([(x0, y1, 0), (x1, y1, 0), (x1, y1, height), (x0, y1, height)], (0, 1, 0)),
            ([(x0, y0, 0), (x1, y0, 0), (x1, y0, height), (x0, y0, height)], (0, -1, 0)),
            ([(x0, y0, height), (x1, y0, height), (x1, y1, height), (x0, y1, height)],
             (0, 0, 1)),
        ]
        for corners, normal in faces:
            c = np.array(corners, float)
            n = np.array(normal, float)
            if float(n @ (lens - c.mean(0))) <= 0:
                continue
            k = 0.55 + 0.45 * max(0.0, float(n @ lt))
            self.polygon(corners, [min(255, v * k) for v in colour])

    def darken(self, pts, factor: float, soft_px: float = 0.0) -> None:
        """Multiply a floor polygon's pixels by `factor` (a shadow), edges blurred."""
        m = self.mask(pts)
        if soft_px > 0:
            m = cv2.GaussianBlur(m, (0, 0), soft_px)
        k = 1.0 - (1.0 - factor) * m[..., None]
        self.image[:] = np.clip(self.image * k, 0, 255).astype(np.uint8)


def gravel(seed: int = 0, size=(600, 3100), base=(120, 125, 130), contrast=45.0,
           grain_px: float = 1.2) -> np.ndarray:
    """A gravel-like floor texture: 1 px = 1 cm, lumps a couple of cm across."""
    rng = np.random.default_rng(seed)
    noise = rng.normal(0.0, 1.0, size).astype(np.float32)
    noise = cv2.GaussianBlur(noise, (0, 0), grain_px)
    noise /= max(1e-6, float(noise.std()))
    tint = rng.normal(0.0, 0.25, size + (3,)).astype(np.float32)
    img = np.array(base, np.float32)[None, None, :] + contrast * (noise[..., None] + tint)
    return np.clip(img, 0, 255).astype(np.uint8)


def _colour(rng: np.random.Generator, sat=(0.0, 0.6), val=(0.25, 0.85)) -> tuple[int, ...]:
    import colorsys

    r, g, b = colorsys.hsv_to_rgb(float(rng.random()), float(rng.uniform(*sat)),
                                  float(rng.uniform(*val)))
    return (int(255 * b), int(255 * g), int(255 * r))


def tiles(rng: np.random.Generator, size=(600, 3100)) -> np.ndarray:
    """A checkerboard of two colours (1 px = 1 cm) with thin seams."""
    a, b = _colour(rng), _colour(rng)
    side = int(rng.uniform(20, 60))
    yy, xx = np.mgrid[0:size[0], 0:size[1]]
    check = ((yy // side + xx // side) % 2).astype(bool)
    img = np.where(check[..., None], np.array(a, np.uint8), np.array(b, np.uint8))
    seam = (yy % side < 1) | (xx % side < 1)
    img[seam] = (np.array(a) * 0.6).astype(np.uint8)
    return img


def random_scene(rng: np.random.Generator, camera: CameraModel | None = None,
                 blocked: bool | None = None) -> tuple[np.ndarray, bool, float | None, str]:
    """A random corridor of this module's own making, for developing the check (not a test
    set of the project): (image, path blocked, distance of the box from the lens, what)."""
    cam = camera if camera is not None else CameraModel.default()
    p = Painter(cam, background=_colour(rng, val=(0.1, 0.5)))
    kind = ["plain", "gravel", "tiles"][int(rng.integers(3))]
    if kind == "plain":
        p.floor(_colour(rng))
    elif kind == "gravel":
        p.textured_floor(gravel(int(rng.integers(1 << 30)), base=_colour(rng, val=(0.3, 0.7)),
                                contrast=float(rng.uniform(8, 40)),
                                grain_px=float(rng.uniform(0.8, 2.5))), 0.01)
    else:
        p.textured_floor(tiles(rng), 0.01)
    p.walls(left=float(rng.uniform(0.6, 1.5)), right=float(rng.uniform(0.6, 1.5)),
            end=float(rng.uniform(4.0, 15.0)), colour=_colour(rng, val=(0.5, 0.95)),
            ceiling=_colour(rng, sat=(0, 0.2), val=(0.7, 1.0)))
    what = kind
    extra = int(rng.integers(4))
    if extra == 1:  # a painted line across the corridor
        x0 = float(rng.uniform(0.6, 2.8))
        wd = float(rng.uniform(0.03, 0.12))
        p.polygon([(x0, -2, 0), (x0 + wd, -2, 0), (x0 + wd, 2, 0), (x0, 2, 0)],
                  _colour(rng, sat=(0.3, 1.0), val=(0.5, 1.0)))
        what += "+line"
    elif extra == 2:  # a lane line along the path
        y0 = float(rng.uniform(-0.3, 0.3))
        p.polygon([(0.0, y0, 0), (20.0, y0, 0), (20.0, y0 + 0.05, 0), (0.0, y0 + 0.05, 0)],
                  _colour(rng, sat=(0.3, 1.0), val=(0.5, 1.0)))
        what += "+lane"
    elif extra == 3:  # a soft shadow band
        x0 = float(rng.uniform(0.6, 2.5))
        p.darken([(x0, -2, 0), (x0 + float(rng.uniform(0.2, 1.0)), -2, 0),
                  (x0 + 0.6, 2, 0), (x0, 2, 0)], float(rng.uniform(0.6, 0.85)),
                 float(rng.uniform(1.0, 4.0)))
        what += "+shadow"
    if blocked is None:
        blocked = bool(rng.random() < 0.5)
    distance = None
    if blocked:
        length = float(rng.uniform(0.15, 0.6))
        x = float(rng.uniform(0.6, 2.6)) + length / 2
        p.box(x, float(rng.uniform(-0.15, 0.15)), length, float(rng.uniform(0.15, 0.6)),
              float(rng.uniform(0.1, 0.6)), _colour(rng, sat=(0.0, 0.9), val=(0.2, 0.95)))
        distance = x - length / 2 - cam.config.forward_offset_m
        what += "+box"
    img = p.image.astype(np.float32)
    img += rng.normal(0, float(rng.uniform(0, 6)), img.shape).astype(np.float32)
    return np.clip(img, 0, 255).astype(np.uint8), blocked, distance, what
