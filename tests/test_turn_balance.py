"""Turn-arounds go the way that undoes the net rotation: a gyro's or the track's scale
error turns the heading by a fraction of the net rotation, so two turn-arounds the same way
round leave twice a full turn's worth of it."""

from __future__ import annotations

import math

import pytest

from alpha_n_daemon.driving.follower import TURN_AROUND_RAD, planned_turn
from tests.test_mission_machine import line_floor, machine_for


def test_ordinary_turns_go_the_short_way() -> None:
    assert planned_turn(math.pi / 2, 10.0) == pytest.approx(math.pi / 2)
    assert planned_turn(-math.pi / 2, -10.0) == pytest.approx(-math.pi / 2)
    assert planned_turn(TURN_AROUND_RAD - 0.01, 10.0) == pytest.approx(TURN_AROUND_RAD - 0.01)


def test_a_turn_around_undoes_the_rotation_so_far() -> None:
    # after half a turn counter-clockwise, the next turn-around goes clockwise
    assert planned_turn(math.pi, math.pi) == pytest.approx(-math.pi)
    assert planned_turn(-math.pi + 0.1, -math.pi) == pytest.approx(math.pi + 0.1)
    # a turn-around of 170 degrees the long way (190) when that brings the net to zero
    assert planned_turn(math.radians(170), math.radians(190)) == pytest.approx(
        math.radians(-190))
    assert planned_turn(math.radians(170), 0.0) == pytest.approx(math.radians(170))


@pytest.mark.parametrize("rotation, way", [(3.0, -1.0), (-3.0, 1.0)])
def test_the_mission_turns_round_at_the_destination_against_its_rotation(
        rotation: float, way: float) -> None:
    machine, robot, _ = machine_for(line_floor())
    machine._rotation_rad = rotation  # as if it had turned half round one way before
    robot.run(machine)
    assert machine.result.status == "completed"
    turning = [s.wheel_rpm for s in robot.steps
               if s.wheel_rpm[0] * s.wheel_rpm[1] < 0]  # the wheels turning opposite ways
    assert turning
    # right wheel forward, left back: counter-clockwise
    directions = {math.copysign(1.0, rpm[1] - rpm[0]) for rpm in turning}
    assert directions == {way}
