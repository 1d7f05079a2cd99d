"""A non-finite duty (NaN, +-inf: a bug upstream) is refused by every motor driver with the
same ValueError, before either wheel is touched. The simulated driver used to clamp it with
max/min, which turns NaN into full duty."""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator

import pytest

from alpha_n_daemon.drivers.gpio_motors import GpioMotorDriver
from alpha_n_daemon.drivers.serial_motors import SerialMotorDriver
from alpha_n_daemon.drivers.sim.devices import SimMotorDriver
from alpha_n_daemon.drivers.sim.world import SimWorld
from alpha_n_daemon.motors.config import MotorsConfig
from alpha_n_daemon.planning import FloorMap
from tests.fakes.fake_rpi_gpio import FakeGPIO, MotorRig
from tests.fakes.serial_board import PING, SET_SPEED, SimulatedMotorBoard
from tests.sim.harness import RELIABLE_SIM, config

NAN, INF = float("nan"), float("inf")

#: (left, right, the side named in the error)
BAD = [(NAN, 0.3, "left"), (0.3, NAN, "right"), (INF, 0.3, "left"), (0.3, -INF, "right"),
       (NAN, NAN, "left")]


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def sim_driver() -> tuple[SimMotorDriver, SimWorld, Clock]:
    cfg = config(RELIABLE_SIM)
    floor_map = FloorMap.from_config(cfg.map)
    clock = Clock()
    world = SimWorld.at_node(cfg, floor_map, clock, floor_map.nodes[0].id, 0.0,
                             counts_per_rev=cfg.motors.left.decoded_counts_per_rev,
                             free_rpm=cfg.motors.max_rpm)
    return SimMotorDriver(world), world, clock


@pytest.mark.parametrize(("left", "right", "side"), BAD)
def test_the_simulated_driver_refuses_a_non_finite_duty_and_moves_nothing(
        left: float, right: float, side: str) -> None:
    driver, world, clock = sim_driver()
    driver.set_outputs(0.2, -0.2)
    clock.t = 0.5
    with pytest.raises(ValueError, match=f"{side} duty must be a finite number"):
        driver.set_outputs(left, right)
    assert driver.outputs == (0.2, -0.2)  # neither wheel took the bad command
    clock.t = 1.0
    driver.read_encoders()  # integrates on: the world stays finite
    assert all(math.isfinite(v) for v in (world.x, world.y, world.theta, world.left.rpm))


def test_the_simulated_driver_still_clamps_finite_duties() -> None:
    driver, _, _ = sim_driver()
    driver.set_outputs(1.5, -7.0)
    assert driver.outputs == (1.0, -1.0)


@pytest.mark.parametrize(("left", "right", "side"), BAD)
def test_the_gpio_driver_refuses_a_non_finite_duty_and_drives_no_pin(
        left: float, right: float, side: str) -> None:
    gpio = FakeGPIO()
    cfg = MotorsConfig(driver="gpio")
    MotorRig.from_config(gpio, cfg)
    driver = GpioMotorDriver.from_config(cfg, gpio)
    try:
        driver.set_outputs(0.4, 0.4)
        calls = len(gpio.calls)
        duties = [gpio.effective_duty(w.pwm_pin) for w in (cfg.left, cfg.right)]
        with pytest.raises(ValueError, match=f"{side} duty must be a number in"):
            driver.set_outputs(left, right)
        assert len(gpio.calls) == calls  # not one pin written
        assert [gpio.effective_duty(w.pwm_pin) for w in (cfg.left, cfg.right)] == duties
    finally:
        driver.close()


@pytest.fixture(scope="module")
def board() -> Iterator[SimulatedMotorBoard]:
    with SimulatedMotorBoard(seed=1) as b:
        yield b


def wait_until(predicate: Callable[[], bool], timeout: float = 2.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.005)
    return predicate()


@pytest.mark.parametrize(("left", "right", "side"), BAD)
def test_the_serial_driver_refuses_a_non_finite_duty_and_sends_nothing(
        board: SimulatedMotorBoard, left: float, right: float, side: str) -> None:
    driver = SerialMotorDriver.from_config(
        MotorsConfig.model_validate({"driver": "serial", "serial": {"port": board.port_path}}))
    try:
        driver.set_outputs(0.4, -0.4)
        assert wait_until(lambda: (board.duty(0), board.duty(1)) == (0.4, -0.4))
        speeds, pings = board.rx_frames.get(SET_SPEED, 0), board.rx_frames.get(PING, 0)
        with pytest.raises(ValueError, match=f"{side} duty must be a number in"):
            driver.set_outputs(left, right)
        driver.ping()  # a frame after the refused one: once it is in, nothing came before
        assert wait_until(lambda: board.rx_frames.get(PING, 0) > pings)
        assert board.rx_frames.get(SET_SPEED, 0) == speeds
        assert (board.duty(0), board.duty(1)) == (0.4, -0.4)
    finally:
        driver.close()
