"""Pixel-level ingredients of the synthetic camera: floor textures, lighting maps, sensor
noise and motion-blur kernels.

Everything here is a pure function of a `SceneStyle` (and the image size) and is cached, so a
simulated camera rendering the same style every frame pays for it once.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from alpha_n_daemon.detection.training.synth_world import SceneStyle


@dataclass(frozen=True)
class LevelSpec:
    """One floor texture level (a crude mip-map, so distant tiles do not alias into moire):
    floor rows whose forward distance is at least `from_m` use it."""

    from_m: float
    downsample: int  # texel size relative to level 0
    blur_texels: float  # Gaussian blur before downsampling, in level-0 texels
    reach_m: float  # the tiled image covers at least this far around the camera


FLOOR_LEVELS: tuple[LevelSpec, ...] = (
    LevelSpec(0.0, 1, 0.6, 0.9),
    LevelSpec(0.7, 2, 1.8, 1.6),
    LevelSpec(1.3, 4, 3.5, 3.1),
    LevelSpec(2.5, 8, 8.0, 12.0),
)


MAX_LEVEL_TEXELS = 1024


@dataclass(frozen=True, eq=False)
class FloorLevel:
    """A periodic texture tiled into one image big enough for its distance band, so it can
    be warped with a constant border (cv2's wrapping border is four times slower)."""

    image: np.ndarray  # BGR uint8
    metres_per_texel: float
    period_m: float  # world size of one period of the pattern
    periods_before: int  # the image starts this many periods before the camera's period

    def origin(self, x: float, y: float) -> tuple[float, float]:
        """World position of texel corner (0, 0) for a camera at (x, y): shifted by whole
        periods only, so the pattern stays fixed to the world."""
        p = self.period_m
        return (
            (math.floor(x / p) - self.periods_before) * p,
            (math.floor(y / p) - self.periods_before) * p,
        )


@dataclass(frozen=True, eq=False)
class FloorTexture:
    levels: tuple[FloorLevel, ...]
    mean_colour: np.ndarray  # float32 (3,): what the floor fades to far away
    border: tuple[float, float, float]  # beyond the last level's reach


def _wrap_blur(img: np.ndarray, sigma_x: float, sigma_y: float | None = None) -> np.ndarray:
    """Gaussian blur that treats the image as periodic (the textures tile with BORDER_WRAP,
    so an ordinary border would leave seams at the tile edges)."""
    sy = sigma_x if sigma_y is None else sigma_y
    if sigma_x <= 0 and sy <= 0:
        return img
    px, py = int(math.ceil(3 * max(sigma_x, 0.1))), int(math.ceil(3 * max(sy, 0.1)))
    pad_spec = ((py, py), (px, px)) + ((0, 0),) * (img.ndim - 2)
    padded = np.pad(img, pad_spec, mode="wrap")
    out = cv2.GaussianBlur(padded, (0, 0), sigmaX=max(sigma_x, 0.01), sigmaY=max(sy, 0.01))
    return out[py : py + img.shape[0], px : px + img.shape[1]]


def _smooth_noise(rng: np.random.Generator, size: int, sigma: float, amp: float) -> np.ndarray:
    """Periodic low-frequency noise (size x size, std about `amp`): blurred at a quarter
    of the resolution and enlarged, four times cheaper than blurring at full size."""
    small = size // 4
    base = _wrap_blur(rng.normal(0, 1, (small, small)).astype(np.float32), sigma / 4)
    big = cv2.resize(np.tile(base, (3, 3)), (3 * size, 3 * size), interpolation=cv2.INTER_CUBIC)
    out = big[size : 2 * size, size : 2 * size]
    return out * (amp / max(1e-6, float(out.std())))


def _tiles(style: SceneStyle, rng: np.random.Generator) -> tuple[np.ndarray, float]:
    per_tile = 48
    n = max(2, min(6, int(round(1.6 / style.floor_scale_m))))
    size = n * per_tile
    base = np.array(style.floor_colour, np.float32)
    other = np.array(style.floor_colour2, np.float32)
    checker = rng.random() < 0.25
    tex = np.empty((size, size, 3), np.float32)
    for i in range(n):
        for j in range(n):
            # Tiles differ in brightness, hardly in hue.
            c = base * float(rng.uniform(0.95, 1.05)) + rng.normal(0, 1.5, 3).astype(np.float32)
            if checker and (i + j) % 2:
                c = 0.5 * (base + other) * float(rng.uniform(0.95, 1.05))
            tex[i * per_tile : (i + 1) * per_tile, j * per_tile : (j + 1) * per_tile] = c
    tex += rng.normal(0, 3.0, (size, size, 1)).astype(np.float32)
    mottle = _smooth_noise(rng, size, 6, 2.0)
    tex += mottle[..., None]
    mpt = style.floor_scale_m / per_tile
    grout = max(1, int(round(0.005 / mpt)))
    for k in range(n):
        tex[k * per_tile : k * per_tile + grout, :] = other
        tex[:, k * per_tile : k * per_tile + grout] = other
    return tex, mpt


def _wood(style: SceneStyle, rng: np.random.Generator) -> tuple[np.ndarray, float]:
    per_plank = 20
    n = 12
    size = n * per_plank
    mpt = style.floor_scale_m / per_plank
    base = np.array(style.floor_colour, np.float32)
    other = np.array(style.floor_colour2, np.float32)
    grain = _wrap_blur(rng.normal(0, 1, (size, size)).astype(np.float32), 14, 0.7)
    grain *= 18.0 / max(1e-6, float(grain.std()))
    tex = np.empty((size, size, 3), np.float32)
    for k in range(n):
        rows = slice(k * per_plank, (k + 1) * per_plank)
        tone = float(rng.uniform(0.0, 1.0))
        c = base * (1 - 0.5 * tone) + other * (0.5 * tone)
        tex[rows] = c + grain[rows, :, None] * np.array([0.6, 0.8, 1.0], np.float32)
        tex[k * per_plank, :] = other * 0.7  # gap between planks
        # End joints: planks are shorter than the period, staggered row by row.
        for _ in range(int(rng.integers(1, 3))):
            j = int(rng.integers(0, size))
            tex[rows, j] = other * 0.7
    return tex, mpt


def _carpet(style: SceneStyle, rng: np.random.Generator) -> tuple[np.ndarray, float]:
    size = 256
    mpt = max(0.003, style.floor_scale_m / 64)
    base = np.array(style.floor_colour, np.float32)
    other = np.array(style.floor_colour2, np.float32)
    fine = rng.normal(0, 9, (size, size, 1)).astype(np.float32)
    mottle = _smooth_noise(rng, size, 10, 4.0)[..., None]
    flecks = (rng.random((size, size, 1)) < 0.04).astype(np.float32)
    tex = base + fine + mottle
    tex = tex * (1 - flecks) + other * flecks
    return _wrap_blur(tex, 0.6), mpt


def _plain(style: SceneStyle, rng: np.random.Generator) -> tuple[np.ndarray, float]:
    size = 256
    mpt = max(0.004, style.floor_scale_m / 64)
    base = np.array(style.floor_colour, np.float32)
    other = np.array(style.floor_colour2, np.float32)
    mottle = _smooth_noise(rng, size, 18, 1.0)
    mottle /= max(1e-6, float(np.abs(mottle).max()))
    t = (0.5 + 0.5 * mottle)[..., None] * 0.35
    tex = base * (1 - t) + other * t + rng.normal(0, 2.5, (size, size, 1)).astype(np.float32)
    return tex, mpt


def _flat(style: SceneStyle, rng: np.random.Generator) -> tuple[np.ndarray, float]:
    # One colour, no pattern: the untextured look (the rng is not needed, nothing varies).
    size = 64
    tex = np.empty((size, size, 3), np.float32)
    tex[:] = np.array(style.floor_colour, np.float32)
    return tex, max(0.004, style.floor_scale_m / size)


_FLOORS = {"tiles": _tiles, "wood": _wood, "carpet": _carpet, "plain": _plain, "flat": _flat}


def floor_shade(style: SceneStyle) -> float:
    """Brightness of the (horizontal) floor under the style's light."""
    lx, ly, lz = style.light_dir
    norm = math.sqrt(lx * lx + ly * ly + lz * lz) or 1.0
    return style.ambient + (1.0 - style.ambient) * max(0.0, lz / norm)


def floor_texture(style: SceneStyle) -> FloorTexture:
    """The style's floor texture at each blur level (cached on the floor's own fields, so
    a change of lighting or noise does not rebuild it)."""
    floor_only = SceneStyle(
        floor=style.floor,
        floor_colour=style.floor_colour,
        floor_colour2=style.floor_colour2,
        floor_scale_m=style.floor_scale_m,
        texture_seed=style.texture_seed,
        light_dir=style.light_dir,
        ambient=style.ambient,
    )
    return _floor_texture(floor_only)


@lru_cache(maxsize=8)
def _floor_texture(style: SceneStyle) -> FloorTexture:
    rng = np.random.default_rng(style.texture_seed)
    tex, mpt = _FLOORS[style.floor](style, rng)
    tex = tex * floor_shade(style)
    period_texels = tex.shape[0]
    assert tex.shape[0] == tex.shape[1] and period_texels % 8 == 0, tex.shape
    period_m = period_texels * mpt
    levels = []
    for spec in FLOOR_LEVELS:
        img = _wrap_blur(tex, spec.blur_texels)
        n = period_texels // spec.downsample
        img = cv2.resize(img, (n, n), interpolation=cv2.INTER_AREA)
        # Periods to tile on each side of the camera's own, capped so that no level image
        # grows past MAX_LEVEL_TEXELS (beyond its reach the floor is the border colour).
        before = int(math.ceil(spec.reach_m / period_m))
        before = max(1, min(before, (MAX_LEVEL_TEXELS // n - 1) // 2))
        tiled = np.tile(np.clip(img, 0, 255).astype(np.uint8), (2 * before + 1, 2 * before + 1, 1))
        tiled.setflags(write=False)
        levels.append(FloorLevel(tiled, mpt * spec.downsample, period_m, before))
    mean = np.asarray(tex.reshape(-1, 3).mean(0), np.float32)
    b, g, r = (float(c) for c in mean)
    return FloorTexture(levels=tuple(levels), mean_colour=mean, border=(b, g, r))


@lru_cache(maxsize=8)
def lighting_map(style: SceneStyle, width: int, height: int) -> np.ndarray | None:
    """Per-pixel, per-channel gain (H, W, 3) float32 combining global gain, a linear
    brightness gradient, vignetting and colour cast; None when it would be all ones."""
    identity = (
        style.gain == 1.0
        and style.gradient == 0.0
        and style.vignetting == 0.0
        and tuple(style.colour_cast) == (1.0, 1.0, 1.0)
    )
    if identity:
        return None
    v, u = np.mgrid[0:height, 0:width].astype(np.float32)
    du, dv = u + 0.5 - width / 2.0, v + 0.5 - height / 2.0
    half_diag = math.hypot(width / 2.0, height / 2.0)
    a = style.gradient_angle_rad
    ramp = (du * math.cos(a) + dv * math.sin(a)) / half_diag
    vignette = 1.0 - style.vignetting * (du * du + dv * dv) / (half_diag * half_diag)
    g = style.gain * (1.0 + style.gradient * ramp) * vignette
    cast = np.asarray(style.colour_cast, np.float32)
    return np.ascontiguousarray(g[..., None] * cast, dtype=np.float32)


@lru_cache(maxsize=4)
def noise_bank(width: int, height: int) -> np.ndarray:
    """A fixed field of unit Gaussian noise, twice the image size: each frame takes a window
    at a random offset. Drawing 230k fresh normals per frame would cost more than the whole
    rest of the render."""
    rng = np.random.default_rng(0x5EED)
    bank = rng.standard_normal((2 * height, 2 * width, 3), dtype=np.float32)
    bank.setflags(write=False)
    return bank


@lru_cache(maxsize=64)
def motion_blur_kernel(length_px: float, angle_deg: float) -> np.ndarray:
    """Normalised linear blur kernel of `length_px` along `angle_deg` (0 = horizontal, 90 =
    vertical), drawn anti-aliased at 4x and area-downsampled so fractional lengths work."""
    size = int(math.ceil(length_px)) | 1
    ss = 4
    canvas = np.zeros((size * ss, size * ss), np.float32)
    c = (size * ss - 1) / 2.0
    half = (length_px * ss - 1) / 2.0
    dx, dy = math.cos(math.radians(angle_deg)) * half, math.sin(math.radians(angle_deg)) * half
    p1 = (int(round((c - dx) * 16)), int(round((c - dy) * 16)))
    p2 = (int(round((c + dx) * 16)), int(round((c + dy) * 16)))
    cv2.line(canvas, p1, p2, 1.0, thickness=ss, lineType=cv2.LINE_AA, shift=4)
    k = cv2.resize(canvas, (size, size), interpolation=cv2.INTER_AREA)
    total = float(k.sum())
    if total <= 0:
        k = np.zeros((size, size), np.float32)
        k[size // 2, size // 2] = 1.0
        return k
    return k / total


@lru_cache(maxsize=64)
def gamma_lut(gamma: float) -> np.ndarray:
    """256-entry uint8 table of 255 * (i / 255) ** gamma, for cv2.LUT."""
    x = np.arange(256, dtype=np.float64) / 255.0
    lut = np.round(255.0 * x**gamma).astype(np.uint8)
    lut.setflags(write=False)
    return lut
