"""Closed-loop scenarios: the planner drives a simulated unicycle (navigation.evaluation).

Contact and clearance are judged by the harness from the true geometry, not by the planner.
Each scenario also checks that every command respected the acceleration limits.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from alpha_n_daemon.navigation.config import AvoidanceConfig
from alpha_n_daemon.navigation.evaluation import (
    Camera,
    MovingObstacle,
    RunResult,
    Scenario,
    cluttered_route,
    run_scenario,
    straight_corridor,
)
from alpha_n_daemon.navigation.geometry import CorridorSpec, FreeSpace
from alpha_n_daemon.navigation.local_planner import LocalPlanner, PlannerStatus

CFG = AvoidanceConfig()
DV = CFG.max_accel_mps2 * CFG.control_period_s + 1e-9
DW = CFG.max_yaw_accel_rps2 * CFG.control_period_s + 1e-9


def _limits_respected(r: RunResult) -> None:
    assert r.max_dv <= DV and r.max_dw <= DW
    assert np.abs(r.trajectory[:, 4]).max() <= CFG.max_speed_mps + 1e-9
    assert np.abs(r.trajectory[:, 5]).max() <= CFG.max_yaw_rate_rps + 1e-9


def _free_time() -> float:
    return run_scenario(straight_corridor(), CFG).time_s


# --------------------------------------------------------------------------- (1)


def test_box_half_way_in_a_straight_corridor_is_passed_without_contact():
    # box r = 0.2 at y = -0.15: the gap above it is 0.6 - 0.05 = 0.55 m > 0.3 m + margins
    r = run_scenario(straight_corridor(static=[(5.0, -0.15, 0.2)]), CFG)
    assert r.reached and not r.contact
    assert r.min_clearance_m > 0.0
    assert r.min_clearance_m >= CFG.safety_margin_m - 1e-6  # it kept its margin, too
    xs, ys = r.trajectory[:, 1], r.trajectory[:, 2]
    beside = np.abs(xs - 5.0) < 0.1
    assert (ys[beside] > 0.2).all()  # went through the wide gap, above the box
    assert r.status_counts[PlannerStatus.BLOCKED] == 0
    assert r.time_s < 1.3 * _free_time()
    _limits_respected(r)


# --------------------------------------------------------------------------- (2)


def _crossing(t0: float, speed: float) -> Scenario:
    """East-going corridor with a side corridor at x = 5; a person walks north across."""
    person = MovingObstacle(
        (5.0, -2.5), (0.0, speed), 0.25, t_start=t0, t_stop=t0 + 5.0 / speed
    )
    return Scenario(
        name="crossing",
        corridors=(
            CorridorSpec((0, 0), (10, 0), 1.2),
            CorridorSpec((5, -3), (5, 3), 1.2),
        ),
        start=(0.0, 0.0, 0.0),
        waypoints=((10.0, 0.0),),
        moving=(person,),
        time_limit_s=80.0,
    )


@pytest.mark.parametrize("t0, speed", [(8.0, 0.5), (10.0, 0.6)])
def test_robot_yields_to_a_crossing_person_and_goes_on(t0, speed):
    sc = _crossing(t0, speed)
    r = run_scenario(sc, CFG)
    assert r.reached and not r.contact
    assert r.min_clearance_m > 0.0
    person = sc.moving[0]
    tr = r.trajectory
    # while the person is on the way (|y| < 0.6 + r), the robot stays out of their strip
    on_way = np.array([abs(person.position(t)[1]) < 0.85 for t in tr[:, 0]])
    assert on_way.any()
    assert (np.abs(tr[on_way, 1] - 5.0) > 0.25 + CFG.robot_radius_m).all()
    # it slowed down for them: the person-free run never drops below full speed mid-way
    assert tr[(tr[:, 1] > 1.0) & (tr[:, 1] < 4.5), 4].min() < 0.15
    _limits_respected(r)


def test_crossing_person_seen_by_a_wide_camera_through_the_memory():
    r = run_scenario(
        _crossing(8.0, 0.6),
        CFG,
        perception="memory",
        camera=Camera(fov_rad=math.radians(120)),
    )
    assert r.reached and not r.contact


# --------------------------------------------------------------------------- (3)

WALL_OF_BOXES = [(5.0, -0.4, 0.2), (5.0, 0.0, 0.2), (5.0, 0.4, 0.2)]


def test_fully_blocked_corridor_reports_blocked_and_stops():
    r = run_scenario(straight_corridor(static=WALL_OF_BOXES, time_limit_s=30.0), CFG)
    assert not r.reached and not r.contact
    # driving 4.2 m takes ~11 s; BLOCKED comes as soon as the robot is near the wall
    assert r.first_blocked_s is not None and r.first_blocked_s < 16.0
    after = np.array(r.statuses)[r.trajectory[:, 0] >= r.first_blocked_s]
    assert (after == PlannerStatus.BLOCKED).all()  # stays BLOCKED while the way is shut
    tail = r.trajectory[-20:]
    assert (
        np.abs(tail[:, 4]).max() == 0.0 and np.abs(tail[:, 5]).max() == 0.0
    )  # stopped
    assert r.min_clearance_m > 0.2  # stopped short, well clear of the boxes
    _limits_respected(r)


def test_blocked_way_that_opens_again_is_driven_on():
    # three people stand across the corridor, then walk off sideways at t = 20 s
    people = tuple(
        MovingObstacle(
            (x, y), (0.0, math.copysign(0.6, y) if y else 0.6), r, t_start=20.0
        )
        for x, y, r in [(5.0, -0.4, 0.2), (5.0, 0.4, 0.2), (5.0, 0.001, 0.2)]
    )
    sc = Scenario(
        name="opens",
        corridors=(CorridorSpec((0, 0), (10, 0), 1.2),),
        start=(0.0, 0.0, 0.0),
        waypoints=((10.0, 0.0),),
        moving=people,
        time_limit_s=60.0,
    )
    r = run_scenario(sc, CFG)
    assert r.first_blocked_s is not None and r.first_blocked_s < 16.0
    assert r.reached and not r.contact


def test_no_progress_runs_each_recovery_once_then_stays_blocked():
    """Wheels spinning in place: the pose never changes whatever is commanded."""
    planner = LocalPlanner(CFG)
    pose, vel, goal = (0.0, 0.0, 0.0), (0.0, 0.0), (5.0, 0.0)
    space = FreeSpace.from_corridors([((-2.0, 0.0), (6.0, 0.0), 1.2)])
    log = []
    t = 0.0
    while t < 40.0:
        out = planner.step(pose, vel, goal, None, space, t)
        assert abs(out.v - vel[0]) <= DV and abs(out.omega - vel[1]) <= DW
        log.append((t, out.status, out.reason))
        vel = (out.v, out.omega)  # the motors do turn; the robot just does not move
        t = round(t + CFG.control_period_s, 9)
    reasons = [
        reason for _, status, reason in log if status is PlannerStatus.RECOVERING
    ]
    order = list(dict.fromkeys(reasons))
    assert order == ["recovery: wait", "recovery: rotate", "recovery: backup"]
    blocked = [tt for tt, status, _ in log if status is PlannerStatus.BLOCKED]
    assert blocked, "never gave up"
    # sticky from the first BLOCKED on, and bounded: 4 windows + wait + rotate + backup
    assert all(
        status is PlannerStatus.BLOCKED for tt, status, _ in log if tt >= blocked[0]
    )
    rc = CFG.recovery
    bound = (
        4 * CFG.progress.window_s
        + rc.wait_duration_s
        + rc.rotate_duration_s
        + (2.0 * rc.backup_distance_m / rc.backup_speed_mps + 1.0)
    )
    assert blocked[0] <= bound + 0.5
    assert log[-1][2] == "recoveries exhausted"
    planner.reset()
    assert (
        planner.step(pose, (0.0, 0.0), goal, None, space, t).status
        is PlannerStatus.DRIVING
    )


# --------------------------------------------------------------------------- (4)


def _wide(static) -> Scenario:
    return straight_corridor(width_m=2.4, static=static)


def test_centred_obstacle_does_not_freeze_and_passes_on_one_side():
    r = run_scenario(_wide([(5.0, 0.0, 0.2)]), CFG)
    assert r.reached and not r.contact
    assert r.status_counts[PlannerStatus.RECOVERING] == 0
    assert r.status_counts[PlannerStatus.BLOCKED] == 0
    tr = r.trajectory
    moving = tr[1:-1]
    # never the (v, omega) = (0, 0) trap: no stretch of 1 s standing still
    still = (np.abs(moving[:, 4]) < 0.02) & (np.abs(moving[:, 5]) < 0.02)
    run = longest = 0
    for s in still:
        run = run + 1 if s else 0
        longest = max(longest, run)
    assert longest < 10
    # side chosen once (ties go left) and kept: lateral offset has one sign while passing
    sides = {s for s in r.committed_sides if s}
    assert sides == {1}
    near = np.abs(tr[:, 1] - 5.0) < 0.6
    assert (tr[near, 2] > 0.0).all()
    assert (tr[np.abs(tr[:, 1] - 5.0) < 0.1, 2] > 0.35).all()  # beside it: fully clear
    # no oscillation: the turn direction (|omega| > 0.3) reverses only to swerve and return
    w = tr[:, 5]
    signs = np.sign(w[np.abs(w) > 0.3])
    assert np.count_nonzero(np.diff(signs)) <= 2
    assert r.time_s < 1.3 * _free_time()
    _limits_respected(r)


def test_slightly_offset_obstacle_is_passed_on_the_shorter_side():
    r = run_scenario(_wide([(5.0, 0.12, 0.2)]), CFG)  # a little left of the way
    assert r.reached and not r.contact
    assert {s for s in r.committed_sides if s} == {-1}
    near = np.abs(r.trajectory[:, 1] - 5.0) < 0.6
    assert (r.trajectory[near, 2] < 0.0).all()  # went right


# --------------------------------------------------------------------------- (5)


def test_cluttered_corridors_fifty_seeds():
    results = [
        run_scenario(cluttered_route(seed, leg_length_m=4.0), CFG) for seed in range(50)
    ]
    ok = [r.reached and not r.contact for r in results]
    clear = np.array([r.min_clearance_m for r in results])
    steps = np.concatenate([r.step_times_s for r in results])
    print(
        f"\ncluttered x50: success {np.mean(ok):.0%}, min clearance "
        f"min {clear.min():.3f} m / p5 {np.percentile(clear, 5):.3f} m / median "
        f"{np.median(clear):.3f} m; step p50 {np.percentile(steps, 50) * 1e3:.2f} ms "
        f"p99 {np.percentile(steps, 99) * 1e3:.2f} ms over {len(steps)} steps"
    )
    assert not any(r.contact for r in results)
    assert np.mean(ok) >= 0.96
    for r in results:
        assert r.max_dv <= DV and r.max_dw <= DW


def test_step_time_is_well_inside_the_control_period():
    sc = cluttered_route(
        1, legs=2, leg_length_m=4.0, obstacles_per_leg=(3, 3), spacing_m=1.0
    )
    planner = LocalPlanner(CFG)
    times = []
    while len(times) < 1000:
        r = run_scenario(sc, CFG, planner=planner)
        times.extend(r.step_times_s)
        planner.reset()
    t = np.array(times[:1000])
    p50, p99 = np.percentile(t, 50) * 1e3, np.percentile(t, 99) * 1e3
    print(f"\nstep time over {len(t)} steps: p50 {p50:.2f} ms, p99 {p99:.2f} ms")
    # the budget is 100 ms; 20 ms leaves room for a loaded test machine
    assert p99 < 20.0


def test_same_inputs_same_run():
    a = run_scenario(cluttered_route(3), CFG)
    b = run_scenario(cluttered_route(3), CFG)
    np.testing.assert_array_equal(a.trajectory[:, 1:], b.trajectory[:, 1:])
