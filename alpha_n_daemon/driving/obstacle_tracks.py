"""Velocity tracks of the remembered obstacles: where a mover is going, and how sure that is.

The obstacle memory (navigation/obstacle_memory.py) already keeps a velocity per remembered
obstacle, tuned for the local planner: the slope of the last `velocity_window_s` (1 s) of
sightings, coasting an unseen mover for `velocity_hold_s` (2 s) and then freezing it. That
is right for a 2 s rollout but too little for deciding to give way to a person walking
towards the robot: at 4 m the detector's range noise makes a 1 s slope wander by about
0.1 m/s (a box can look like it walks), and a person who has walked past the robot out of
the camera's view is frozen beside it, for ever in the way.

`ObstacleTracker` follows the same remembered obstacles (fed after each camera report) and
fits each one's raw sightings of the last `TRACK_WINDOW_S` by least squares: a velocity, its
standard error from the fit's residuals (so "walking towards me" can be a confident
statement rather than a threshold on noise), and a constant-velocity prediction that keeps
going while the obstacle is out of view (up to `MAX_COAST_S`). `CorridorTrack` is a track
in a corridor's frame (distance along the centre line, offset to its left).

Pure: no clock reads, times are the caller's.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass, field

from alpha_n_daemon.driving.follower import Segment
from alpha_n_daemon.navigation.obstacle_memory import RememberedObstacle

#: the velocity is fitted to the sightings of this last stretch of time
TRACK_WINDOW_S = 2.0
#: ... once they span at least this long and number at least MIN_SAMPLES
MIN_SPAN_S = 0.5
MIN_SAMPLES = 5
#: a gap between sightings longer than this starts the track afresh
STALE_GAP_S = 2.0
#: an unseen track is predicted along its velocity at most this long after its last sighting
MAX_COAST_S = 10.0
#: fitted speeds are clipped here (a person, not a car)
MAX_SPEED_MPS = 2.0


@dataclass(frozen=True, slots=True)
class Track:
    """One remembered obstacle's motion, as fitted at its last sighting `t_ref`."""

    key: int  # stable while the memory remembers the obstacle
    x: float  # fitted position at t_ref (map frame)
    y: float
    radius: float
    vx: float
    vy: float
    #: standard error of the fitted velocity (the larger axis); inf while too few sightings
    sigma_v: float
    t_ref: float
    span_s: float  # time covered by the fitted sightings
    samples: int

    @property
    def speed(self) -> float:
        return math.hypot(self.vx, self.vy)

    @property
    def fitted(self) -> bool:
        """True once there are enough sightings for a velocity."""
        return math.isfinite(self.sigma_v)

    def position_at(self, t: float) -> tuple[float, float]:
        """Constant-velocity prediction (held at MAX_COAST_S after the last sighting)."""
        dt = min(max(t - self.t_ref, 0.0), MAX_COAST_S)
        return self.x + self.vx * dt, self.y + self.vy * dt


@dataclass(frozen=True, slots=True)
class CorridorTrack:
    """A track predicted to time t, in a corridor's frame."""

    key: int
    along: float  # along the centre line from its start
    lateral: float  # offset to the left of the centre line
    radius: float
    v_along: float
    v_lateral: float
    sigma_v: float
    fitted: bool

    @property
    def speed(self) -> float:
        return math.hypot(self.v_along, self.v_lateral)


def in_corridor(track: Track, segment: Segment, t: float) -> CorridorTrack:
    """The track predicted to time t, in the frame of `segment`."""
    x, y = track.position_at(t)
    ux, uy = math.cos(segment.heading), math.sin(segment.heading)
    dx, dy = x - segment.x0, y - segment.y0
    return CorridorTrack(
        key=track.key,
        along=dx * ux + dy * uy,
        lateral=-dx * uy + dy * ux,
        radius=track.radius,
        v_along=track.vx * ux + track.vy * uy,
        v_lateral=-track.vx * uy + track.vy * ux,
        sigma_v=track.sigma_v,
        fitted=track.fitted,
    )


@dataclass
class _Record:
    item: RememberedObstacle  # held, so its id() cannot be reused while the record lives
    samples: deque[tuple[float, float, float]] = field(default_factory=deque)  # (t, x, y)
    ignored_at: float | None = None  # last_seen when it was set aside (see `ignore`)


class ObstacleTracker:
    """Tracks of the memory's obstacles; call `update` with the memory's items after each
    camera report has been folded in."""

    def __init__(self, window_s: float = TRACK_WINDOW_S) -> None:
        if window_s <= 0.0:
            raise ValueError(f"window_s must be > 0, got {window_s}")
        self.window_s = window_s
        self._records: dict[int, _Record] = {}

    def __len__(self) -> int:
        return len(self._records)

    def clear(self) -> None:
        self._records.clear()

    def update(self, items: Iterable[RememberedObstacle]) -> None:
        """Take each item's newest raw sighting (once); forget items no longer remembered."""
        live: dict[int, _Record] = {}
        for item in items:
            key = id(item)
            rec = self._records.get(key)
            if rec is None or rec.item is not item:
                rec = _Record(item)
            live[key] = rec
            if not item.trail:
                continue
            t, x, y = item.trail[-1]
            if rec.samples and t <= rec.samples[-1][0]:
                continue  # nothing new
            if rec.samples and t - rec.samples[-1][0] > STALE_GAP_S:
                rec.samples.clear()
            rec.samples.append((t, x, y))
            while rec.samples and t - rec.samples[0][0] > self.window_s:
                rec.samples.popleft()
        self._records = live

    def tracks(self, *, include_ignored: bool = False) -> list[Track]:
        out = []
        for key, rec in self._records.items():
            if rec.samples and (include_ignored or not self.is_ignored(key)):
                out.append(_fit(key, rec))
        return out

    def ignore(self, key: int) -> None:
        """Set a track aside (a person predicted to have walked past, out of view) until the
        camera sees it again."""
        rec = self._records.get(key)
        if rec is not None:
            rec.ignored_at = rec.item.last_seen

    def is_ignored(self, key: int) -> bool:
        rec = self._records.get(key)
        return (rec is not None and rec.ignored_at is not None
                and rec.item.last_seen <= rec.ignored_at)

    def ignored_items(self) -> list[RememberedObstacle]:
        return [rec.item for key, rec in self._records.items() if self.is_ignored(key)]


def _fit(key: int, rec: _Record) -> Track:
    """Least-squares line through the samples: position at the last one, velocity, and the
    velocity's standard error from the residuals."""
    item, samples = rec.item, rec.samples
    t_ref, x_last, y_last = samples[-1]
    n = len(samples)
    span = t_ref - samples[0][0]
    if n < MIN_SAMPLES or span < MIN_SPAN_S:
        return Track(key, x_last, y_last, item.radius, 0.0, 0.0, math.inf, t_ref, span, n)
    t_mean = sum(s[0] for s in samples) / n
    x_mean = sum(s[1] for s in samples) / n
    y_mean = sum(s[2] for s in samples) / n
    stt = sum((s[0] - t_mean) ** 2 for s in samples)
    vx = sum((s[0] - t_mean) * (s[1] - x_mean) for s in samples) / stt
    vy = sum((s[0] - t_mean) * (s[2] - y_mean) for s in samples) / stt
    x = x_mean + vx * (t_ref - t_mean)
    y = y_mean + vy * (t_ref - t_mean)
    rx = sum((s[1] - x_mean - vx * (s[0] - t_mean)) ** 2 for s in samples)
    ry = sum((s[2] - y_mean - vy * (s[0] - t_mean)) ** 2 for s in samples)
    sigma = math.sqrt(max(rx, ry) / (n - 2) / stt)
    speed = math.hypot(vx, vy)
    if speed > MAX_SPEED_MPS:
        vx, vy = vx * MAX_SPEED_MPS / speed, vy * MAX_SPEED_MPS / speed
    return Track(key, x, y, item.radius, vx, vy, sigma, t_ref, span, n)
