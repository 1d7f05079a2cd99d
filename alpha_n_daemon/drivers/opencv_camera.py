"""The robot's camera through OpenCV: a device index, a V4L2 path, a video file or a
GStreamer pipeline, always handing out the newest frame.

A capture thread keeps reading frames and keeps only the latest one. `read()` waits for a
frame it has not handed out before and returns it, so a detector that takes 150 ms per frame
works on a frame at most one camera period old rather than on the oldest frame of a queue
(V4L2 and GStreamer buffer several frames; reading them in turn would make every result
stale by the depth of the queue). `read_latest()` also says how old the frame is and how
many frames were skipped.

Failures are `DriverError`s, never hangs:
- the source cannot be opened (no such device or file, no GStreamer in this OpenCV):
  `DeviceMissingError`;
- no new frame within `read_timeout_s` (unplugged, hung USB): the session is abandoned;
- the stream ends (end of a video file, device gone): the session is closed.
The next `read()` after a failure opens the source again. The camera task calls `read()`
with back-off, so reconnecting is paced by the task, not by a loop in here.

Threads: `read()`/`read_latest()`/`close()` are meant for one caller thread (the camera's
worker); the capture thread is private. A capture thread stuck inside a blocking
`VideoCapture.read()` is never touched from outside (releasing a capture under a blocked
read is not safe in OpenCV): it is told to stop and releases its capture itself when the read
returns; it is a daemon thread, so a hung one cannot keep the process alive.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache
from typing import TYPE_CHECKING, Protocol

import cv2
import numpy as np
import structlog

from alpha_n_daemon.drivers.base import Camera, DeviceMissingError, DriverError

if TYPE_CHECKING:
    from alpha_n_daemon.perception.camera_section import CameraSection

log = structlog.get_logger("camera.opencv")

_APIS = {
    "any": cv2.CAP_ANY,
    "v4l2": cv2.CAP_V4L2,
    "gstreamer": cv2.CAP_GSTREAMER,
    "ffmpeg": cv2.CAP_FFMPEG,
}
#: a video file that does not say its frame rate plays at this rate
DEFAULT_FILE_FPS = 30.0


class CaptureLike(Protocol):
    """The part of `cv2.VideoCapture` the driver uses (tests pass a fake)."""

    def isOpened(self) -> bool: ...

    def read(self) -> tuple[bool, np.ndarray | None]: ...

    def set(self, prop_id: int, value: float) -> bool: ...

    def get(self, prop_id: int) -> float: ...

    def release(self) -> None: ...


#: (source, OpenCV API preference) -> an unopened-or-opened capture
CaptureFactory = Callable[[int | str, int], CaptureLike]


def _opencv_capture(source: int | str, api: int) -> CaptureLike:
    return cv2.VideoCapture(source, api)


@dataclass(frozen=True, slots=True)
class SourceKind:
    """What a `source` names, and how to open it."""

    kind: str  # "index" | "device" | "pipeline" | "file"
    target: int | str  # what goes to VideoCapture
    api: int

    @property
    def is_live(self) -> bool:
        return self.kind != "file"


def classify_source(source: int | str, capture_api: str = "auto") -> SourceKind:
    """Decide what `source` is: a device index (int or all digits), a device path
    (/dev/...), a GStreamer pipeline (contains '!') or else a video file."""
    kind: str
    target: int | str
    if isinstance(source, int) or (isinstance(source, str) and source.strip().isdigit()):
        kind, target = "index", int(source)
    elif source.startswith("/dev/"):
        kind, target = "device", source
    elif "!" in source:
        kind, target = "pipeline", source
    else:
        kind, target = "file", source
    if capture_api != "auto":
        if capture_api not in _APIS:
            raise ValueError(f"camera: unknown capture_api {capture_api!r}")
        return SourceKind(kind, target, _APIS[capture_api])
    api = {"device": cv2.CAP_V4L2, "pipeline": cv2.CAP_GSTREAMER}.get(kind, cv2.CAP_ANY)
    return SourceKind(kind, target, api)


@lru_cache(maxsize=1)
def opencv_has_gstreamer() -> bool:
    for line in cv2.getBuildInformation().splitlines():
        if line.strip().startswith("GStreamer:"):
            return "YES" in line
    return False


@dataclass(frozen=True, slots=True, eq=False)
class LatestFrame:
    """A frame as handed out: the image, how old it was when handed out, and counters."""

    image: np.ndarray  # HxWx3 uint8 BGR
    age_s: float  # from the capture thread receiving it to read_latest() returning it
    seq: int  # frames received since the camera was created (over all reconnects)
    skipped: int  # frames received but never handed out since the previous read


@dataclass
class CameraStats:
    opens: int = 0  # successful opens (the first one and every reconnect)
    open_failures: int = 0
    frames_received: int = 0  # by the capture threads
    frames_returned: int = 0  # by read()
    frames_skipped: int = 0  # received, overwritten by a newer one before anyone read them
    timeouts: int = 0
    stream_ends: int = 0


class _CaptureSession:
    """One opened capture and the thread that drains it, keeping only the newest frame."""

    def __init__(self, cap: CaptureLike, label: str, pace_s: float | None,
                 on_frame: Callable[[], None]):
        self._cap = cap
        self._label = label
        self._pace_s = pace_s
        self._on_frame = on_frame
        self._cond = threading.Condition()
        self._image: np.ndarray | None = None
        self._stamp = 0.0
        self.seq = 0  # frames received in this session
        self.error: str | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"alpha-n-capture-{label}",
                                        daemon=True)
        self._thread.start()

    def _run(self) -> None:
        due = time.monotonic()
        try:
            while not self._stop.is_set():
                ok, image = self._cap.read()
                if self._stop.is_set():
                    break
                if not ok or image is None:
                    self._end("the stream ended (end of file, or the device stopped)")
                    break
                with self._cond:
                    self._image = image
                    self._stamp = time.monotonic()
                    self.seq += 1
                    self._cond.notify_all()
                self._on_frame()
                if self._pace_s is not None:
                    # A file has no sensor clock: play it at its frame rate, like a camera.
                    due = max(due + self._pace_s, time.monotonic() - self._pace_s)
                    self._stop.wait(max(0.0, due - time.monotonic()))
        except Exception as exc:  # noqa: BLE001 - any backend failure ends the session
            self._end(f"capture failed: {type(exc).__name__}: {exc}")
        finally:
            _release(self._cap, self._label)

    def _end(self, why: str) -> None:
        with self._cond:
            self.error = why
            self._cond.notify_all()

    def wait_newer(self, after_seq: int, timeout_s: float) -> tuple[np.ndarray, float, int] | None:
        """(image, monotonic stamp, seq) of the newest frame with seq > after_seq; None on
        timeout. Raises DriverError when the stream has ended."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while self.seq <= after_seq:
                if self.error is not None:
                    raise DriverError(f"camera {self._label}: {self.error}")
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self._cond.wait(left)
            assert self._image is not None
            return self._image, self._stamp, self.seq

    def stop(self, join_s: float = 0.0) -> None:
        self._stop.set()
        if join_s > 0:
            self._thread.join(join_s)


class OpenCvCamera(Camera):
    """A camera behind `cv2.VideoCapture`, read newest-frame-first (see the module doc).

    Opening is lazy: the first `read()` opens the source, so a daemon whose camera is
    unplugged at boot still starts (and reports the path as unknown until it is back).
    """

    def __init__(
        self,
        source: int | str,
        *,
        capture_api: str = "auto",
        width: int | None = None,
        height: int | None = None,
        fps: float | None = None,
        read_timeout_s: float = 1.0,
        first_frame_timeout_s: float = 5.0,
        capture_factory: CaptureFactory | None = None,
    ):
        self.source = classify_source(source, capture_api)
        self.label = repr(source) if isinstance(source, str) else f"#{source}"
        self.width = width
        self.height = height
        self.fps = fps
        self.read_timeout_s = read_timeout_s
        self.first_frame_timeout_s = first_frame_timeout_s
        self._factory = capture_factory or _opencv_capture
        self.stats = CameraStats()
        self._stats_lock = threading.Lock()
        self._session: _CaptureSession | None = None
        self._seq_base = 0  # frames received in earlier sessions
        self._last_seq = 0  # session-local seq of the last frame handed out
        self._closed = False

    @classmethod
    def from_config(cls, section: CameraSection,
                    capture_factory: CaptureFactory | None = None) -> OpenCvCamera:
        return cls(section.source, capture_api=section.capture_api,
                   width=section.image_width, height=section.image_height, fps=section.fps,
                   read_timeout_s=section.read_timeout_s,
                   first_frame_timeout_s=section.first_frame_timeout_s,
                   capture_factory=capture_factory)

    # ------------------------------------------------------------------ Camera

    def read(self) -> np.ndarray:
        return self.read_latest().image

    def read_latest(self) -> LatestFrame:
        """The newest frame not handed out before (waits for one). Raises DriverError."""
        if self._closed:
            raise DriverError(f"camera {self.label}: closed")
        # A session that ended keeps its error until a read has reported it: the end of a
        # stream is always seen as one failed read before the source is opened again.
        session = self._session if self._session is not None else self._open()
        first = self._last_seq == 0
        timeout = self.first_frame_timeout_s if first else self.read_timeout_s
        try:
            got = session.wait_newer(self._last_seq, timeout)
        except DriverError:
            self._drop_session()
            with self._stats_lock:
                self.stats.stream_ends += 1
            raise
        if got is None:
            self._drop_session()
            with self._stats_lock:
                self.stats.timeouts += 1
            raise DriverError(
                f"camera {self.label}: no frame for {timeout:.1f} s "
                f"({'did not start' if first else 'unplugged or hung?'})")
        image, stamp, seq = got
        skipped = seq - self._last_seq - 1
        self._last_seq = seq
        with self._stats_lock:
            self.stats.frames_returned += 1
            self.stats.frames_skipped += skipped
        return LatestFrame(_as_bgr(image, self.label), time.monotonic() - stamp,
                           self._seq_base + seq, skipped)

    def close(self) -> None:
        self._closed = True
        self._drop_session(join_s=1.0)

    # ------------------------------------------------------------------ sessions

    def _open(self) -> _CaptureSession:
        self._drop_session()
        src = self.source
        try:
            cap = self._factory(src.target, src.api)
        except Exception as exc:  # cv2.error and the like: say which source failed
            with self._stats_lock:
                self.stats.open_failures += 1
            raise DeviceMissingError(f"camera {self.label}: cannot open ({exc})") from exc
        if not cap.isOpened():
            _release(cap, self.label)
            with self._stats_lock:
                self.stats.open_failures += 1
            raise DeviceMissingError(f"camera {self.label}: cannot open ({self._why_not_open()})")
        if src.is_live:
            # Ask the driver to queue as little as it can; the capture thread drains the rest.
            cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)
            if src.kind != "pipeline":  # a pipeline fixes its caps itself
                if self.width is not None:
                    cap.set(cv2.CAP_PROP_FRAME_WIDTH, float(self.width))
                if self.height is not None:
                    cap.set(cv2.CAP_PROP_FRAME_HEIGHT, float(self.height))
                if self.fps is not None:
                    cap.set(cv2.CAP_PROP_FPS, float(self.fps))
            pace = None
        else:
            recorded = cap.get(cv2.CAP_PROP_FPS)
            rate = self.fps or (recorded if 0 < recorded < 1000 else DEFAULT_FILE_FPS)
            pace = 1.0 / rate
        with self._stats_lock:
            self.stats.opens += 1
        log.info("camera_opened", source=self.label, kind=src.kind, opens=self.stats.opens,
                 width=int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)),
                 height=int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)),
                 fps=round(float(cap.get(cv2.CAP_PROP_FPS)), 1))
        self._last_seq = 0
        self._session = _CaptureSession(cap, self.label, pace, self._count_frame)
        return self._session

    def _drop_session(self, join_s: float = 0.0) -> None:
        session, self._session = self._session, None
        if session is not None:
            self._seq_base += session.seq
            session.stop(join_s)

    def _count_frame(self) -> None:
        with self._stats_lock:
            self.stats.frames_received += 1

    def _why_not_open(self) -> str:
        src = self.source
        if src.kind == "file" and not os.path.exists(str(src.target)):
            return "no such file"
        if src.kind == "device" and not os.path.exists(str(src.target)):
            return "no such device (unplugged? or hidden by systemd's PrivateDevices)"
        if src.kind == "index" and not os.path.exists(f"/dev/video{src.target}"):
            return f"no /dev/video{src.target} (camera unplugged or not enabled?)"
        if src.api == cv2.CAP_GSTREAMER and not opencv_has_gstreamer():
            return "this OpenCV build has no GStreamer support"
        return "the backend refused it (busy, wrong format, or not a video)"


def _release(cap: CaptureLike, label: str) -> None:
    """Release a capture, best effort: a device that is already gone may fail to."""
    try:
        cap.release()
    except Exception as exc:  # noqa: BLE001 - nothing more can be done with a dead device
        log.debug("camera_release_failed", source=label, error=str(exc))


def _as_bgr(image: np.ndarray, label: str) -> np.ndarray:
    """HxWx3 uint8 BGR whatever the source delivered (grey, BGRA)."""
    if image.dtype != np.uint8:
        raise DriverError(f"camera {label}: frames are {image.dtype}, expected uint8")
    if image.ndim == 2:
        return cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    if image.ndim == 3 and image.shape[2] == 3:
        return image
    if image.ndim == 3 and image.shape[2] == 4:
        return cv2.cvtColor(image, cv2.COLOR_BGRA2BGR)
    raise DriverError(f"camera {label}: unexpected frame shape {image.shape}")
