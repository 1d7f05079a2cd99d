"""The camera task on OpenCV sources: a video file, missing sources, a camera that hangs,
newest-frame capture, and the robot backend's wiring.

The video is rendered by the training-data renderer (a red box 1 m ahead, then an empty
corridor) and written as MJPG/AVI; a colour-threshold "model" finds the box in the decoded
frames, so the whole chain file -> OpenCvCamera -> worker threads -> LiveDetector -> report
runs for real.
"""

from __future__ import annotations

import asyncio
import math
import threading
import time
from dataclasses import dataclass

import cv2
import numpy as np
import pytest

from alpha_n_daemon.detection.camera_model import CameraConfig, CameraModel
from alpha_n_daemon.detection.live_detector import LiveDetector
from alpha_n_daemon.detection.training.synth import Obstacle, Wall, render_view
from alpha_n_daemon.drivers.base import Camera, DeviceMissingError, DriverError
from alpha_n_daemon.drivers.opencv_camera import OpenCvCamera, classify_source
from alpha_n_daemon.messages import PathState
from alpha_n_daemon.runtime.bus import Bus
from alpha_n_daemon.runtime.devices import (
    DeviceSetupError,
    RobotFactories,
    build_robot_devices,
)
from alpha_n_daemon.runtime.virtual_time import VirtualTimeLoop
from alpha_n_daemon.runtime.workers import InlineWorker, ThreadWorker
from alpha_n_daemon.tasks.camera import CameraTask
from tests.sim.harness import config

CAM = CameraConfig()  # Pi camera v2 geometry, 320 x 240, lens over the reference point
CLASSES = ("box", "door")
BOX_AHEAD_M = 1.0  # the red box's near face, ahead of the lens


def _frame(with_box: bool) -> np.ndarray:
    walls = [Wall(-1, 0.6, 10, 0.6), Wall(-1, -0.6, 10, -0.6)]
    obstacles = [Obstacle("box", BOX_AHEAD_M + 0.2, 0.0, size=(0.4, 0.4, 0.3),
                          colour=(30, 30, 220))] if with_box else []
    return render_view(CameraModel(CAM), (0.0, 0.0, 0.0), walls, obstacles).image


@pytest.fixture(scope="module")
def clip(tmp_path_factory) -> tuple[str, int]:
    """An MJPG AVI: 12 frames with the box in the path, then 12 without, at 40 fps."""
    path = str(tmp_path_factory.mktemp("video") / "corridor.avi")
    writer = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*"MJPG"), 40.0, (320, 240))
    assert writer.isOpened()
    blocked, clear = _frame(True), _frame(False)
    for image in [blocked] * 12 + [clear] * 12:
        writer.write(image)
    writer.release()
    return path, 24


@dataclass
class _Dets:
    boxes: np.ndarray
    scores: np.ndarray
    labels: np.ndarray


class RedThingModel:
    """Finds strongly red pixels and calls their bounding box a "box" (label 1)."""

    def detect(self, image):
        b, g, r = (image[..., k].astype(int) for k in range(3))
        rows, cols = np.nonzero((r > 110) & (r > 2 * g) & (r > 2 * b))
        if rows.size < 20:
            return _Dets(np.zeros((0, 4), np.float32), np.zeros(0), np.zeros(0, np.int64))
        box = [cols.min(), rows.min(), cols.max() + 1, rows.max() + 1]
        return _Dets(np.array([box], np.float32), np.array([0.99]), np.array([1]))


def _task(camera, camera_worker, detector, detector_worker, bus, **kw) -> CameraTask:
    args = {"period_s": 0.02, "corridor_half_width_m": 0.2, "stop_distance_m": 1.2,
            "backoff_initial_s": 0.05, "backoff_max_s": 0.2}
    args.update(kw)
    return CameraTask(camera, camera_worker, detector, detector_worker, bus, **args)


async def _collect(bus: Bus, until, timeout_s: float) -> list:
    reports, version = [], 0
    deadline = asyncio.get_running_loop().time() + timeout_s
    while not until(reports):
        left = deadline - asyncio.get_running_loop().time()
        assert left > 0, f"timed out; states so far: {[r.state.value for r in reports]}"
        report, version = await asyncio.wait_for(bus.obstacles.next_after(version), left)
        reports.append(report)
    return reports


# ----------------------------------------------------------------------------- video file


async def test_a_video_file_gives_blocked_then_clear_then_unknown_at_its_end_and_reopens(clip):
    path, _ = clip
    camera = OpenCvCamera(path, read_timeout_s=1.0)
    detector = LiveDetector(RedThingModel(), CLASSES, CAM, not_obstacles=("door",))
    bus = Bus()
    cam_worker, det_worker = ThreadWorker("camera"), ThreadWorker("detector")
    task = _task(camera, cam_worker, detector, det_worker, bus)
    runner = asyncio.create_task(task.run())
    try:
        def done(reports):  # through the file, its end, and into the replay
            states = [r.state for r in reports]
            return PathState.UNKNOWN in states and states[-1] != PathState.UNKNOWN
        reports = await _collect(bus, done, timeout_s=10.0)
    finally:
        runner.cancel()
        await asyncio.gather(runner, return_exceptions=True)
        camera.close()
        cam_worker.shutdown()
        det_worker.shutdown()
    states = [r.state for r in reports]
    first_unknown = states.index(PathState.UNKNOWN)
    before = states[:first_unknown]
    assert PathState.BLOCKED in before and PathState.CLEAR in before
    assert before.index(PathState.CLEAR) > before.index(PathState.BLOCKED)
    assert max(i for i, s in enumerate(before) if s == PathState.BLOCKED) < \
        min(i for i, s in enumerate(before) if s == PathState.CLEAR)  # file order kept
    for r in reports[:first_unknown]:
        assert r.latency_s > 0 and 0 <= r.age(r.t) < 0.5
    for r in (r for r in reports if r.state == PathState.BLOCKED):
        assert r.nearest.cls == "box"
        assert r.nearest.distance_m == pytest.approx(BOX_AHEAD_M, abs=0.08)
        assert abs(r.nearest.bearing_rad) < math.radians(2)
    # the end of the file: one UNKNOWN, then the source was opened again after the back-off
    assert camera.stats.stream_ends >= 1 and camera.stats.opens >= 2
    assert task.stats.failures >= 1 and task.stats.recoveries >= 1
    assert task.stats.retry_delays_s[0] == pytest.approx(0.05)
    # each frame was processed at most once, newest first: no more reports than frames
    assert task.stats.frames <= camera.stats.frames_received


# ----------------------------------------------------------------------------- failures


def _run_virtual(coro_factory, seconds: float):
    async def main():
        return await coro_factory(asyncio.get_running_loop(), seconds)
    with asyncio.Runner(loop_factory=VirtualTimeLoop) as runner:
        return runner.run(main())


class CountingDetector:
    def __init__(self):
        self.calls = 0

    def detect(self, image):
        self.calls += 1
        return []


@pytest.mark.parametrize("source,why", [("/nonexistent/clip.avi", "no such file"),
                                        ("/dev/video97", "no such device")])
def test_a_missing_source_reports_unknown_and_retries_with_capped_exponential_backoff(source, why):
    camera = OpenCvCamera(source)
    detector = CountingDetector()

    async def scenario(loop, seconds):
        bus = Bus()
        published: list[tuple[float, PathState]] = []
        original = bus.obstacles.publish
        bus.obstacles.publish = lambda r: (published.append((loop.time(), r.state)), original(r))
        task = _task(camera, InlineWorker("camera"), detector, InlineWorker("detector"), bus,
                     period_s=0.1, backoff_initial_s=0.25, backoff_max_s=2.0)
        runner = asyncio.create_task(task.run())
        await asyncio.sleep(seconds)
        runner.cancel()
        await asyncio.gather(runner, return_exceptions=True)
        return task, published

    task, published = _run_virtual(scenario, 10.0)
    assert {s for _, s in published} == {PathState.UNKNOWN}
    times = [t for t, _ in published]
    gaps = np.diff(times)
    # 0.25, 0.5, 1, 2, then capped at 2 s
    assert gaps[:5] == pytest.approx([0.25, 0.5, 1.0, 2.0, 2.0], abs=1e-9)
    assert list(task.stats.retry_delays_s)[:5] == pytest.approx([0.25, 0.5, 1.0, 2.0, 2.0])
    assert camera.stats.open_failures == len(published) and camera.stats.opens == 0
    assert detector.calls == 0
    with pytest.raises(DeviceMissingError, match=why):
        camera.read()


class FakeCapture:
    """A capture delivering `n` frames (value = frame number) at `period_s`, then either
    ending (read() -> False) or hanging until `unplug.set()` (a USB camera that froze)."""

    def __init__(self, n: int, period_s: float, hang: threading.Event | None = None,
                 opened: bool = True):
        self.n, self.period_s, self.hang = n, period_s, hang
        self.opened = opened
        self.count = 0
        self.released = threading.Event()
        self.props: dict[int, float] = {}

    def isOpened(self):
        return self.opened

    def read(self):
        if self.count >= self.n:
            if self.hang is not None:
                self.hang.wait()
            return False, None
        time.sleep(self.period_s)
        self.count += 1
        return True, np.full((24, 32, 3), self.count % 256, np.uint8)

    def set(self, prop, value):
        self.props[prop] = value
        return True

    def get(self, prop):
        return self.props.get(prop, 0.0)

    def release(self):
        self.released.set()


async def test_a_camera_that_hangs_times_out_to_unknown_and_a_fresh_capture_is_opened():
    hang = threading.Event()
    captures: list[FakeCapture] = []

    def factory(target, api):
        captures.append(FakeCapture(3 if not captures else 1000, 0.005,
                                    hang=hang if not captures else None))
        return captures[-1]

    camera = OpenCvCamera(0, read_timeout_s=0.15, first_frame_timeout_s=0.5,
                          capture_factory=factory)
    bus = Bus()
    cam_worker = ThreadWorker("camera")
    task = _task(camera, cam_worker, CountingDetector(), InlineWorker("detector"), bus)
    runner = asyncio.create_task(task.run())
    try:
        def done(reports):
            states = [r.state for r in reports]
            return PathState.UNKNOWN in states and states[-3:] == [PathState.CLEAR] * 3
        reports = await _collect(bus, done, timeout_s=5.0)
    finally:
        runner.cancel()
        await asyncio.gather(runner, return_exceptions=True)
        camera.close()
        cam_worker.shutdown()
    assert reports[0].state == PathState.CLEAR
    assert camera.stats.timeouts == 1 and len(captures) == 2
    # the device asked for at most one buffered frame and the configured size
    assert captures[1].props[cv2.CAP_PROP_BUFFERSIZE] == 1
    # the frozen capture is never released under its blocked read, only once it returns
    assert not captures[0].released.is_set()
    hang.set()
    assert captures[0].released.wait(1.0)
    assert captures[1].released.wait(1.0)  # close() released the live one


def test_read_hands_out_only_the_newest_frame_and_says_how_old_it_is():
    fake = FakeCapture(100_000, 0.001)
    camera = OpenCvCamera(0, capture_factory=lambda t, a: fake)
    try:
        seen = [camera.read_latest()]
        for _ in range(4):
            time.sleep(0.05)  # a slow detector: frames keep arriving meanwhile
            seen.append(camera.read_latest())
            # what came back is the newest frame there was (one more may have raced in)
            assert seen[-1].seq >= fake.count - 1
        seqs = [f.seq for f in seen]
        assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
        for f in seen[1:]:
            assert f.skipped >= 1 and f.skipped == f.seq - seqs[seqs.index(f.seq) - 1] - 1
            assert int(f.image[0, 0, 0]) == f.seq % 256  # the image is that frame
            assert 0 <= f.age_s < 0.05  # not a frame from before the wait
        assert camera.stats.frames_skipped == sum(f.skipped for f in seen)
    finally:
        camera.close()


def test_sources_are_classified_by_what_they_name():
    assert classify_source(0).kind == "index" and classify_source("2").target == 2
    assert classify_source("/dev/video0").api == cv2.CAP_V4L2
    pipe = classify_source("libcamerasrc ! videoconvert ! appsink")
    assert pipe.kind == "pipeline" and pipe.api == cv2.CAP_GSTREAMER
    assert classify_source("run.avi").kind == "file" and not classify_source("run.avi").is_live
    assert classify_source("/dev/video0", "any").api == cv2.CAP_ANY


# ----------------------------------------------------------------------------- robot backend


class FakeDevice:
    def __init__(self, name: str, log: list[str]):
        self.name, self.log = name, log

    def close(self):
        self.log.append(f"closed {self.name}")


def _robot_cfg(**detector):
    return config({"runtime": {"backend": "robot"},
                   "motors": {"driver": "serial", "serial": {"port": "/dev/ttyACM0"}},
                   "rfid": {"driver": "mfrc522"}, "imu": {"driver": "none"},
                   "camera": {"source": "/dev/video0"}, "detector": detector})


def test_the_robot_backend_builds_every_driver_on_its_own_thread():
    log: list[str] = []
    factories = RobotFactories(motors=lambda cfg: FakeDevice("motors", log),
                               rfid=lambda cfg: FakeDevice("rfid", log),
                               detector=lambda cfg: CountingDetector())
    devices = build_robot_devices(_robot_cfg(weights="model.pt"), factories)
    try:
        assert isinstance(devices.camera, OpenCvCamera)  # real driver, not opened yet
        assert devices.camera.source.kind == "device" and devices.camera.stats.opens == 0
        workers = devices.workers()
        assert all(isinstance(w, ThreadWorker) for w in workers)
        assert len({id(w) for w in workers}) == 4
    finally:
        for w in devices.workers():
            w.shutdown()


def test_a_robot_driver_that_cannot_be_built_closes_the_ones_before_it():
    log: list[str] = []

    def no_camera(cfg) -> Camera:
        raise DriverError("camera '/dev/video0': permission denied")

    factories = RobotFactories(motors=lambda cfg: FakeDevice("motors", log),
                               rfid=lambda cfg: FakeDevice("rfid", log), camera=no_camera)
    with pytest.raises(DeviceSetupError, match="camera: camera '/dev/video0': permission"):
        build_robot_devices(_robot_cfg(weights="model.pt"), factories)
    assert log == ["closed rfid", "closed motors"]


def test_the_robot_refuses_an_untrained_detector():
    with pytest.raises(DeviceSetupError, match="detector.weights must name a trained"):
        build_robot_devices(_robot_cfg(weights=None), RobotFactories())
