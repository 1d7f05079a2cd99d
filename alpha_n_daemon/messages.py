"""Messages the tasks exchange over the bus: frozen, typed, timestamped on the loop clock."""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class Pose:
    """Robot pose in the map's world frame (x east, y north, theta CCW from east)."""

    x: float
    y: float
    theta: float
    t: float
    #: the estimate's covariance (xx, xy, yy, x-theta, y-theta, theta-theta), m and rad;
    #: None where nobody estimated one (a pose given, not measured)
    cov: tuple[float, float, float, float, float, float] | None = None
    #: odometry path length driven since start-up (absolute), m
    travelled_m: float = 0.0
    #: the second likeliest pose hypothesis (x, y, theta) while one is still in the running
    #: (localization/hypotheses.py): the pose is then ambiguous between the two
    rival: tuple[float, float, float] | None = None

    def distance_to(self, x: float, y: float) -> float:
        return math.hypot(x - self.x, y - self.y)

    def sigma_along(self, heading: float) -> float:
        """Standard deviation of the position along `heading` (0 without a covariance)."""
        if self.cov is None:
            return 0.0
        xx, xy, yy = self.cov[:3]
        c, s = math.cos(heading), math.sin(heading)
        return math.sqrt(max(0.0, xx * c * c + 2 * xy * c * s + yy * s * s))

    def sigma_max(self) -> float:
        """Standard deviation of the position along its most uncertain direction."""
        if self.cov is None:
            return 0.0
        xx, xy, yy = self.cov[:3]
        mean, half = 0.5 * (xx + yy), math.hypot(0.5 * (xx - yy), xy)
        return math.sqrt(max(0.0, mean + half))

    @property
    def sigma_theta(self) -> float:
        return 0.0 if self.cov is None else math.sqrt(max(0.0, self.cov[5]))


@dataclass(frozen=True, slots=True)
class WheelCommand:
    """Target wheel speeds from the executor; `issued_at` lets the speed loop spot stale ones."""

    left_rpm: float
    right_rpm: float
    issued_at: float


@dataclass(frozen=True, slots=True)
class WheelState:
    """What the speed loop measured and drove in one period."""

    left_rpm: float
    right_rpm: float
    left_duty: float
    right_duty: float
    left_counts: int
    right_counts: int
    t: float


@dataclass(frozen=True, slots=True)
class GyroState:
    """The gyro's rate integrated since start-up (radians, CCW, bias and scale error
    included: the pose filter removes them), and when it was last sampled."""

    angle_rad: float
    rate_rps: float
    t: float


@dataclass(frozen=True, slots=True)
class TagEvent:
    """A tag read by the RFID task and decoded (node id, optional Table 1 code)."""

    uid: str  # hex, upper case
    node_id: str
    code: str | None
    t: float


@dataclass(frozen=True, slots=True)
class TagPass:
    """A tag has left the reader's field: when it came in and when it went out.

    Each boundary is known to lie between two polls: it entered after `before_t` (the last
    poll that did not see it; None when it was already in the field at the first poll, e.g.
    the robot started on it) and by `first_t`; it left after `last_t` and by `gone_t` (the
    first poll that no longer saw it). The localizer turns the two boundary points into a
    position fix (localization/tag_pass.py)."""

    uid: str
    node_id: str
    before_t: float | None
    first_t: float
    last_t: float
    gone_t: float


class PathState(str, enum.Enum):
    CLEAR = "clear"
    BLOCKED = "blocked"
    UNKNOWN = "unknown"  # no fresh detector result: treated as blocked


@dataclass(frozen=True, slots=True)
class Sighting:
    """One detected obstacle in the robot frame: bearing CCW from straight ahead."""

    cls: str
    score: float
    bearing_rad: float
    distance_m: float  # ground distance from the camera to the obstacle's near edge
    width_m: float  # across the line of sight
    #: (right, left) lateral offsets of its sides from the robot's centre line, metres,
    #: when the source knows them better than centre +/- width / 2 (the detector: a box's
    #: side edges show the far corners, see `CameraModel.lateral_behind`)
    lateral_span_m: tuple[float, float] | None = None


@dataclass(frozen=True, slots=True)
class SourceVerdict:
    """What one source (the detector, the free-space check) said about the path in a frame:
    blocked within the stop distance or not, the forward distance from the lens to its
    nearest obstacle in the path (None: none), and that obstacle's class."""

    source: str  # "detector" | "free_space"
    state: PathState
    distance_m: float | None
    cls: str | None = None


@dataclass(frozen=True, slots=True)
class ObstacleReport:
    """The camera task's result for one frame: is the path ahead blocked, and by what.

    `state`, `nearest` and `sightings` are the fused result; with the free-space check on,
    `sources` says what each source said and `fusion` how they were joined
    (`[camera] free_space`, perception.path_assessment)."""

    state: PathState
    nearest: Sighting | None
    sightings: tuple[Sighting, ...]
    frame_captured_at: float
    latency_s: float  # inference time
    t: float  # when the report was published
    sources: tuple[SourceVerdict, ...] = ()
    fusion: str = "off"

    def age(self, now: float) -> float:
        return now - self.frame_captured_at


@dataclass(frozen=True, slots=True)
class PoseReset:
    """From the executor to the localizer: a relocation scan read `tag_id`, so the robot is
    on that tag now, whatever the estimate believed."""

    tag_id: str
    t: float


@dataclass(frozen=True, slots=True)
class NodeObservation:
    """A tag read, as the localization task saw it (forwarded to the executor)."""

    tag: TagEvent
    recalibrated: bool
    correction_m: float
    note: str


@dataclass(frozen=True, slots=True)
class Fault:
    source: str
    message: str
    t: float
