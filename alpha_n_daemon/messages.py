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

    def distance_to(self, x: float, y: float) -> float:
        return math.hypot(x - self.x, y - self.y)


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
class TagEvent:
    """A tag read by the RFID task and decoded (node id, optional Table 1 code)."""

    uid: str  # hex, upper case
    node_id: str
    code: str | None
    t: float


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
class ObstacleReport:
    """The camera task's result for one frame: is the path ahead blocked, and by what."""

    state: PathState
    nearest: Sighting | None
    sightings: tuple[Sighting, ...]
    frame_captured_at: float
    latency_s: float  # inference time
    t: float  # when the report was published

    def age(self, now: float) -> float:
        return now - self.frame_captured_at


@dataclass(frozen=True, slots=True)
class Fault:
    source: str
    message: str
    t: float
