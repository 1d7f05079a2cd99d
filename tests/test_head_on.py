"""Giving way to a person walking head-on along the corridor: the trigger, the choice of
where to stand, and the whole manoeuvre closed-loop on an ideal unicycle."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from alpha_n_daemon.driving.follower import Segment, follow_command
from alpha_n_daemon.driving.head_on import (
    KEEP_SIDE,
    MAX_WAIT_S,
    MIN_GAP_M,
    REQUIRED_SLACK_S,
    YIELD_HORIZON_S,
    CorridorRoom,
    HeadOnYield,
    YieldParams,
    coming,
    find_oncoming,
    plan_refuge,
    reverse_command,
)
from alpha_n_daemon.driving.obstacle_tracks import CorridorTrack
from alpha_n_daemon.messages import Pose
from alpha_n_daemon.navigation.geometry import FreeSpace

PARAMS = YieldParams(robot_radius_m=0.15, cruise_mps=0.3, max_accel_mps2=0.5,
                     turn_rate_rps=1.5)
R = PARAMS.robot_radius_m
SEGMENT = Segment(0.0, 0.0, 5.0, 0.0)  # a 5 m corridor running east
CORRIDOR = FreeSpace.from_corridors([((0.0, 0.0), (5.0, 0.0), 1.2)])
#: the same corridor with another one going north from its start (an L junction)
L_JUNCTION = FreeSpace.from_corridors([((0.0, 0.0), (5.0, 0.0), 1.2),
                                       ((0.0, 0.0), (0.0, 5.0), 1.2)])


def person(along: float, lateral: float = 0.0, radius: float = 0.2, v_along: float = -0.3,
           v_lateral: float = 0.0, sigma: float = 0.01, key: int = 1) -> CorridorTrack:
    return CorridorTrack(key, along, lateral, radius, v_along, v_lateral, sigma, True)


# ---------------------------------------------------------------------- the trigger


def test_a_person_walking_towards_the_robot_is_oncoming():
    hit = find_oncoming(1.0, 0.0, [person(4.0)], SEGMENT.length, True, PARAMS)
    assert hit is not None and hit.key == 1
    gap = 4.0 - 0.2 - (1.0 + R)
    assert hit.time_to_meet_s == pytest.approx(gap / 0.6)
    assert hit.meet_along == pytest.approx(1.0 + 0.3 * gap / 0.6)


@pytest.mark.parametrize("track, why", [
    (person(4.0, v_along=0.3), "walking away"),
    (person(4.0, v_along=-0.05), "standing"),
    (person(4.0, v_along=-0.2, sigma=0.1), "not sure it walks"),
    (person(4.0, v_along=-0.2, v_lateral=0.4), "crossing"),
    (person(4.0, lateral=0.55), "walking past the robot's lane"),
    (person(0.5), "behind the robot"),
    (dataclasses.replace(person(4.0), fitted=False, sigma_v=math.inf), "no velocity yet"),
])
def test_what_is_not_oncoming(track, why):
    assert find_oncoming(1.0, 0.0, [track], SEGMENT.length, True, PARAMS) is None, why


def test_a_person_beyond_the_corridors_end_meets_the_robot_there_only_if_it_stops():
    far = person(8.0)
    assert find_oncoming(4.0, 0.0, [far], SEGMENT.length, False, PARAMS) is None
    hit = find_oncoming(4.0, 0.0, [far], SEGMENT.length, True, PARAMS)
    assert hit is not None and hit.meet_along == SEGMENT.length
    assert hit.time_to_meet_s == pytest.approx((8.0 - 0.2 - R - 5.0) / 0.3)
    # too far off in time
    slow = person(9.0, v_along=-0.15)
    assert (9.0 - 0.2 - R - 5.0) / 0.15 > YIELD_HORIZON_S
    assert find_oncoming(4.0, 0.0, [slow], SEGMENT.length, True, PARAMS) is None


def test_the_nearest_in_time_of_several_is_the_one():
    tracks = [person(4.5, key=1), person(3.0, key=2), person(2.0, v_along=0.3, key=3)]
    hit = find_oncoming(1.0, 0.0, tracks, SEGMENT.length, True, PARAMS)
    assert hit is not None and hit.key == 2


def test_standing_aside_what_keeps_the_robot_waiting():
    assert coming(person(3.0), 1.0, R)  # still coming
    assert not coming(person(0.3), 1.0, R)  # past
    assert not coming(person(3.0, v_along=0.0), 1.0, R)  # stopped
    assert not coming(person(3.0, v_along=0.3), 1.0, R)  # walking away
    assert not coming(person(3.0, lateral=0.6), 1.0, R)  # off the centre line
    assert not coming(person(9.0), 1.0, R)  # far off
    young = dataclasses.replace(person(3.0, v_along=0.0), fitted=False, sigma_v=math.inf)
    assert coming(young, 1.0, R)  # not known yet


# ---------------------------------------------------------------------- where to stand


def room(walls: FreeSpace = CORRIDOR, others: tuple[CorridorTrack, ...] = ()) -> CorridorRoom:
    return CorridorRoom(SEGMENT, walls, list(others))


def gaps(refuge, walker: CorridorTrack, walls: FreeSpace = CORRIDOR) -> tuple[float, float]:
    """(footprint-to-wall, footprint-to-person's band) at the refuge."""
    wall = float(walls.clearance(np.array([[refuge.along, refuge.lateral]]))[0]) - R
    band = abs(refuge.lateral - walker.lateral) - walker.radius - R
    return wall, band


def test_a_person_on_the_centre_line_is_let_past_on_the_right_pulling_over_ahead():
    walker = person(4.0)
    refuge = plan_refuge(1.0, 0.0, 0.3, walker, room(), SEGMENT.length, PARAMS)
    assert refuge.manoeuvre == "pull_over" and refuge.side == KEEP_SIDE == -1
    assert refuge.lateral == pytest.approx(-0.40, abs=0.01)  # half way: 5 cm each side
    wall, band = gaps(refuge, walker)
    assert wall >= MIN_GAP_M and band >= MIN_GAP_M
    assert refuge.slack_s >= REQUIRED_SLACK_S
    # forward by the shift (45 degrees) from where it stops
    assert refuge.along == pytest.approx(1.0 + 0.3**2 / 1.0 + 0.40, abs=0.02)


@pytest.mark.parametrize("lateral, side", [(0.1, -1), (-0.1, 1)])
def test_the_side_with_more_room(lateral, side):
    walker = person(4.0, lateral=lateral)
    refuge = plan_refuge(1.0, 0.0, 0.3, walker, room(), SEGMENT.length, PARAMS)
    assert refuge.side == side and refuge.manoeuvre == "pull_over"
    wall, band = gaps(refuge, walker)
    assert wall >= MIN_GAP_M and band >= MIN_GAP_M
    # with room to spare it stands 10 cm off the person, not against the wall
    assert band == pytest.approx(0.10, abs=0.011) and wall > 0.05


def test_a_box_on_one_side_sends_the_robot_to_the_other():
    box = CorridorTrack(7, 1.5, -0.45, 0.15, 0.0, 0.0, 0.005, True)
    refuge = plan_refuge(1.0, 0.0, 0.3, person(4.0), room(others=(box,)), SEGMENT.length,
                         PARAMS)
    assert refuge.side == 1


def test_already_aside_it_stays():
    refuge = plan_refuge(2.0, -0.40, 0.0, person(4.0), room(), SEGMENT.length, PARAMS)
    assert refuge.manoeuvre == "stay" and refuge.lateral == -0.40 and refuge.along == 2.0


def test_no_room_beside_a_wide_person_backs_off_to_the_junction_and_steps_aside_there():
    wide = person(5.0, radius=0.3)  # 0.6 m of 1.2: nobody fits beside them
    refuge = plan_refuge(2.0, 0.0, 0.3, wide, room(L_JUNCTION), SEGMENT.length, PARAMS)
    assert refuge.manoeuvre == "back_off" and refuge.side == 1  # into the corridor north
    assert 0.0 <= refuge.along <= 0.6 - R and refuge.slack_s >= REQUIRED_SLACK_S
    wall, band = gaps(refuge, wide, L_JUNCTION)
    assert wall >= MIN_GAP_M and band >= MIN_GAP_M
    # away from someone walking faster than it usually reverses, it reverses as fast
    assert refuge.reverse_mps == pytest.approx(0.3)


def test_no_room_anywhere_backs_off_along_the_way_it_came():
    refuge = plan_refuge(2.0, 0.0, 0.3, person(4.0, radius=0.3), room(), SEGMENT.length,
                         PARAMS)
    assert refuge.manoeuvre == "back_off" and refuge.side == 0 and refuge.along == 0.0


def test_too_late_to_be_sure_it_takes_the_best_try():
    close = person(1.9)
    refuge = plan_refuge(1.0, 0.0, 0.3, close, room(), SEGMENT.length, PARAMS)
    assert refuge.slack_s < REQUIRED_SLACK_S
    assert refuge.manoeuvre in ("back_aside", "back_off")  # away from them, not towards
    assert refuge.side != 0


def test_reversing_along_a_leg_corrects_the_offset():
    leg = Segment(2.0, 0.0, 1.0, 0.0)  # backing west while facing east
    v, omega, arrived = reverse_command(Pose(2.0, 0.05, 0.0, 0.0), leg, 0.2, 0.5, 1.5)
    assert v == pytest.approx(-0.2) and not arrived
    # 5 cm off the line: backing up, it steers back towards it, without swinging over
    pose, worst = Pose(2.0, 0.05, 0.0, 0.0), 0.05
    while not arrived:
        v, omega, arrived = reverse_command(pose, leg, 0.2, 0.5, 1.5)
        th = pose.theta + omega * 0.05
        pose = Pose(pose.x + v * math.cos(th) * 0.05, pose.y + v * math.sin(th) * 0.05, th, 0.0)
        worst = max(worst, abs(pose.y))
    assert worst == 0.05 and 0.0 < pose.y < 0.035 and pose.x == pytest.approx(1.0, abs=0.01)
    assert reverse_command(Pose(1.0, 0.0, 0.0, 0.0), leg, 0.2, 0.5, 1.5)[2]


# ---------------------------------------------------------------------- closed loop


def drive(walls: FreeSpace, walker: CorridorTrack, start_along: float = 0.0,
          seconds: float = 60.0, dt: float = 0.05):
    """An ideal unicycle on SEGMENT, driving on at cruise (the follower) whenever the
    give-way behaviour hands back, and a person walking at constant speed, perfectly
    tracked. Returns (phases seen, smallest footprint-to-person gap, smallest footprint-to-
    wall gap, final along, final lateral, final behaviour)."""
    behaviour = HeadOnYield(PARAMS)
    pose = Pose(start_along, 0.0, 0.0, 0.0)
    v = omega = 0.0
    phases: list[str] = []
    gap_person = gap_wall = math.inf
    t = 0.0
    while t < seconds:
        cmd = behaviour.step(pose, (v, omega), SEGMENT, True, [walker], walls, t)
        if cmd is None:
            v, omega, arrived = follow_command(pose, SEGMENT, PARAMS.cruise_mps,
                                               PARAMS.max_accel_mps2, PARAMS.turn_rate_rps,
                                               True)
            if arrived:
                break
        else:
            v, omega = cmd.v, cmd.omega
            if not phases or phases[-1] != cmd.phase:
                phases.append(cmd.phase)
        th = pose.theta + omega * dt
        pose = Pose(pose.x + v * math.cos(th) * dt, pose.y + v * math.sin(th) * dt, th, t)
        walker = dataclasses.replace(walker, along=walker.along + walker.v_along * dt)
        t += dt
        gap_person = min(gap_person, math.hypot(pose.x - walker.along, pose.y - walker.lateral)
                         - walker.radius - R)
        gap_wall = min(gap_wall, float(walls.clearance(np.array([[pose.x, pose.y]]))[0]) - R)
    return phases, gap_person, gap_wall, pose.x, pose.y, behaviour


def test_pulls_over_waits_and_rejoins_the_centre_line():
    phases, gap_person, gap_wall, along, lateral, behaviour = drive(CORRIDOR, person(4.5))
    assert phases == ["pulling_over", "waiting", "rejoining"]
    assert gap_person >= MIN_GAP_M - 0.005 and gap_wall >= MIN_GAP_M - 0.005
    assert along == pytest.approx(SEGMENT.length, abs=0.02)  # and drove on to the end
    assert abs(lateral) < 0.02 and behaviour.phase == "idle"


def test_backs_off_to_the_junction_when_there_is_no_room_beside_the_person():
    phases, gap_person, gap_wall, along, lateral, _ = drive(
        L_JUNCTION, person(4.5, radius=0.3), start_along=1.5)
    assert phases[:3] == ["backing_off", "pulling_over", "waiting"] and "rejoining" in phases
    assert gap_person >= MIN_GAP_M - 0.005 and gap_wall >= MIN_GAP_M - 0.005
    assert along == pytest.approx(SEGMENT.length, abs=0.02) and abs(lateral) < 0.02


def test_a_person_who_stops_in_front_is_left_to_the_local_planner_after_the_wait():
    walker = person(4.5)
    behaviour = HeadOnYield(PARAMS)
    pose = Pose(1.0, -0.4, 0.0, 0.0)  # standing aside already
    assert behaviour.step(pose, (0.0, 0.0), SEGMENT, True, [walker], CORRIDOR, 0.0) is not None
    for k in range(1, 40):
        behaviour.step(pose, (0.0, 0.0), SEGMENT, True, [walker], CORRIDOR, 0.05 * k)
    assert behaviour.phase == "waiting"
    # it stops 0.6 m in front of the robot, on the centre line, and stays there; the robot
    # rejoins the centre line (the diagonal clears them), then it is the planner's
    standing = person(1.0 + 0.6 + 0.2 + R, v_along=0.0, sigma=0.005)
    out = behaviour.step(pose, (0.0, 0.0), SEGMENT, True, [standing], CORRIDOR, 3.0)
    assert out is not None and behaviour.phase in ("rejoining", "waiting")
    # someone who keeps coming but never arrives: after MAX_WAIT_S the robot gives up
    slow = HeadOnYield(PARAMS)
    walker = person(4.5, v_along=-0.15)  # (passed unchanged: it never gets nearer)
    slow.step(pose, (0.0, 0.0), SEGMENT, True, [walker], CORRIDOR, 0.0)
    for k in range(1, 20):
        slow.step(pose, (0.0, 0.0), SEGMENT, True, [walker], CORRIDOR, 0.05 * k)
    assert slow.phase == "waiting"
    assert slow.step(pose, (0.0, 0.0), SEGMENT, True, [walker], CORRIDOR,
                     MAX_WAIT_S + 2.0) is None
    assert slow.phase == "idle"
    # and does not give way to that one again
    assert slow.step(pose, (0.0, 0.0), SEGMENT, True, [walker], CORRIDOR,
                     MAX_WAIT_S + 2.1) is None
