"""The `[motors]` config section: defaults, wiring checks, the GPIO edge-rate limit."""

from __future__ import annotations

import tomllib

import pytest
from pydantic import ValidationError

from alpha_n_daemon.motors.config import MotorsConfig, SpeedLoopConfig

EXAMPLE = """
[motors]
driver = "gpio"
pwm_hz = 1000
max_rpm = 300
edge_rate_limit_hz = 1000
[motors.left]
pwm_pin = 12
in1_pin = 5
in2_pin = 6
encoder_a_pin = 17
counts_per_rev = 20
[motors.right]
pwm_pin = 13
in1_pin = 20
in2_pin = 21
encoder_a_pin = 22
counts_per_rev = 20
inverted = true
[motors.speed_loop]
rate_hz = 50
kp = 0.002
"""


def load(text: str) -> MotorsConfig:
    return MotorsConfig.model_validate(tomllib.loads(text)["motors"])


def error_of(**kwargs: object) -> str:
    with pytest.raises(ValidationError) as info:
        MotorsConfig(**kwargs)
    return str(info.value)


def test_defaults_are_a_valid_sim_config() -> None:
    cfg = MotorsConfig()
    assert cfg.driver == "sim"
    left, right = cfg.left, cfg.right
    assert (left.pwm_pin, left.in1_pin, left.in2_pin, left.encoder_a_pin) == (12, 5, 6, 17)
    assert (right.pwm_pin, right.in1_pin, right.in2_pin, right.encoder_a_pin) == (13, 20, 21, 22)
    assert not cfg.left.quadrature and cfg.left.decoded_counts_per_rev == 40.0
    assert cfg.speed_loop.rate_hz == 50.0 and cfg.speed_loop.kff == 1.0
    # the defaults also pass the GPIO checks: 2 x 20 x 300 / 60 = 200 edges/s per wheel
    assert MotorsConfig(driver="gpio").total_edge_rate_hz() == 400.0


def test_example_toml_loads() -> None:
    cfg = load(EXAMPLE)
    assert cfg.driver == "gpio" and cfg.right.inverted and cfg.speed_loop.kp == 0.002


def test_partial_wheel_table_keeps_side_defaults() -> None:
    cfg = MotorsConfig(right={"encoder_a_pin": 26, "counts_per_rev": 20})
    assert cfg.right.pwm_pin == 13 and cfg.right.encoder_a_pin == 26
    assert cfg.left.encoder_a_pin == 17


def test_quadrature_when_b_pin_given() -> None:
    cfg = MotorsConfig(left={"encoder_b_pin": 27}, right={"encoder_b_pin": 23})
    assert cfg.left.quadrature and cfg.left.decoded_counts_per_rev == 80.0
    assert cfg.left.pins()["encoder_b_pin"] == 27


def test_unknown_key_is_a_typo() -> None:
    message = error_of(pwm_hzz=500)
    assert "pwm_hzz" in message and "Extra inputs are not permitted" in message
    assert "cpr" in error_of(left={"cpr": 20})


def test_pin_out_of_range() -> None:
    message = error_of(left={"pwm_pin": 40})
    assert "left.pwm_pin" in message and "BCM pin 40" in message and "0..27" in message
    assert "encoder_b_pin" in error_of(right={"encoder_b_pin": -1})


def test_pin_used_twice_names_both_uses() -> None:
    message = error_of(left={"encoder_b_pin": 22})
    assert "BCM pin 22 is used twice" in message
    assert "motors.left.encoder_b_pin" in message and "motors.right.encoder_a_pin" in message
    assert "used twice" in error_of(left={"in1_pin": 6})  # within one wheel too


def test_edge_rate_over_limit_names_the_rate_and_the_remedy() -> None:
    # 100-line quadrature encoders: 100 x 4 x 300 / 60 = 2000 edges/s per wheel, 4000 both
    wheels = {"left": {"encoder_b_pin": 27, "counts_per_rev": 100},
              "right": {"encoder_b_pin": 23, "counts_per_rev": 100}}
    message = error_of(driver="gpio", **wheels)
    assert "4000 edges/s" in message and "left 2000 + right 2000" in message
    assert "edge_rate_limit_hz = 1000" in message
    assert "counts_per_rev" in message and "max_rpm" in message and 'driver = "serial"' in message
    # the board counts edges in interrupts: no such limit there
    assert MotorsConfig(driver="serial", serial={"port": "/dev/ttyACM0"}, **wheels)


def test_edge_rate_is_summed_over_both_wheels() -> None:
    # each wheel alone (200 edges/s) is under the limit, both together (400) are not
    message = error_of(driver="gpio", edge_rate_limit_hz=300)
    assert "400 edges/s" in message
    assert MotorsConfig(driver="gpio", edge_rate_limit_hz=400)
    assert MotorsConfig(driver="gpio", max_rpm=150, edge_rate_limit_hz=300)


def test_serial_needs_a_port() -> None:
    assert "motors.serial.port is required" in error_of(driver="serial")
    cfg = MotorsConfig(driver="serial", serial={"port": "/dev/ttyUSB0"})
    assert cfg.serial.baud == 115200 and cfg.serial.link_timeout_s > 0


def test_wheels_must_decode_the_same_counts() -> None:
    message = error_of(left={"counts_per_rev": 30})
    assert "60 vs 40" in message
    assert "80 vs 40" in error_of(left={"encoder_b_pin": 27})  # quadrature on one side only


def test_speed_loop_bounds() -> None:
    with pytest.raises(ValidationError, match="window_s"):
        SpeedLoopConfig(rate_hz=20, window_s=0.05)  # two periods are 0.1 s
    with pytest.raises(ValidationError, match="rate_hz"):
        SpeedLoopConfig(rate_hz=1000)
    with pytest.raises(ValidationError, match="max_duty"):
        SpeedLoopConfig(max_duty=1.2)
    with pytest.raises(ValidationError, match="stall_min_duty"):
        SpeedLoopConfig(max_duty=0.5, stall_min_duty=0.6)
    with pytest.raises(ValidationError, match="command_timeout_s"):
        SpeedLoopConfig(command_timeout_s=0.01)
    assert SpeedLoopConfig(rate_hz=200, window_s=0.05).window_s == 0.05


def test_config_is_frozen() -> None:
    cfg = MotorsConfig()
    with pytest.raises(ValidationError):
        cfg.max_rpm = 100  # type: ignore[misc]
