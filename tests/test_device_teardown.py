"""The daemon's devices are torn down through one exit stack: last opened, first closed, each
exactly once, the motors stopped before anything closes, on every way out (a normal end, a
start-up failure part-way through, a failed driver), the detector included."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path
from typing import Any

import pytest

from alpha_n_daemon import exit_codes
from alpha_n_daemon.drivers.base import DriverError
from alpha_n_daemon.runtime.devices import (
    Devices,
    DeviceSetupError,
    RobotFactories,
    build_robot_devices,
)
from alpha_n_daemon.runtime.supervisor import Daemon
from alpha_n_daemon.runtime.virtual_time import VirtualTimeLoop
from tests.sim.harness import RELIABLE_SIM, config, make_daemon

NO_MISSION: dict[str, Any] = {"missions": []}

#: the order the builders open the devices in (Devices.opened())
OPEN_ORDER = ["motors", "rfid", "camera", "detector", "gyro"]


def run_virtual(daemon: Daemon) -> int:
    with asyncio.Runner(loop_factory=VirtualTimeLoop) as runner:
        return runner.run(daemon.run())


def record_teardown(devices: Devices, trail: list[str]) -> Devices:
    """Each device's close and each worker's shutdown append to `trail` (the real ones still
    run); the simulated detector, which has no close, is given one: the daemon must call it."""
    for name, device, worker in devices.opened():
        real_close = getattr(device, "close", None)

        def close(name: str = name, real_close: Any = real_close) -> None:
            trail.append(f"close {name}")
            if real_close is not None:
                real_close()

        device.close = close
        real_shutdown = worker.shutdown

        def shutdown(name: str = name, real_shutdown: Any = real_shutdown) -> None:
            trail.append(f"shutdown {name}")
            real_shutdown()

        worker.shutdown = shutdown  # type: ignore[method-assign]
    real_stop = devices.motors.stop

    def stop() -> None:
        trail.append("stop motors")
        real_stop()

    devices.motors.stop = stop  # type: ignore[method-assign]
    return devices


def lifo_teardown(names: list[str]) -> list[str]:
    """Each device closed, then its worker shut down, last opened first; closing the motors
    stops them once more (MotorDriver.close)."""
    out = []
    for name in reversed(names):
        out += [f"close {name}"] + (["stop motors"] if name == "motors" else [])
        out += [f"shutdown {name}"]
    return out


def closes(trail: list[str]) -> list[str]:
    return [step.removeprefix("close ") for step in trail if step.startswith("close ")]


# ----------------------------------------------------------------------------- simulation


def test_the_normal_path_stops_the_motors_then_closes_everything_once_in_reverse(
        tmp_path: Path, all_logs: list[dict]) -> None:
    trail: list[str] = []
    # No mission: every task starts, the executor finds nothing to do, the daemon stops
    # the way it does after its last mission (a full mission tears down the same way).
    daemon = make_daemon(config(RELIABLE_SIM, NO_MISSION), tmp_path / "r.json",
                         wrap_devices=lambda d: record_teardown(d, trail))
    assert run_virtual(daemon) == exit_codes.OK
    assert daemon.devices is not None and daemon.devices.gyro is not None  # all five
    first_close = trail.index("close gyro")
    assert trail[first_close - 1] == "stop motors"  # the motors stop before anything closes
    assert trail[first_close:] == lifo_teardown(OPEN_ORDER)  # each once, last opened first
    events = [e["event"] for e in all_logs]
    assert "daemon_started" in events and events[-1] == "daemon_stopped"
    stopping = events.index("daemon_stopping")
    assert events[stopping:].count("driver_closed") == len(OPEN_ORDER)
    closed = [e["driver"] for e in all_logs if e["event"] == "driver_closed"]
    assert closed == list(reversed(OPEN_ORDER))
    assert json.loads((tmp_path / "r.json").read_text())["missions"] == []


def test_the_detector_is_closed(tmp_path: Path) -> None:
    closed: list[str] = []

    def give_the_detector_a_close(devices: Devices) -> Devices:
        devices.detector.close = lambda: closed.append("detector")  # type: ignore[attr-defined]
        return devices

    daemon = make_daemon(config(RELIABLE_SIM, NO_MISSION),
                         wrap_devices=give_the_detector_a_close)
    assert run_virtual(daemon) == exit_codes.OK
    assert closed == ["detector"]


def test_a_start_up_failure_after_the_devices_were_opened_closes_them_in_reverse(
        tmp_path: Path, all_logs: list[dict]) -> None:
    trail: list[str] = []

    def broken_after_opening(devices: Devices) -> Devices:
        record_teardown(devices, trail)
        # The daemon's own start-up (building the tasks) fails on this, after every
        # device is open: the speed loop's RPM estimators refuse it.
        devices.motors.counts_per_wheel_rev = 0.0
        return devices

    report = tmp_path / "r.json"
    daemon = make_daemon(config(RELIABLE_SIM), report, wrap_devices=broken_after_opening)
    with pytest.raises(ValueError, match="counts_per_rev must be > 0"):
        run_virtual(daemon)
    assert trail[:2] == ["stop motors", "stop motors"]  # "unhandled error", then "shutdown"
    assert trail[2:] == lifo_teardown(OPEN_ORDER)
    events = {e["event"]: e for e in all_logs}
    assert "daemon_started" not in events
    assert events["daemon_start_failed"]["error"].startswith("ValueError: RpmEstimator")
    assert [e["reason"] for e in all_logs if e["event"] == "motors_stopped"] == [
        "unhandled error", "shutdown"]
    assert [e["driver"] for e in all_logs if e["event"] == "driver_closed"] == list(
        reversed(OPEN_ORDER))
    assert all_logs[-1]["event"] == "daemon_stopped"
    assert all_logs[-1]["exit_code"] == exit_codes.FAULT
    assert json.loads(report.read_text())["missions"] == []  # the report is still written
    world = daemon.devices.world if daemon.devices is not None else None
    assert world is not None and world.distance_m == 0.0  # nothing moved
    assert (world.left.duty, world.right.duty) == (0.0, 0.0)


# ----------------------------------------------------------------------------- robot backend


class FakeDriver:
    """A hardware driver that records being closed (and fails to, when `stuck`)."""

    def __init__(self, name: str, trail: list[str], stuck: bool = False):
        self.name, self.trail, self.stuck = name, trail, stuck

    def close(self) -> None:
        self.trail.append(f"close {self.name}")
        if self.stuck:
            raise OSError("device busy")

    def detect(self, image: Any) -> list[Any]:  # used as the detector too
        return []


def robot_cfg(imu: str = "none") -> Any:
    return config({"runtime": {"backend": "robot"},
                   "motors": {"driver": "serial", "serial": {"port": "/dev/ttyACM0"}},
                   "rfid": {"driver": "mfrc522"}, "imu": {"driver": imu},
                   "camera": {"source": "/dev/video0"}, "detector": {"weights": "model.pt"}})


def fake_factories(trail: list[str], failing: str, stuck: str = "") -> RobotFactories:
    def factory(name: str) -> Any:
        def build(cfg: object) -> Any:
            if name == failing:
                raise DriverError(f"{name}: no such device")
            return FakeDriver(name, trail, stuck=name == stuck)
        return build

    return RobotFactories(motors=factory("motors"), rfid=factory("rfid"),
                          camera=factory("camera"), detector=factory("detector"),
                          gyro=factory("imu"))


@pytest.mark.parametrize(("imu", "failing", "opened"), [
    ("none", "camera", ["motors", "rfid"]),
    ("mpu6050", "imu", ["motors", "rfid", "camera", "detector"]),  # the detector closes too
])
def test_a_driver_that_cannot_be_built_closes_the_open_ones_in_reverse_and_logs_it(
        imu: str, failing: str, opened: list[str], all_logs: list[dict]) -> None:
    trail: list[str] = []
    factories = fake_factories(trail, failing)
    daemon = Daemon(robot_cfg(imu),
                    devices_factory=lambda cfg, floor_map, loop: build_robot_devices(
                        cfg, factories))
    with pytest.raises(DeviceSetupError, match=f'"robot": {failing}: {failing}: no such'):
        asyncio.run(daemon.run())
    assert trail == [f"close {name}" for name in reversed(opened)]
    (setup,) = [e for e in all_logs if e["event"] == "driver_setup_failed"]
    assert setup["driver"] == failing and setup["closing"] == list(reversed(opened))
    assert [e["driver"] for e in all_logs if e["event"] == "driver_closed"] == list(
        reversed(opened))
    assert any(e["event"] == "daemon_start_failed" for e in all_logs)
    assert "daemon_stopped" not in [e["event"] for e in all_logs]  # a setup error: exit 2


def test_a_close_that_fails_does_not_keep_the_ones_before_it_open(
        all_logs: list[dict]) -> None:
    trail: list[str] = []
    factories = fake_factories(trail, failing="imu", stuck="camera")
    with pytest.raises(DeviceSetupError, match="imu: imu: no such device"):
        build_robot_devices(robot_cfg("mpu6050"), factories)
    assert closes(trail) == ["detector", "camera", "rfid", "motors"]
    failed = [e for e in all_logs if e["event"] == "driver_close_failed"]
    assert [(e["driver"], e["error"]) for e in failed] == [("camera", "device busy")]
