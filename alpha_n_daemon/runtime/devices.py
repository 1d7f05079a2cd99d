"""Builds the drivers the config names, each with the worker it must be called through."""

from __future__ import annotations

import asyncio
import contextlib
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import structlog

from alpha_n_daemon.config import AlphaNConfig
from alpha_n_daemon.drivers.base import (
    Camera,
    DriverError,
    MotorDriver,
    ObstacleDetector,
    RfidReader,
)
from alpha_n_daemon.drivers.gyro import Gyro
from alpha_n_daemon.planning import FloorMap, RoutePlanner, grid_moves
from alpha_n_daemon.planning.grid_count import HEADING_RAD
from alpha_n_daemon.runtime.workers import DeviceWorker, InlineWorker, ThreadWorker
from alpha_n_daemon.tasks.camera import FreeSpaceStage


class DeviceSetupError(Exception):
    """A driver named by the config cannot be built here (what and why, one line)."""


log = structlog.get_logger("devices")


@dataclass(frozen=True)
class StartPose:
    """Where the first mission starts: its source node, that node's position and the
    heading the robot faces there. Computed once per daemon (`start_pose`): the simulated
    world is placed there and the localizer starts from it, so the two cannot disagree."""

    node: str
    x: float
    y: float
    heading_rad: float


@dataclass
class Devices:
    motors: MotorDriver
    motor_worker: DeviceWorker
    rfid: RfidReader
    rfid_worker: DeviceWorker
    camera: Camera
    camera_worker: DeviceWorker
    detector: ObstacleDetector
    detector_worker: DeviceWorker
    world: Any = None  # the SimWorld in simulation
    gyro: Gyro | None = None  # optional ([imu] driver)
    gyro_worker: DeviceWorker | None = None
    #: the start pose the devices were built for (None: a factory that did not say)
    start: StartPose | None = None
    #: the free-space check the camera task runs beside the detector (`[camera]
    #: free_space`; None: off, or a simulated camera that draws no frames)
    free_space: FreeSpaceStage | None = None

    def opened(self) -> list[tuple[str, Any, DeviceWorker]]:
        """(name, device, its worker) in the order the builders open them: whoever owns
        the devices closes them in the reverse order (the motors last)."""
        opened: list[tuple[str, Any, DeviceWorker]] = [
            ("motors", self.motors, self.motor_worker), ("rfid", self.rfid, self.rfid_worker),
            ("camera", self.camera, self.camera_worker),
            ("detector", self.detector, self.detector_worker)]
        if self.gyro is not None and self.gyro_worker is not None:
            opened.append(("gyro", self.gyro, self.gyro_worker))
        return opened

    def workers(self) -> list[DeviceWorker]:
        workers = [self.motor_worker, self.rfid_worker, self.camera_worker, self.detector_worker]
        return workers + ([self.gyro_worker] if self.gyro_worker is not None else [])


def start_heading_rad(cfg: AlphaNConfig, floor_map: FloorMap) -> float:
    """Where the robot faces at the first mission's source."""
    if not cfg.missions:
        return 0.0
    first = cfg.missions[0]
    if first.start_heading is not None:
        return HEADING_RAD[first.start_heading]
    route = RoutePlanner(floor_map).shortest_route(first.source, first.destination)
    moves = grid_moves(floor_map, route.nodes)
    return HEADING_RAD[moves[0].heading] if moves else 0.0


def start_pose(cfg: AlphaNConfig, floor_map: FloorMap) -> StartPose:
    """The first mission's source (the map's first node when there is no mission)."""
    node = cfg.missions[0].source if cfg.missions else floor_map.nodes[0].id
    x, y = floor_map.position_m(node)
    return StartPose(node, x, y, start_heading_rad(cfg, floor_map))


def build_devices(cfg: AlphaNConfig, floor_map: FloorMap,
                  loop: asyncio.AbstractEventLoop) -> Devices:
    """The drivers the config names, open; the caller closes them (`Devices.opened()`)."""
    start = start_pose(cfg, floor_map)
    if cfg.runtime.backend == "sim":
        devices = _build_sim(cfg, floor_map, loop, start)
    else:
        devices = build_robot_devices(cfg)
    devices.start = start
    devices.free_space = build_free_space(cfg, floor_map)
    return devices


def build_free_space(cfg: AlphaNConfig, floor_map: FloorMap) -> FreeSpaceStage | None:
    """The free-space stage `[camera] free_space` asks for, on a camera that gives real
    frames (the robot's, or the simulator's rendered one: the ground-truth simulator's
    camera draws nothing). Its corridor is the camera task's path corridor."""
    blank = cfg.runtime.backend == "sim" and cfg.camera.sim_detector == "ground_truth"
    if cfg.camera.free_space == "off" or blank:
        return None
    from alpha_n_daemon.detection.free_space import FreeSpaceChecker
    from alpha_n_daemon.perception.known_walls import KnownWalls

    checker = FreeSpaceChecker(cfg.camera.geometry(), path_half_width_m(cfg),
                               cfg.camera.free_space_range_m)
    return FreeSpaceStage(checker, cfg.camera.free_space, KnownWalls.from_floor_map(floor_map),
                          cfg.camera.forward_offset_m, cfg.camera.free_space_wall_margin_m)


def path_half_width_m(cfg: AlphaNConfig) -> float:
    """Half the width of the corridor the robot sweeps ahead (the camera task's path test:
    its footprint plus 5 cm)."""
    return cfg.robot.radius_m + 0.05


def _build_sim(cfg: AlphaNConfig, floor_map: FloorMap, loop: asyncio.AbstractEventLoop,
               start: StartPose) -> Devices:
    from alpha_n_daemon.drivers.sim.devices import SimMotorDriver, SimRfidReader
    from alpha_n_daemon.drivers.sim.world import SimWorld

    true_heading = start.heading_rad + math.radians(cfg.simulation.start_heading_error_deg)
    world = SimWorld.at_node(
        cfg, floor_map, loop.time, start.node, true_heading,
        counts_per_rev=cfg.motors.left.decoded_counts_per_rev,
        free_rpm=cfg.motors.max_rpm * 1.15,
    )
    camera, camera_worker, detector, detector_worker = _sim_perception(cfg, world)
    gyro: Gyro | None = None
    if cfg.imu.driver == "sim":
        from alpha_n_daemon.drivers.sim.devices import SimGyro

        gyro = SimGyro(world)
    elif cfg.imu.driver == "mpu6050":
        raise DeviceSetupError('imu.driver = "mpu6050" needs runtime.backend = "robot" '
                               '(use "sim" in simulation)')
    # Virtual time must not meet threads: everything simulated runs inline on the loop.
    return Devices(
        gyro=gyro, gyro_worker=InlineWorker("gyro") if gyro is not None else None,
        motors=SimMotorDriver(world), motor_worker=InlineWorker("motors"),
        rfid=SimRfidReader(world, cfg.rfid.reader_offset_m), rfid_worker=InlineWorker("rfid"),
        camera=camera, camera_worker=camera_worker,
        detector=detector, detector_worker=detector_worker,
        world=world,
    )


def _sim_perception(cfg: AlphaNConfig, world: Any) -> tuple[Camera, DeviceWorker,
                                                              ObstacleDetector, DeviceWorker]:
    """The simulated camera and detector `[camera] sim_detector` asks for.

    "ground_truth": a blank camera and a detector that reads the world (fast). "model": the
    world rendered through the camera model and the real Faster R-CNN on those frames. In
    virtual time inference runs inline and its result comes `detector_latency_s` later (the
    clock stands still while it computes, so runs stay deterministic); in real time it runs
    on a thread like on the robot, so the speed loop keeps its period.
    """
    from alpha_n_daemon.drivers.sim.devices import GroundTruthDetector, SimCamera

    latency = cfg.simulation.detector_latency_s
    if cfg.camera.sim_detector == "ground_truth":
        return (SimCamera(world), InlineWorker("camera"), GroundTruthDetector(world),
                InlineWorker("detector", delay_s=latency))
    from alpha_n_daemon.detection.live_detector import LiveDetector

    # The renderer (detection.training's synth_render) comes with this camera, and only
    # here: the robot backend and the ground-truth simulator never import it.
    from alpha_n_daemon.drivers.sim.rendered_camera import RenderedSimCamera

    try:
        camera = RenderedSimCamera(world, cfg.camera.geometry())
        detector = LiveDetector.from_config(cfg.detector, cfg.camera)
    except (ValueError, OSError) as exc:
        raise DeviceSetupError(f'camera.sim_detector = "model": {exc}') from exc
    if cfg.detector.weights is None:
        log.warning("detector_untrained", detail="[detector] weights is not set: the model is "
                    "randomly initialised and its detections mean nothing")
    detector_worker: DeviceWorker = (
        InlineWorker("detector", delay_s=latency) if cfg.simulation.time == "virtual"
        else ThreadWorker("detector"))
    return camera, InlineWorker("camera"), detector, detector_worker


def build_motor_driver(cfg: AlphaNConfig) -> MotorDriver:
    """The hardware motor driver `[motors] driver` names (imports its modules only now)."""
    if cfg.motors.driver == "gpio":
        from alpha_n_daemon.drivers.gpio_motors import GpioMotorDriver

        return GpioMotorDriver.from_config(cfg.motors)
    if cfg.motors.driver == "serial":
        from alpha_n_daemon.drivers.serial_motors import SerialMotorDriver

        return SerialMotorDriver.from_config(cfg.motors)
    raise DeviceSetupError('motors.driver = "sim" needs runtime.backend = "sim"')


def _build_camera(cfg: AlphaNConfig) -> Camera:
    from alpha_n_daemon.drivers.opencv_camera import OpenCvCamera

    return OpenCvCamera.from_config(cfg.camera)


def _build_detector(cfg: AlphaNConfig) -> ObstacleDetector:
    from alpha_n_daemon.detection.live_detector import LiveDetector

    return LiveDetector.from_config(cfg.detector, cfg.camera)


def _build_rfid(cfg: AlphaNConfig) -> RfidReader:
    from alpha_n_daemon.drivers.mfrc522 import Mfrc522Reader

    return Mfrc522Reader.from_config(cfg.rfid)


def _build_gyro(cfg: AlphaNConfig) -> Gyro:
    from alpha_n_daemon.drivers.mpu6050 import Mpu6050Gyro

    return Mpu6050Gyro.from_config(cfg.imu)


@dataclass(frozen=True)
class RobotFactories:
    """How the robot backend builds each driver (tests swap in fakes)."""

    motors: Callable[[AlphaNConfig], MotorDriver] = build_motor_driver
    rfid: Callable[[AlphaNConfig], RfidReader] = _build_rfid
    camera: Callable[[AlphaNConfig], Camera] = _build_camera
    detector: Callable[[AlphaNConfig], ObstacleDetector] = _build_detector
    gyro: Callable[[AlphaNConfig], Gyro] = _build_gyro


def build_robot_devices(cfg: AlphaNConfig, factories: RobotFactories | None = None) -> Devices:
    """The hardware drivers, each on its own worker thread (one per device, and one for
    inference). A driver that cannot be built closes the ones built before it."""
    factories = factories or RobotFactories()
    problems = []
    if cfg.motors.driver == "sim":
        problems.append('motors.driver must name a hardware driver ("gpio" or "serial")')
    if cfg.rfid.driver == "sim":
        problems.append('rfid.driver must be "mfrc522"')
    if cfg.imu.driver == "sim":
        problems.append('imu.driver must be "mpu6050" or "none"')
    if cfg.detector.weights is None:
        problems.append("detector.weights must name a trained checkpoint (an untrained "
                        "detector sees no obstacles)")
    if problems:
        raise DeviceSetupError('runtime.backend = "robot": ' + "; ".join(problems))
    steps: list[tuple[str, Callable[[AlphaNConfig], Any]]] = [
        ("motors", factories.motors), ("rfid", factories.rfid), ("camera", factories.camera),
        ("detector", factories.detector)]
    if cfg.imu.driver == "mpu6050":
        steps.append(("imu", factories.gyro))
    built: dict[str, Any] = {}
    # Each driver goes on the stack the moment it is open: a later one that cannot be
    # built unwinds it, last opened first closed. Once all are built they are the
    # caller's (pop_all), who closes them the same way (Devices.opened()).
    with contextlib.ExitStack() as opened:
        for name, factory in steps:
            try:
                built[name] = device = factory(cfg)
            except (DriverError, ValueError, OSError) as exc:
                log.error("driver_setup_failed", driver=name, error=str(exc),
                          closing=list(reversed(built)))
                raise DeviceSetupError(f'runtime.backend = "robot": {name}: {exc}') from exc
            opened.callback(_close_after_setup_failure, name, device)
        gyro = built.get("imu")
        devices = Devices(
            gyro=gyro, gyro_worker=ThreadWorker("gyro") if gyro is not None else None,
            motors=built["motors"], motor_worker=ThreadWorker("motors"),
            rfid=built["rfid"], rfid_worker=ThreadWorker("rfid"),
            camera=built["camera"], camera_worker=ThreadWorker("camera"),
            detector=built["detector"], detector_worker=ThreadWorker("detector"),
        )
        opened.pop_all()
    return devices


def _close_after_setup_failure(name: str, device: Any) -> None:
    """Close one driver of a set that could not be completed; never raises (the setup
    error is the one to report, and the drivers opened before this one must close too)."""
    close = getattr(device, "close", None)
    if close is None:
        return
    try:
        close()
    except Exception as exc:  # noqa: BLE001 - keep closing the others
        log.error("driver_close_failed", driver=name, error=str(exc))
    else:
        log.info("driver_closed", driver=name)


def metres_per_count(cfg: AlphaNConfig, counts_per_rev: float) -> float:
    return math.pi * cfg.robot.wheel_diameter_m / counts_per_rev
