"""Class-agnostic free-space check: where does the floor ahead stop?

The detector knows seven classes; the floor does not care what stands on it. This check
looks at the path corridor ahead in the camera image and finds the nearest place where the
floor stops, whatever stops it, after Ulrich and Nourbakhsh's appearance-based obstacle
detection (AAAI 2000): the floor's appearance is learned from the strip of floor right in
front of the robot (the reference region), and every pixel that does not look like it is
"not floor".

Per frame (all vectorised numpy/OpenCV, at `FreeSpaceParams.work_width` columns; about a
millisecond at the camera's 320 x 240 on one core, `scripts/bench_free_space.py`):

1. Shrink the frame (area average: it also averages away fine floor texture such as gravel
   or carpet fleck) and take each pixel's colour as a chromaticity (r, g: the colour with
   the brightness divided out, which a shadow leaves alone) and a log brightness.
2. The floor model is a 3-D histogram over (r, g, log brightness) of the reference region:
   the floor between the image's bottom edge and `reference_far_m` ahead of the lens,
   across the path corridor. A bin is floor when its 3x3x3 neighbourhood holds at least
   `bin_fraction` of the reference (a density estimate, and a bin's tolerance each way);
   so are the mixtures of the floor's main colours (a tiled or gravel floor seen from
   afar blends its colours, as do a line's edges); then, at the same chromaticity, up to
   `brighter_max` times brighter (lighting gradients) and down to `shadow_min` of the
   floor's typical brightness (a shadow: darker, same colour; its lower quartile and up,
   not its darkest specks), `grey_shadow_min` on a grey floor, where a shadow and a
   darker grey thing look alike.
3. A pixel whose bin is not floor is "not floor". A painted line, a tile seam or a patch
   of odd colour lying on the floor is not an obstacle: an obstacle is the start of a run
   of not-floor pixels up the image column that is at least as tall as something
   `min_height_m` tall would be at that distance (geometry: the ray over the top of a
   thing h tall at distance x meets the floor at x * H / (H - h), H the lens height), with
   at least `run_fraction` of the run (and `min_run_rows` rows) not floor. Rows above the
   horizon never show floor.
4. Such starts inside the path corridor (the floor strip `2 * half_width_m` wide and
   `range_m` long ahead of the lens, the path test's corridor), per image column; the
   nearest distance at which `min_width_px` adjacent columns are all stopped is the
   distance to the nearest non-floor in the path; the stopped columns there give its
   lateral span.

Online (the daemon's camera task): the model is kept from frame to frame and updated (an
exponential average) only from a reference region that agrees with it, so an obstacle that
comes close enough to enter the reference region is measured against the floor seen
before, not learned as floor. A reference region that disagrees almost entirely for
`relearn_after` frames in a row is a new floor (a carpet after a door): it is learned.
With `online=False` every frame starts afresh (the figures of docs/free-space.md are
single frames).

Limits (docs/free-space.md): an obstacle that looks like the floor (same colour and
brightness, or a shade of it within the shadow and lighting tolerances) is floor to it; a
change of floor (carpet to tiles) across the path is an obstacle until it is in the
reference region; the walls at a corridor's end are where the floor stops, as is anything
else (the camera task looks only up to the map's walls, `tasks.camera.FreeSpaceStage`).

Distances are from the lens, forward along the robot's x axis (as `Sighting.distance_m`
is measured from the lens). Inference side: imports only numpy, OpenCV and the camera model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from alpha_n_daemon.detection.camera_model import CameraConfig, CameraModel
from alpha_n_daemon.messages import Sighting

#: `Sighting.cls` of what the free-space check reports
NON_FLOOR = "non_floor"


@dataclass(frozen=True)
class FreeSpaceParams:
    """Tuning of the free-space check (defaults chosen on the development sets:
    docs/free-space.md)."""

    #: frames are shrunk to this many columns before anything else (area average)
    work_width: int = 160
    #: the reference region: floor from the image's bottom edge up to this far ahead of the
    #: lens (at least a few rows are always used)
    reference_far_m: float = 0.50
    #: fewest rows of the reference region (at the work size)
    reference_min_rows: int = 6
    #: chromaticity bins over 0..1 (r and g) and log2-brightness bins (over 2..8)
    chroma_bins: int = 64
    intensity_bins: int = 32
    #: a bin whose 3x3x3 neighbourhood holds at least this share of the reference pixels
    #: is floor
    bin_fraction: float = 0.002
    #: the floor's main colours (bins with this share of the reference, at most
    #: `max_modes`) and their mixtures are floor: a texture seen from afar, the edge of a line
    mode_fraction: float = 0.02
    max_modes: int = 8
    #: the same colour down to this share of a floor bin's brightness is floor (a shadow)
    shadow_min: float = 0.6
    #: ... but only down to this share for grey colours (chromaticity within `grey_chroma`
    #: of grey), whose shadow looks like a darker grey thing
    grey_shadow_min: float = 0.75
    grey_chroma: float = 0.03
    #: ... and up to this multiple of it (lighting gradients, vignetting)
    brighter_max: float = 1.25
    #: an obstacle is at least this tall (m): thinner runs of not-floor are marks on it
    min_height_m: float = 0.05
    #: share of not-floor pixels in that run, and its fewest rows (at the work size: a
    #: line's blurred edges take a row or two)
    run_fraction: float = 0.7
    min_run_rows: int = 3
    #: a stop must span this many adjacent columns (at the work size)
    min_width_px: int = 2
    #: online: weight of a new agreeing reference region in the model, and how many such
    #: updates between rebuilding the floor bins from it (the costly part)
    learn_rate: float = 0.2
    rebuild_every: int = 4
    #: online: a reference region with at least this share of floor pixels agrees
    agree_fraction: float = 0.8
    #: online: at most this share is a new floor ...
    relearn_below: float = 0.2
    #: ... when it stays so for this many frames in a row
    relearn_after: int = 30

    def __post_init__(self) -> None:
        if self.work_width < 16:
            raise ValueError("FreeSpaceParams.work_width must be >= 16")
        if not (0 < self.shadow_min <= 1 and 0 < self.grey_shadow_min <= 1
                and self.brighter_max >= 1):
            raise ValueError("FreeSpaceParams: need 0 < shadow_min, grey_shadow_min <= 1 "
                             "<= brighter_max")
        if self.rebuild_every < 1 or self.relearn_after < 1 or self.min_run_rows < 1:
            raise ValueError("FreeSpaceParams: rebuild_every, relearn_after and "
                             "min_run_rows must be >= 1")
        if not 0 < self.run_fraction <= 1 or not 0 < self.bin_fraction < 1:
            raise ValueError("FreeSpaceParams: run_fraction and bin_fraction must be in 0..1")
        if self.min_height_m < 0 or self.min_width_px < 1 or self.reference_far_m <= 0:
            raise ValueError("FreeSpaceParams: min_height_m >= 0, min_width_px >= 1 and "
                             "reference_far_m > 0 needed")


@dataclass(frozen=True)
class FreeSpaceResult:
    """What the check found in one frame.

    `distance_m`: forward distance from the lens to the nearest non-floor in the path
    corridor, None when the floor reaches `range_m` (or the horizon). `blocked` is
    `distance_m is not None`: something that is not floor lies in the path within the
    range (`range_m`: how far it looked). `lateral_span_m`: (right, left) lateral offsets
    (robot frame, from the centre line) of what stops the floor there, followed beyond
    the corridor while it goes on.
    `floor_fraction`: share of the corridor's pixels that look like floor.
    `reference_agreement`: share of the reference region that looked like the model's
    floor (1.0 when the model was learned from this very frame)."""

    distance_m: float | None
    lateral_span_m: tuple[float, float] | None
    floor_fraction: float
    reference_agreement: float
    range_m: float

    @property
    def blocked(self) -> bool:
        return self.distance_m is not None

    def sighting(self) -> Sighting | None:
        """The nearest non-floor as a Sighting from the lens (None when clear)."""
        if self.distance_m is None or self.lateral_span_m is None:
            return None
        right, left = self.lateral_span_m
        centre = 0.5 * (right + left)
        d = self.distance_m
        return Sighting(NON_FLOOR, 1.0, math.atan2(centre, d), math.hypot(d, centre),
                        left - right, lateral_span_m=(right, left))


class _Geometry:
    """Per-pixel floor geometry of one work size (precomputed once)."""

    def __init__(self, camera: CameraModel, half_width_m: float, range_m: float,
                 params: FreeSpaceParams) -> None:
        w, h = camera.width, camera.height
        self.width, self.height = w, h
        lens_h = camera.config.height_m
        # first row whose pixel centre looks below the horizon
        self.top = max(0, int(math.floor(camera.horizon_v + 0.5)) + 1)
        rows = np.arange(h, dtype=np.float64) + 0.5
        fwd = np.full(h, np.inf)
        for v in range(self.top, h):
            d = camera.forward_distance_of_row(rows[v])
            fwd[v] = np.inf if d is None else d
        #: forward distance of each row's floor from the lens (inf above the horizon)
        self.row_forward = fwd
        uu, vv = np.meshgrid(np.arange(w) + 0.5, rows)
        dist, bear = camera.ground_points_from_pixels(uu, vv)
        lateral = dist * np.sin(bear)
        lateral[~np.isfinite(lateral)] = np.inf
        self.lateral = lateral
        ahead = self.row_forward[:, None]
        self.corridor = (np.abs(lateral) <= half_width_m) & (ahead <= range_m) & np.isfinite(
            ahead)
        self.corridor_pixels = max(1, int(self.corridor.sum()))
        # reference region: the bottom rows up to reference_far_m, across the corridor
        ref_rows = np.flatnonzero(np.isfinite(self.row_forward)
                                  & (self.row_forward <= params.reference_far_m))
        first = min(h - params.reference_min_rows, int(ref_rows.min()) if len(ref_rows) else h)
        self.ref_top = max(self.top, first)
        ref = np.zeros((h, w), bool)
        ref[self.ref_top:] = np.abs(lateral[self.ref_top:]) <= half_width_m + 0.05
        if ref.sum() < 4 * params.reference_min_rows:  # a very narrow view: all of the strip
            ref[self.ref_top:] = True
        self.reference = ref
        # the run test: from row v up to the row whose floor lies x * H / (H - h) ahead
        if params.min_height_m < lens_h:
            target = fwd * (lens_h / (lens_h - params.min_height_m))
        else:
            target = np.full(h, np.inf)
        # x decreases down the image: the rows whose floor is within the target form a
        # suffix top + k.. of the floor rows; beyond the horizon's row: one row above it
        # (rows above the horizon count as not floor)
        k = np.searchsorted(-fwd[self.top:], -target, side="left")
        run_top = np.where(k > 0, self.top + k, self.top - 1)
        run_top = np.minimum(run_top, np.arange(h) - (params.min_run_rows - 1))
        run_top = np.clip(run_top, 0, h - 1)
        self.run_top = run_top
        self.run_len = (np.arange(h) - run_top + 1).astype(np.float64)


class FreeSpaceChecker:
    """`check(image) -> FreeSpaceResult` for the path corridor ahead (see the module doc).

    `half_width_m`: the corridor's half width (the path test's: robot radius + margin);
    `range_m`: how far ahead of the lens it looks. Not thread-safe: one checker per camera
    (it keeps the floor model between frames when `online`).
    """

    def __init__(self, camera: CameraConfig, half_width_m: float, range_m: float, *,
                 params: FreeSpaceParams | None = None, online: bool = True) -> None:
        if half_width_m <= 0 or range_m <= 0:
            raise ValueError("FreeSpaceChecker: half_width_m and range_m must be > 0")
        self.params = params if params is not None else FreeSpaceParams()
        self.camera_config = camera
        self.half_width_m = half_width_m
        self.range_m = range_m
        self.online = online
        p = self.params
        self.shape = (p.chroma_bins, p.chroma_bins, p.intensity_bins)
        self._lo, self._hi = 2.0, 8.0  # log2(brightness + 4): 0 -> 2, 255 -> 8
        # chromaticity bins within grey_chroma of grey (r = g = 1/3)
        centres = (np.arange(p.chroma_bins) + 0.5) / p.chroma_bins
        dr = centres[:, None] - 1.0 / 3.0
        dg = centres[None, :] - 1.0 / 3.0
        self._grey = np.hypot(dr, dg) <= p.grey_chroma
        self._geometry: dict[tuple[int, int], _Geometry] = {}
        self._model: np.ndarray | None = None  # normalised histogram
        self._support: np.ndarray | None = None  # flat bool per bin: floor
        self._mismatched = 0
        self._updates = 0
        self.frames = 0

    # ------------------------------------------------------------------ state

    def reset(self) -> None:
        """Forget the floor model (the next frame learns it afresh)."""
        self._model = None
        self._support = None
        self._mismatched = 0

    def _geometry_for(self, width: int, height: int) -> _Geometry:
        p = self.params
        ww = min(p.work_width, width)
        wh = max(8, int(round(height * ww / width)))
        geo = self._geometry.get((ww, wh))
        if geo is None:
            base = CameraModel(self.camera_config)
            geo = _Geometry(base.with_image_size(ww, wh), self.half_width_m, self.range_m, p)
            self._geometry[(ww, wh)] = geo
        return geo

    # ------------------------------------------------------------------ appearance

    def _bins(self, small: np.ndarray) -> np.ndarray:
        """Flat histogram bin of every pixel of a BGR float32 image."""
        p = self.params
        b, g, r = small[..., 0], small[..., 1], small[..., 2]
        # a small constant keeps the chromaticity of dark pixels from jumping about
        s = b + g + r + 12.0
        cr = np.minimum((r + 4.0) / s * p.chroma_bins, p.chroma_bins - 1).astype(np.int32)
        cg = np.minimum((g + 4.0) / s * p.chroma_bins, p.chroma_bins - 1).astype(np.int32)
        li = np.log2(s * (1.0 / 3.0))  # 4 .. 259 -> 2 .. 8
        ib = np.clip((li - self._lo) * (p.intensity_bins / (self._hi - self._lo)), 0,
                     p.intensity_bins - 1).astype(np.int32)
        return (cr * p.chroma_bins + cg) * p.intensity_bins + ib

    def _histogram(self, bins: np.ndarray) -> np.ndarray:
        n = int(np.prod(self.shape))
        hist = np.bincount(bins.ravel(), minlength=n).astype(np.float32)
        return hist / np.float32(max(1.0, float(hist.sum())))

    def _support_of(self, hist: np.ndarray) -> np.ndarray:
        """Floor bins of a normalised histogram (see the module doc)."""
        p = self.params
        h: np.ndarray = hist.reshape(self.shape).astype(np.float32)
        # mixtures of the floor's main colours (a texture seen from afar, a line's edge)
        modes = np.flatnonzero(hist >= p.mode_fraction)
        if 1 < len(modes):
            modes = modes[np.argsort(hist[modes])[::-1][:p.max_modes]]
            coords = np.stack(np.unravel_index(modes, self.shape), axis=1).astype(np.float64)
            i, j = np.triu_indices(len(modes), 1)
            t = np.linspace(0.0, 1.0, 16)[None, :, None]
            pts = coords[i][:, None, :] * (1 - t) + coords[j][:, None, :] * t
            idx = np.rint(pts.reshape(-1, 3)).astype(np.int64)
            np.add.at(h, (idx[:, 0], idx[:, 1], idx[:, 2]), np.float32(p.bin_fraction))
        # a 3x3x3 box sum (a kernel density estimate; also the one-bin tolerance): the two
        # chromaticity axes by OpenCV (brightness bins as channels), then brightness
        h = np.asarray(cv2.boxFilter(h, -1, (3, 3), normalize=False,
                                     borderType=cv2.BORDER_CONSTANT), np.float32)
        box = h.copy()
        box[:, :, 1:] = box[:, :, 1:] + h[:, :, :-1]
        box[:, :, :-1] = box[:, :, :-1] + h[:, :, 1:]
        core = box >= p.bin_fraction
        step = (self._hi - self._lo) / p.intensity_bins  # log2 units per bin
        down = int(math.ceil(-math.log2(p.shadow_min) / step - 1e-9))
        grey_down = min(down, int(math.ceil(-math.log2(p.grey_shadow_min) / step - 1e-9)))
        up = int(math.ceil(math.log2(p.brighter_max) / step - 1e-9))
        # shadows darken the floor's typical brightness, not its darkest specks: only bins
        # at or above the reference's lower quartile of brightness cast them; a grey
        # floor's shadow looks like a grey thing, so grey bins cast shallower ones
        levels = hist.reshape(self.shape).sum(axis=(0, 1))
        quartile = int(np.searchsorted(np.cumsum(levels), 0.25))
        lit = core.copy()
        lit[:, :, :quartile] = False
        out = core.copy()
        colour = ~self._grey[:, :, None]
        for k in range(1, down + 1):  # out[i - k] |= lit[i]
            if k <= grey_down:
                out[:, :, :-k] |= lit[:, :, k:]
            else:
                out[:, :, :-k] |= lit[:, :, k:] & colour
        for k in range(1, up + 1):  # out[i + k] |= core[i]
            out[:, :, k:] |= core[:, :, :-k]
        return out.ravel()

    # ------------------------------------------------------------------ check

    def check(self, image: np.ndarray, range_m: float | None = None) -> FreeSpaceResult:
        """The nearest non-floor in the path corridor of one BGR frame (HxWx3 uint8),
        looking `range_m` ahead of the lens (at most the checker's range; None: all of it,
        e.g. less when a known wall stands nearer)."""
        if image.ndim != 3 or image.shape[2] != 3:
            raise ValueError(f"FreeSpaceChecker: expected an HxWx3 BGR image, got {image.shape}")
        self.frames += 1
        limit = self.range_m if range_m is None else max(0.0, min(self.range_m, range_m))
        if limit <= self.params.reference_far_m:
            # a known wall stands in the reference strip: nothing to learn, nothing to see
            return FreeSpaceResult(None, None, 1.0, 1.0, limit)
        geo = self._geometry_for(image.shape[1], image.shape[0])
        if geo.ref_top >= geo.height:  # a camera that looks above the floor
            return FreeSpaceResult(None, None, 1.0, 1.0, limit)
        small = cv2.resize(image, (geo.width, geo.height), interpolation=cv2.INTER_AREA)
        top = geo.top
        bins = self._bins(small[top:].astype(np.float32))
        agreement = self._learn(bins[geo.reference[top:]])
        assert self._support is not None
        not_floor = ~self._support[bins]  # rows top.. of the work image
        return self._nearest(geo, not_floor, agreement, limit)

    def _learn(self, ref_bins: np.ndarray) -> float:
        """Update the floor model from the reference region; the share of it that agreed."""
        p = self.params
        hist = self._histogram(ref_bins)
        if self._model is None or not self.online:
            self._model, self._support = hist, self._support_of(hist)
            self._mismatched = 0
            return 1.0
        assert self._support is not None
        agreement = float(self._support[ref_bins].mean()) if len(ref_bins) else 1.0
        if agreement >= p.agree_fraction:
            self._model = (1.0 - p.learn_rate) * self._model + p.learn_rate * hist
            self._updates += 1
            if self._updates % p.rebuild_every == 0:
                self._support = self._support_of(self._model)
            self._mismatched = 0
        elif agreement <= p.relearn_below:
            self._mismatched += 1
            if self._mismatched >= p.relearn_after:  # a new floor: learn it
                self._model, self._support = hist, self._support_of(hist)
                self._mismatched = 0
        else:
            self._mismatched = 0
        return agreement

    def _nearest(self, geo: _Geometry, not_floor: np.ndarray, agreement: float,
                 range_m: float) -> FreeSpaceResult:
        p = self.params
        top, h, w = geo.top, geo.height, geo.width
        # cumulative not-floor count up each column; rows above the horizon count as not floor
        cs = np.zeros((h - top + 1, w), np.int32)
        np.cumsum(not_floor, axis=0, out=cs[1:])
        rows = np.arange(top, h)
        run_top = geo.run_top[top:]
        above = np.maximum(0, top - run_top)  # rows of the run above the horizon
        start = np.maximum(run_top, top) - top
        counts = cs[rows - top + 1] - cs[start] + above[:, None]
        enough = counts >= (p.run_fraction * geo.run_len[top:])[:, None]
        corridor = geo.corridor[top:]
        starts_anywhere = not_floor & enough
        starts = starts_anywhere & corridor
        floor_fraction = 1.0 - float((not_floor & corridor).sum()) / geo.corridor_pixels
        # nearest start per column: the lowest row
        lowest = np.where(starts, rows[:, None], -1).max(axis=0)
        dist = np.where(lowest >= 0, geo.row_forward[np.maximum(lowest, 0)], np.inf)
        if p.min_width_px > 1:
            # all of min_width_px adjacent columns stopped: the farthest of them (max filter
            # over the window), then the nearest window
            windows = np.lib.stride_tricks.sliding_window_view(dist, p.min_width_px)
            window_far = windows.max(axis=1)
        else:
            window_far = dist
        best = float(window_far.min()) if len(window_far) else math.inf
        if not math.isfinite(best) or best > range_m:
            return FreeSpaceResult(None, None, floor_fraction, agreement, range_m)
        return FreeSpaceResult(best, self._span(geo, starts_anywhere, lowest, dist, best),
                               floor_fraction, agreement, range_m)

    @staticmethod
    def _span(geo: _Geometry, starts_anywhere: np.ndarray, lowest: np.ndarray,
              dist: np.ndarray, best: float) -> tuple[float, float]:
        """(right, left) lateral offsets of what stops the floor at `best`: the stopped
        corridor columns there, widened along the image row while the same thing goes on
        beyond the corridor (a box half in the path is reported whole, as the detector
        reports it)."""
        cols = np.flatnonzero(dist <= best + 0.1)
        row = int(lowest[cols].max())  # the nearest of them (rows from the image top)
        band: np.ndarray = np.asarray(
            starts_anywhere[max(0, row - geo.top - 2):row - geo.top + 3].any(axis=0))
        band[cols] = True
        lo, hi = int(cols.min()), int(cols.max())
        while lo > 0 and band[lo - 1]:
            lo -= 1
        while hi < len(band) - 1 and band[hi + 1]:
            hi += 1
        lat = geo.lateral[row, [lo, hi]]
        lat = lat[np.isfinite(lat)]
        if not len(lat):
            return (0.0, 0.0)
        return (float(lat.min()), float(lat.max()))
