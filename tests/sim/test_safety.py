"""Safety in the simulated daemon: faults, signals and obstacles stop the motors."""

from __future__ import annotations

import asyncio
import math
import os
import signal
import threading
import time

import pytest
from structlog.testing import capture_logs

from alpha_n_daemon import exit_codes
from alpha_n_daemon.drivers.base import DriverError, RfidReader
from alpha_n_daemon.driving.avoidance import ObstacleAvoider
from alpha_n_daemon.messages import ObstacleReport, PathState, Pose, WheelCommand
from alpha_n_daemon.planning import FloorMap
from alpha_n_daemon.runtime.bus import Bus
from alpha_n_daemon.runtime.devices import build_devices
from alpha_n_daemon.runtime.virtual_time import VirtualTimeLoop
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


# --------------------------------------------------------------------------- failed stops


async def test_a_failed_stop_is_logged_as_a_failure_and_is_a_fault():
    # A stop that raised was logged `motor_stop_failed` and then `motors_stopped` for the
    # same stop (seen with a NaN duty breaking the simulated world), and a SIGTERM still
    # exited 0: the motors may be running.
    loop = asyncio.get_running_loop()
    kill_at = loop.time() + 30.0
    armed = []

    def failing_stops(devices):
        stop = devices.motors.stop

        def stop_or_fail() -> None:
            stop()  # the outputs do go to zero in the simulation...
            if armed:
                raise DriverError("motors: H-bridge does not answer")  # ...but say otherwise

        devices.motors.stop = stop_or_fail
        return devices

    daemon = make_daemon(config(RELIABLE_SIM), wrap_devices=failing_stops)
    loop.call_at(kill_at - 1e-3, armed.append, True)
    loop.call_at(kill_at, os.kill, os.getpid(), signal.SIGTERM)
    with capture_logs() as logs:
        assert await daemon.run() == exit_codes.FAULT  # not OK, although a stop was asked for
    first = next(i for i, e in enumerate(logs) if e["event"] == "motor_stop_failed")
    after = [e for e in logs[first:] if e["event"] in ("motors_stopped", "motor_stop_failed")]
    assert all(e["event"] == "motor_stop_failed" for e in after)  # never logged as a stop
    assert [e["reason"] for e in after][:1] == ["signal SIGTERM"]
    assert "shutdown" in {e["reason"] for e in after}
    assert all("DriverError: motors: H-bridge does not answer" == e["error"] for e in after)


async def test_a_sim_stop_zeroes_the_duties_even_when_the_world_cannot_integrate():
    loop = asyncio.get_running_loop()
    cfg = config(RELIABLE_SIM)
    devices = build_devices(cfg, FloorMap.from_config(cfg.map), loop)
    devices.motors.set_outputs(0.5, -0.5)

    def broken() -> None:
        raise ValueError("cannot convert float NaN to integer")

    devices.world.sync = broken
    with pytest.raises(ValueError):
        devices.motors.stop()  # raised: the caller logs a failed stop (a fault)...
    assert devices.motors.outputs == (0.0, 0.0)  # ...but the wheels are commanded off


# --------------------------------------------------------------------------- stop() from any thread


async def test_sim_motor_stop_from_another_thread_leaves_the_world_consistent():
    # stop() is safe from any thread (drivers/base.py); the simulated world is integrated
    # on the loop's thread only, so a stop from elsewhere just zeroes the duties.
    loop = asyncio.get_running_loop()
    cfg = config(RELIABLE_SIM)
    devices = build_devices(cfg, FloorMap.from_config(cfg.map), loop)
    motors, world = devices.motors, devices.world
    done = threading.Event()
    errors: list[BaseException] = []

    def hammer() -> None:
        while not done.is_set():
            try:
                motors.stop()
            except BaseException as exc:  # noqa: BLE001
                errors.append(exc)
            time.sleep(0)

    thread = threading.Thread(target=hammer)
    thread.start()
    try:
        for _ in range(300):
            motors.set_outputs(0.5, 0.5)
            await asyncio.sleep(0.02)  # virtual: no real time passes ...
            time.sleep(0.001)  # ... so give the hammering thread some, or it may never run
            motors.read_encoders()
            assert world.t == pytest.approx(loop.time(), abs=1e-9)  # integrated once, to now
    finally:
        done.set()
        thread.join(timeout=10)
    assert not errors and len(motors.stop_times) > 1
    motors.stop()
    assert motors.outputs == (0.0, 0.0)


# --------------------------------------------------------------------------- the camera's range


def _avoider_with_a_remembered_box(max_range_m: float, box_at_m: float) -> ObstacleAvoider:
    cfg = config(RELIABLE_SIM, {"camera": {"max_range_m": max_range_m}})
    avoider = ObstacleAvoider(cfg, FloorMap.from_config(cfg.map))
    ahead = cfg.camera.forward_offset_m + box_at_m  # straight ahead of the camera
    avoider.memory.add((ahead, 0.0), 0.2, 0.0, source="box")
    pose = Pose(0.0, 0.0, 0.0, 0.0)
    for k in range(1, 6):  # reports that see nothing, each a frame later
        t = 0.1 * k
        avoider.observe(ObstacleReport(PathState.CLEAR, None, (), t, 0.0, t), pose)
    return avoider


def test_an_obstacle_beyond_the_configured_camera_range_is_not_seen_free():
    # [camera] max_range_m = 2: the detectors report nothing beyond 2 m, so a box remembered
    # at 3 m is out of view, not gone. A hard-coded 4 m range dropped it.
    assert len(_avoider_with_a_remembered_box(2.0, 3.0).memory.items) == 1
    assert _avoider_with_a_remembered_box(2.0, 3.0).sensor_range_m == 2.0
    # within range and not seen: dropped after `clear_misses` frames
    assert len(_avoider_with_a_remembered_box(2.0, 1.5).memory.items) == 0
    assert len(_avoider_with_a_remembered_box(4.0, 3.0).memory.items) == 0


# --------------------------------------------------------------------------- idle


def test_a_paced_virtual_loop_sleeps_for_real_and_wakes_for_io():
    loop = VirtualTimeLoop()

    async def main() -> None:
        wall, virtual = time.monotonic(), loop.time()
        await asyncio.sleep(100.0)  # jumping: no real wait
        assert loop.time() - virtual == pytest.approx(100.0)
        assert time.monotonic() - wall < 0.5
        loop.pace_real_time()
        wall, virtual = time.monotonic(), loop.time()
        for _ in range(10):
            await asyncio.sleep(0.02)
        assert time.monotonic() - wall >= 0.19  # slept for real
        assert loop.time() - virtual == pytest.approx(0.2, abs=1e-6)  # the clock kept pace
        woken = loop.create_future()
        threading.Timer(0.05, loop.call_soon_threadsafe, (woken.set_result, None)).start()
        wall, virtual = time.monotonic(), loop.time()
        await asyncio.wait_for(woken, 30.0)  # I/O (the self-pipe) ends the wait at once
        assert time.monotonic() - wall < 5.0 and loop.time() - virtual < 5.0

    try:
        loop.run_until_complete(main())
    finally:
        loop.close()
