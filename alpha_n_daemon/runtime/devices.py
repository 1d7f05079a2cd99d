"""Builds the drivers the config names, each with the worker it must be called through."""

from __future__ import annotations

import asyncio
import math
from dataclasses import dataclass
from typing import Any

from alpha_n_daemon.config import AlphaNConfig
from alpha_n_daemon.drivers.base import Camera, MotorDriver, RfidReader
from alpha_n_daemon.planning import FloorMap, RoutePlanner, grid_moves
from alpha_n_daemon.planning.grid_count import HEADING_RAD
from alpha_n_daemon.runtime.workers import DeviceWorker, InlineWorker
from alpha_n_daemon.tasks.camera import ObstacleDetector


class DeviceSetupError(Exception):
    """A driver named by the config cannot be built here (what and why, one line)."""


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

    def workers(self) -> list[DeviceWorker]:
        return [self.motor_worker, self.rfid_worker, self.camera_worker, self.detector_worker]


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


def build_devices(cfg: AlphaNConfig, floor_map: FloorMap,
                  loop: asyncio.AbstractEventLoop) -> Devices:
    if cfg.runtime.backend == "sim":
        return _build_sim(cfg, floor_map, loop)
    return _build_robot(cfg)


def _build_sim(cfg: AlphaNConfig, floor_map: FloorMap, loop: asyncio.AbstractEventLoop) -> Devices:
    from alpha_n_daemon.drivers.sim.devices import (GroundTruthDetector, SimCamera,
                                                    SimMotorDriver, SimRfidReader)
    from alpha_n_daemon.drivers.sim.world import SimWorld

    source = cfg.missions[0].source if cfg.missions else floor_map.nodes[0].id
    world = SimWorld.at_node(
        cfg, floor_map, loop.time, source, start_heading_rad(cfg, floor_map),
        counts_per_rev=cfg.motors.left.decoded_counts_per_rev,
        free_rpm=cfg.motors.max_rpm * 1.15,
    )
    # Virtual time must not meet threads: everything simulated runs inline on the loop.
    return Devices(
        motors=SimMotorDriver(world), motor_worker=InlineWorker("motors"),
        rfid=SimRfidReader(world, cfg.rfid.reader_offset_m), rfid_worker=InlineWorker("rfid"),
        camera=SimCamera(world), camera_worker=InlineWorker("camera"),
        detector=GroundTruthDetector(world),
        detector_worker=InlineWorker("detector", delay_s=cfg.simulation.detector_latency_s),
        world=world,
    )


def build_motor_driver(cfg: AlphaNConfig) -> MotorDriver:
    """The hardware motor driver `[motors] driver` names (imports its modules only now)."""
    if cfg.motors.driver == "gpio":
        from alpha_n_daemon.drivers.gpio_motors import GpioMotorDriver

        return GpioMotorDriver.from_config(cfg.motors)
    if cfg.motors.driver == "serial":
        from alpha_n_daemon.drivers.serial_motors import SerialMotorDriver

        return SerialMotorDriver.from_config(cfg.motors)
    raise DeviceSetupError('motors.driver = "sim" needs runtime.backend = "sim"')


def _build_robot(cfg: AlphaNConfig) -> Devices:
    problems = []
    if cfg.motors.driver == "sim":
        problems.append('motors.driver must name a hardware driver ("gpio" or "serial")')
    if cfg.rfid.driver == "sim":
        problems.append('rfid.driver must be "mfrc522"')
    if problems:
        raise DeviceSetupError('runtime.backend = "robot": ' + "; ".join(problems))
    # The camera and the detector come with the object detection module.
    raise DeviceSetupError(
        'runtime.backend = "robot" needs the camera and detector drivers, which are not '
        'wired into the daemon yet; use backend = "sim" (motors and RFID can be checked on '
        'the bench with `alpha-n motors spin` and `alpha-n tag read`)')


def metres_per_count(cfg: AlphaNConfig, counts_per_rev: float) -> float:
    return math.pi * cfg.robot.wheel_diameter_m / counts_per_rev
