"""The simulated devices: motors, RFID reader, camera and a ground-truth obstacle detector.

Each one is a thin view onto the shared SimWorld and implements the same interface as the
hardware driver it stands in for, so the tasks cannot tell them apart.
"""

from __future__ import annotations

import math

import numpy as np

from alpha_n_daemon.drivers.base import Camera, EncoderReading, MotorDriver, RfidReader, TagRead
from alpha_n_daemon.drivers.gyro import Gyro
from alpha_n_daemon.drivers.sim.world import SimTag, SimWorld
from alpha_n_daemon.messages import Sighting


def _sim_duty(name: str, duty: float) -> float:
    """A finite duty, clamped to [-1, 1]; anything else is the caller's bug, raised as the
    hardware drivers' check_duty raises it (ValueError)."""
    if not math.isfinite(duty):
        raise ValueError(f"{name} duty must be a finite number, got {duty!r}")
    return max(-1.0, min(1.0, float(duty)))


class SimMotorDriver(MotorDriver):
    def __init__(self, world: SimWorld):
        self.world = world
        self.counts_per_wheel_rev = world.counts_per_rev
        self.stop_times: list[float] = []  # world time of every stop() (tests, logs)

    def set_outputs(self, left: float, right: float) -> None:
        # Both checked before either wheel is touched: a NaN must not reach the clamp
        # (max/min pass it through, or turn it into full duty, by argument order).
        duties = (_sim_duty("left", left), _sim_duty("right", right))
        self.world.sync()
        self.world.left.duty, self.world.right.duty = duties

    def read_encoders(self) -> EncoderReading:
        w = self.world
        w.sync()
        return EncoderReading(
            w.encoder_counts(w.left), w.encoder_counts(w.right),
            w.edge_interval(w.left), w.edge_interval(w.right),
        )

    def stop(self) -> None:
        """Both duties to zero. Safe from any thread: the world is integrated (sync) only on
        the loop whose clock it runs on, the one thread every other call comes from (inline
        workers); from another thread only the duties are zeroed (single stores), and the
        loop's next sync integrates on from there with the wheels off. The duties are zeroed
        even when the sync fails (a broken world, e.g. a NaN duty), and that error raised."""
        import asyncio

        world = self.world
        loop = getattr(world.clock, "__self__", None)  # world.clock: its loop's bound time()
        if isinstance(loop, asyncio.AbstractEventLoop):
            try:
                on_loop = asyncio.get_running_loop() is loop
            except RuntimeError:  # no loop running in this thread
                on_loop = False
        else:
            on_loop = True  # a plain clock (a test's): no loop thread to defer to
        try:
            if on_loop:
                world.sync()
        finally:
            world.left.duty = 0.0
            world.right.duty = 0.0
            self.stop_times.append(world.t)

    @property
    def outputs(self) -> tuple[float, float]:
        return self.world.left.duty, self.world.right.duty


class SimRfidReader(RfidReader):
    """Reads a tag when the antenna is within `tag_read_radius_m` of it.

    Each pass over a tag is read with `tag_read_probability` (decided once, on entering the
    field): a tag that is missed stays missed for that pass, as on a real floor where the
    tag is bent or the robot passes too fast.
    """

    def __init__(self, world: SimWorld, reader_offset_m: float):
        self.world = world
        self.offset = reader_offset_m
        self._pass: dict[str, bool] = {}  # node id -> readable during the current pass

    def poll(self) -> TagRead | None:
        w = self.world
        w.sync()
        rx, ry = w.reader_position(self.offset)
        radius = w.cfg.simulation.tag_read_radius_m
        found: SimTag | None = None
        for tag in w.tags:
            inside = math.hypot(tag.x - rx, tag.y - ry) <= radius
            if not inside:
                self._pass.pop(tag.node_id, None)
                continue
            if tag.node_id not in self._pass:
                readable = w.rng.random() < w.cfg.simulation.tag_read_probability
                self._pass[tag.node_id] = bool(readable)
            if self._pass[tag.node_id] and found is None:
                found = tag
        return None if found is None else TagRead(found.uid, found.block)


class SimGyro(Gyro):
    """A MEMS yaw-rate gyro on the simulated robot: the mean true rate since the last read,
    times (1 + scale error), plus a bias that wanders (a random walk) and white noise whose
    density is the datasheet's (the chip averages over the read interval, like its
    low-pass filter). Its own random stream, so adding it leaves the world's untouched."""

    def __init__(self, world: SimWorld):
        self.world = world
        sim = world.cfg.simulation
        self.rng = np.random.default_rng([sim.seed, 0x6E0])
        self.scale = 1.0 + sim.gyro_scale_error
        self.bias = math.radians(sim.gyro_bias_dps)
        self.walk = math.radians(sim.gyro_bias_walk_dps)
        self.density = math.radians(sim.gyro_noise_density_dps)
        world.sync()
        self._last = (world.t, world.yaw_total)

    def read_rate_z(self) -> float:
        w = self.world
        w.sync()
        t0, yaw0 = self._last
        self._last = (w.t, w.yaw_total)
        dt = w.t - t0
        if dt <= 0:
            return self.bias
        self.bias += self.walk * math.sqrt(dt) * float(self.rng.standard_normal())
        noise = self.density / math.sqrt(dt) * float(self.rng.standard_normal())
        return self.scale * (w.yaw_total - yaw0) / dt + self.bias + noise


class SimCamera(Camera):
    """Stands in for the camera; the ground-truth detector reads the world, not the image."""

    def __init__(self, world: SimWorld):
        self.world = world
        self._blank = np.zeros((1, 1, 3), np.uint8)

    def read(self) -> np.ndarray:
        self.world.sync()
        return self._blank


class GroundTruthDetector:
    """A simulated detector: reports the world's obstacles inside the camera's view.

    Placeholder for the Faster R-CNN in simulated missions: same output type (sightings in
    the robot frame), with the camera's field of view, range and a little range noise.
    """

    def __init__(self, world: SimWorld):
        self.world = world
        camera = world.cfg.camera
        self.half_fov = math.radians(camera.hfov_deg) / 2
        self.max_range = camera.max_range_m
        self.camera_forward = camera.forward_offset_m

    def detect(self, _image: np.ndarray) -> list[Sighting]:
        w = self.world
        w.sync()
        cx = w.x + self.camera_forward * math.cos(w.theta)
        cy = w.y + self.camera_forward * math.sin(w.theta)
        out = []
        for ob in w.present_obstacles():
            dx, dy = ob.x - cx, ob.y - cy
            centre = math.hypot(dx, dy)
            bearing = math.atan2(dy, dx) - w.theta
            bearing = math.atan2(math.sin(bearing), math.cos(bearing))
            distance = centre - ob.radius_m  # the near surface is what the box bottom shows
            if centre <= 0 or distance > self.max_range:
                continue
            # any part of the disc inside the field of view counts
            if abs(bearing) - math.asin(min(1.0, ob.radius_m / max(centre, 1e-6))) > self.half_fov:
                continue
            noisy = max(0.0, distance * (1.0 + 0.02 * float(w.rng.standard_normal())))
            out.append(Sighting(ob.cls, 0.95, bearing, noisy, 2 * ob.radius_m))
        return out
