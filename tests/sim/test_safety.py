"""Safety in the simulated daemon: faults, signals and obstacles stop the motors."""

from __future__ import annotations

import asyncio
import math
import os
import signal

import pytest

from alpha_n_daemon import exit_codes
from alpha_n_daemon.drivers.base import RfidReader
from alpha_n_daemon.messages import WheelCommand
from alpha_n_daemon.runtime.bus import Bus
from alpha_n_daemon.runtime.devices import build_devices
from alpha_n_daemon.planning import FloorMap
from alpha_n_daemon.tasks.motor import SpeedLoop
from tests.sim.harness import RELIABLE_SIM, config, make_daemon


class ExplodingReader(RfidReader):
    """The simulated reader, until `at_s`: then a bug (not a driver error) in the poll."""

    def __init__(self, inner: RfidReader, world, at_s: float):
        self.inner, self.world, self.at_s = inner, world, at_s
        self.exploded_at: float | None = None

    def poll(self):
        if self.world.t >= self.at_s:
            self.exploded_at = self.world.t
            raise RuntimeError("simulated bug in the RFID task")
        return self.inner.poll()


async def test_a_crashing_task_stops_the_motors_within_one_control_period():
    readers = []

    def sabotage(devices):
        devices.rfid = ExplodingReader(devices.rfid, devices.world, at_s=12.0)
        readers.append(devices.rfid)
        return devices

    daemon = make_daemon(config(RELIABLE_SIM), wrap_devices=sabotage)
    assert await daemon.run() == exit_codes.FAULT
    crashed = readers[0].exploded_at
    world = daemon.devices.world
    period = 1 / daemon.cfg.motors.speed_loop.rate_hz
    first_stop = min(t for t in daemon.devices.motors.stop_times if t >= crashed - 1e-6)
    assert first_stop - crashed <= period
    assert (world.left.duty, world.right.duty) == (0.0, 0.0)
    (m,) = daemon.executor.results
    assert m.status == "failed" and "interrupted" in m.failure


async def test_sigterm_mid_mission_stops_the_motors_and_exits_0(tmp_path):
    loop = asyncio.get_running_loop()
    report = tmp_path / "r.json"
    daemon = make_daemon(config(RELIABLE_SIM), report)
    kill_at = loop.time() + 30.0  # driving the first corridor
    loop.call_at(kill_at, os.kill, os.getpid(), signal.SIGTERM)
    assert await daemon.run() == exit_codes.OK
    world = daemon.devices.world
    stops = [t for t in daemon.devices.motors.stop_times if t >= kill_at - 1e-6]
    assert stops and stops[0] - kill_at <= 1 / daemon.cfg.motors.speed_loop.rate_hz
    assert (world.left.duty, world.right.duty) == (0.0, 0.0)
    assert world.t < kill_at + 1.0  # it did not go on driving
    assert '"interrupted: the daemon was stopped"' in report.read_text()


async def test_the_speed_loop_watchdog_stops_motors_without_fresh_commands():
    loop = asyncio.get_running_loop()
    cfg = config(RELIABLE_SIM)
    devices = build_devices(cfg, FloorMap.from_config(cfg.map), loop)
    bus = Bus()
    speed_loop = SpeedLoop(devices.motors, devices.motor_worker, cfg.motors, bus, 0.02)
    task = asyncio.create_task(speed_loop.run())
    start = loop.time()
    bus.wheel_commands.publish(WheelCommand(100.0, 100.0, start))  # once, never again
    timeout = cfg.motors.speed_loop.command_timeout_s
    await asyncio.sleep(timeout * 0.8)
    assert devices.world.left.duty > 0 and devices.world.left.rpm > 30
    await asyncio.sleep(timeout * 0.2 + 2 / cfg.motors.speed_loop.rate_hz)
    assert (devices.world.left.duty, devices.world.right.duty) == (0.0, 0.0)
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task


def _gap_to(world, obstacle) -> float:
    """Robot footprint to obstacle surface."""
    return math.hypot(world.x - obstacle.x, world.y - obstacle.y) - obstacle.radius_m - \
        world.cfg.robot.radius_m


async def test_an_obstacle_on_the_route_stops_the_robot_short_of_it():
    # a box in the middle of corridor D-E, staying there; avoidance off: stop and wait
    cfg = config(RELIABLE_SIM, {
        "simulation": {"obstacles": [{"row": 6, "col": 2.5, "radius_m": 0.2}]},
        "runtime": {"blocked_timeout_s": 30, "avoid_obstacles": False}})
    daemon = make_daemon(cfg)
    assert await daemon.run() == exit_codes.MISSION_FAILED
    (m,) = daemon.executor.results
    assert m.status == "failed" and "blocked" in m.failure
    world = daemon.devices.world
    assert m.collisions == 0 and world.collisions == 0
    gap = _gap_to(world, world.obstacles[0])
    # stopped before contact, near the configured stop distance (camera sits at the front)
    assert 0.2 < gap <= cfg.robot.stop_distance_m + 0.05
    assert m.blocked_s > 29  # one stop, no stop-and-go


async def test_the_robot_waits_for_an_obstacle_to_go_and_then_delivers():
    cfg = config(RELIABLE_SIM, {"runtime": {"avoid_obstacles": False},
                                "simulation": {"obstacles": [
        {"row": 6, "col": 2.5, "radius_m": 0.2, "cls": "person_legs", "remove_at_s": 60}]}})
    daemon = make_daemon(cfg)
    assert await daemon.run() == exit_codes.OK
    (m,) = daemon.executor.results
    assert m.status == "completed" and m.collisions == 0
    assert m.blocked_s > 20  # it waited for the person to leave
    assert m.visited == m.route + m.return_route[1:]
