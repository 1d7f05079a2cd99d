"""Driver interfaces: the only contract between tasks and hardware.

Each interface names the methods an implementation MUST override (abstract) and the ones it
MAY override (concrete, with a safe default). Drivers are synchronous and may block on their
bus; the tasks call them through a `DeviceWorker` (runtime/workers.py) that runs them on one
thread per device on the robot, or inline in the simulated world.

Threads: a driver's methods are called from its device's worker thread, one call at a time,
with one exception: `MotorDriver.stop()`, which must be safe from ANY thread at any moment,
concurrently with a `set_outputs`/`read_encoders`/`close` running on the worker. The
supervisor and the speed loop call it synchronously on the event loop's thread, because a
stop that queued behind a blocked bus call on the worker would come too late.

Errors: every driver error derives from `DriverError` so a task can tell hardware trouble from
its own bugs; `TransientDriverError` is one the task counts and survives (a garbled frame, an
RFID CRC error), anything else is a fault that stops the robot.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np

if TYPE_CHECKING:
    from alpha_n_daemon.messages import Sighting


class DriverError(Exception):
    """A driver could not do what was asked; the message names the device and the cause."""


class TransientDriverError(DriverError):
    """A failed exchange that the next attempt may well get right (counted, survived)."""


class DeviceMissingError(DriverError):
    """The device does not answer at all (no reader on the bus, serial port absent)."""


# --------------------------------------------------------------------------- motors


@dataclass(frozen=True, slots=True)
class EncoderReading:
    """Cumulative signed encoder counts per wheel, as decoded by the driver.

    `*_counts` grow when the wheel turns forward. One wheel revolution is
    `MotorDriver.counts_per_wheel_rev` counts. `*_edge_interval_s` is the time between the
    wheel's last two counted edges (None when unknown or stale); the speed loop uses it to
    estimate low speeds where few counts fall into one window. `age_s` is how old the counts
    were when returned (a motor board's telemetry arrives late): the speed loop timestamps
    them `now - age_s` on its own clock.
    """

    left_counts: int
    right_counts: int
    left_edge_interval_s: float | None = None
    right_edge_interval_s: float | None = None
    age_s: float = 0.0


class MotorDriver(ABC):
    """Two driven wheels (left, right), each an H-bridge output plus an encoder."""

    #: decoded encoder counts per wheel revolution (e.g. 40 for a 20-slot disc counting
    #: both edges, 4 x lines for a quadrature encoder)
    counts_per_wheel_rev: float

    @abstractmethod
    def set_outputs(self, left: float, right: float) -> None:
        """Drive each wheel with a signed duty in [-1, 1] (positive: forward)."""

    @abstractmethod
    def read_encoders(self) -> EncoderReading:
        """The latest cumulative counts. Raises DriverError when the counts cannot be had."""

    @abstractmethod
    def stop(self) -> None:
        """Both outputs to zero now. Must work from any state, any number of times, and
        must not raise for a link that is already down (best effort, then return).

        Thread-safe: may be called from any thread while another call of this driver runs
        on the worker thread. It must not interleave with a `set_outputs` in progress (take
        the lock that call holds: no half-written pins or frames), and when it returns the
        outputs are zero unless a `set_outputs` that started later has driven them again
        (the speed loop queues a second stop on the worker for that case). After `close()`
        it returns quietly. An exception from it means the stop may not have happened: the
        caller treats it as a fault."""

    def close(self) -> None:
        """Release the hardware; called once at shutdown after stop()."""
        self.stop()


# --------------------------------------------------------------------------- RFID


@dataclass(frozen=True, slots=True)
class TagRead:
    """One successful read of a tag's Alpha-N data block.

    `uid` is the tag's UID (4, 7 or 10 bytes); `block` the raw 16 bytes of the data block,
    decoded by alpha_n_daemon.rfid.payload; `block` is None when the tag answered but its
    data block could not be authenticated/read (a foreign tag).
    """

    uid: bytes
    block: bytes | None


class RfidReader(ABC):
    """A reader that finds a tag in its field and reads the Alpha-N data block."""

    @abstractmethod
    def poll(self) -> TagRead | None:
        """One poll of the field: None when no tag answers. Raises TransientDriverError
        subclasses for collisions, CRC errors, timeouts and NAKs; DeviceMissingError when
        the reader itself does not answer."""

    def close(self) -> None:  # noqa: B027 (optional hook: a reader with nothing to release)
        """Release the bus; antenna off where the device has one."""


# --------------------------------------------------------------------------- camera


@dataclass(frozen=True, slots=True, eq=False)
class Frame:
    """One camera frame: `image` is HxWx3 uint8 BGR (OpenCV's order).

    `captured_at` is on the event loop's clock (virtual time in simulation); `seq` counts
    frames from 0 so a reader can tell how many it skipped.
    """

    image: np.ndarray
    captured_at: float
    seq: int


class Camera(ABC):
    """A source of frames (OpenCV VideoCapture on the robot, the renderer in simulation)."""

    @abstractmethod
    def read(self) -> np.ndarray:
        """Block until the next image (HxWx3 uint8 BGR). Raises DriverError when the camera
        fails or stops delivering frames."""

    def close(self) -> None:  # noqa: B027 (optional hook: a camera with nothing to release)
        """Release the device."""


class ObstacleDetector(Protocol):
    """What the camera task runs on each frame: the Faster R-CNN, or the simulation's
    ground truth. Defined here, with the devices, so the runtime that builds it and the
    task that runs it both depend on this module rather than on each other."""

    def detect(self, image: np.ndarray) -> list[Sighting]: ...
