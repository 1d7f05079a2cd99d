"""Dynamic window, rollouts, admissibility, scoring, the APF, and the avoidance config.

Admissibility is checked against an independent re-computation: poses stepped with
`integrate_pose`, clearances computed point by point, Fox's braking rule written out.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydantic import ValidationError

from alpha_n_daemon.navigation.apf import (
    Vortex,
    apf_force,
    attractive_force,
    repulsive_force,
)
from alpha_n_daemon.navigation.config import (
    ApfConfig,
    AvoidanceConfig,
    check_drive_limits,
)
from alpha_n_daemon.navigation.dwa import (
    DriveLimit,
    SideConstraint,
    as_obstacles,
    dynamic_window,
    evaluate,
    sample_window,
)
from alpha_n_daemon.navigation.geometry import FreeSpace
from alpha_n_daemon.navigation.kinematics import integrate_pose

CFG = AvoidanceConfig()
OPEN = FreeSpace.unbounded()


# --------------------------------------------------------------------------- window


def test_window_is_what_one_period_of_acceleration_reaches():
    cfg = AvoidanceConfig(
        max_accel_mps2=0.5, max_yaw_accel_rps2=3.0, control_period_s=0.1
    )
    win = dynamic_window(0.2, 0.5, cfg)
    assert (win.v_lo, win.v_hi) == (pytest.approx(0.15), pytest.approx(0.25))
    assert (win.w_lo, win.w_hi) == (pytest.approx(0.2), pytest.approx(0.8))
    top = dynamic_window(cfg.max_speed_mps, cfg.max_yaw_rate_rps, cfg)
    assert top.v_hi == cfg.max_speed_mps and top.w_hi == cfg.max_yaw_rate_rps
    rest = dynamic_window(0.0, 0.0, cfg)
    assert rest.v_lo == 0.0  # no reversing inside DWA
    reversing = dynamic_window(-0.1, 0.0, cfg)
    assert reversing.v_lo == reversing.v_hi == pytest.approx(-0.05)  # one braking step
    capped = dynamic_window(0.3, 0.0, cfg, v_cap=0.1)
    assert (
        capped.v_hi == capped.v_lo == pytest.approx(0.25)
    )  # a cap never demands more than braking


def test_samples_cover_the_window_and_include_straight():
    win = dynamic_window(0.2, 0.1, CFG)
    v, w = sample_window(win, CFG)
    assert len(v) == len(w) == CFG.v_samples * (CFG.w_samples + 1)
    assert v.min() == pytest.approx(win.v_lo) and v.max() == pytest.approx(win.v_hi)
    assert w.min() == pytest.approx(win.w_lo) and w.max() == pytest.approx(win.w_hi)
    assert (w == 0.0).any()


def test_obstacle_arrays_are_normalised_and_checked():
    assert as_obstacles(None).shape == (0, 5)
    assert as_obstacles([[1.0, 2.0, 0.2]]).tolist() == [[1.0, 2.0, 0.2, 0.0, 0.0]]
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        as_obstacles(np.zeros((2, 4)))
    with pytest.raises(ValueError, match="NaN"):
        as_obstacles([[np.nan, 0.0, 0.1]])
    with pytest.raises(ValueError, match="radii"):
        as_obstacles([[0.0, 0.0, -0.1]])


# --------------------------------------------------------------------------- admissibility


def _reference_admissible(pose, v, w, obstacles, cfg):
    """Fox's rule, independently: step the pose, find the first step closer than the
    keep-out distance, and require v^2 <= 2 a (distance before it - v T)."""
    T = cfg.control_period_s
    p = pose
    for k in range(1, cfg.rollout_steps + 1):
        p = integrate_pose(pose, v, w, k * cfg.dt_s)
        clear = min(math.hypot(p[0] - ox, p[1] - oy) - r for ox, oy, r in obstacles)
        if clear < cfg.keep_out_m:
            free = v * cfg.dt_s * (k - 1)
            return v * v <= 2.0 * cfg.max_accel_mps2 * max(free - v * T, 0.0)
    return True


@pytest.mark.parametrize("v0", [0.1, 0.3, 0.4])
def test_admissibility_matches_the_braking_rule(v0):
    obstacles = [(0.55, 0.0, 0.2), (0.6, 0.5, 0.15)]
    pose = (0.0, 0.0, 0.0)
    res = evaluate(pose, (v0, 0.0), (5.0, 0.0), as_obstacles(obstacles), OPEN, CFG)
    for k in range(len(res.samples_v)):
        ref = _reference_admissible(
            pose, res.samples_v[k], res.samples_w[k], obstacles, CFG
        )
        assert bool(res.admissible[k]) == ref, (res.samples_v[k], res.samples_w[k])
    if v0 >= 0.3:
        assert not res.admissible.all()  # too fast to stop for some headings
    if res.found:
        assert _reference_admissible(pose, res.v, res.w, obstacles, CFG)


def test_best_command_heads_for_the_goal_in_open_space():
    res = evaluate(
        (0.0, 0.0, 0.0), (0.2, 0.0), (5.0, 0.0), as_obstacles(None), OPEN, CFG
    )
    assert res.v == pytest.approx(0.25)  # accelerate by one step
    assert abs(res.w) < 1e-9
    left = evaluate(
        (0.0, 0.0, 0.0), (0.0, 0.0), (0.0, 5.0), as_obstacles(None), OPEN, CFG
    )
    assert left.w > 0.2  # goal to the left: turn counter-clockwise


def test_robot_already_inside_the_margin_may_move_but_not_closer():
    # an obstacle appeared beside the robot, 0.02 m from its surface (margin 0.05 m)
    obstacles = as_obstacles(
        [[0.37, 0.0, 0.2]]
    )  # centre-to-surface 0.17 < keep-out 0.2
    res = evaluate(
        (0.0, 0.0, math.pi / 2), (0.0, 0.0), (0.0, 5.0), obstacles, OPEN, CFG
    )
    assert res.found and res.v > 0.0  # not frozen: it drives on, away from the obstacle
    assert res.current_clearance == pytest.approx(0.17)
    assert res.min_clearance[res.best_index] >= 0.17 - 1e-3
    # a rollout into the obstacle is out even though it stays above the old clearance at first
    into = evaluate((0.0, 0.0, 0.0), (0.0, 0.0), (5.0, 0.0), obstacles, OPEN, CFG)
    assert into.found and into.v == 0.0  # only turning in place is left


def test_no_admissible_rollout_means_full_braking():
    # 0.4 m/s straight at a wall 0.3 m ahead: nothing in the window can stop in time
    space = FreeSpace.from_corridors(
        [((-5.0, 0.0), (0.0, 0.0), 1.2)]
    )  # cap wall at x = 0.6
    res = evaluate(
        (0.3, 0.0, 0.0), (0.4, 0.0), (0.0, 0.0), as_obstacles(None), space, CFG
    )
    assert not res.found and res.best_index is None
    assert res.v == pytest.approx(0.35) and res.w == 0.0


def test_side_constraint_keeps_the_committed_side():
    obstacles = as_obstacles([[1.0, 0.0, 0.2]])  # dead ahead, on the way to the goal
    wide = FreeSpace.from_corridors([((-1.0, 0.0), (6.0, 0.0), 3.0)])
    for side in (1, -1):
        res = evaluate(
            (0.0, 0.0, 0.0),
            (0.2, 0.0),
            (5.0, 0.0),
            obstacles,
            wide,
            CFG,
            side=SideConstraint((1.0, 0.0), side),
            vortex=Vortex(0, side),
        )
        assert res.found and not res.side_filter_fallback
        assert np.sign(res.w) == side  # turn towards the committed side


def test_drive_limit_removes_rollouts_the_wheels_cannot_do():
    limit = DriveLimit.from_wheels(0.065, 0.16, 100.0)  # 0.34 m/s per wheel
    res = evaluate(
        (0.0, 0.0, 0.0),
        (0.3, 0.0),
        (0.0, 3.0),
        as_obstacles(None),
        OPEN,
        CFG,
        drive_limit=limit,
    )
    wheel = np.abs(res.samples_v) + np.abs(res.samples_w) * 0.08
    assert not res.admissible[wheel > limit.max_wheel_speed_mps + 1e-9].any()
    assert res.found


def test_evaluate_is_deterministic():
    obstacles = as_obstacles([[1.0, 0.1, 0.2], [2.0, -0.3, 0.1]])
    a = evaluate((0.0, 0.0, 0.1), (0.2, 0.1), (4.0, 0.0), obstacles, OPEN, CFG)
    b = evaluate((0.0, 0.0, 0.1), (0.2, 0.1), (4.0, 0.0), obstacles, OPEN, CFG)
    assert (a.v, a.w) == (b.v, b.w)
    np.testing.assert_array_equal(a.score, b.score)


# --------------------------------------------------------------------------- APF


def test_attraction_is_a_quadratic_well_with_a_capped_pull():
    cfg = ApfConfig(attraction_gain=2.0, attraction_saturation_m=1.0)
    f = attractive_force(np.array([[0.0, 0.0], [0.0, 0.0]]), np.array([0.5, 0.0]), cfg)
    assert f[0].tolist() == pytest.approx([1.0, 0.0])
    far = attractive_force(np.array([[0.0, 0.0]]), np.array([0.0, 4.0]), cfg)
    assert far[0].tolist() == pytest.approx(
        [0.0, 2.0]
    )  # gain x saturation, pointing at it


def test_repulsion_follows_khatib_within_the_influence_distance():
    cfg = ApfConfig(repulsion_gain=0.05, influence_distance_m=0.5)
    obs = as_obstacles([[1.0, 0.0, 0.2]])
    pts = np.array([[0.35, 0.0], [0.0, 0.0]])  # clearance 0.3 and 0.65 (robot r 0.15)
    f = repulsive_force(pts, obs, np.zeros((0, 2, 2)), 0.15, cfg)
    d = 0.3
    expected = 0.05 * (1 / d - 1 / 0.5) / d**2
    assert f[0].tolist() == pytest.approx([-expected, 0.0])
    assert f[1].tolist() == [0.0, 0.0]  # beyond d0: nothing
    wall = np.array([[[-1.0, 0.4], [1.0, 0.4]]])  # wall 0.4 above: clearance 0.25
    fw = repulsive_force(np.array([[0.0, 0.0]]), as_obstacles(None), wall, 0.15, cfg)
    d = 0.25
    assert fw[0].tolist() == pytest.approx([0.0, -0.05 * (1 / d - 1 / 0.5) / d**2])


def test_vortex_turns_the_field_around_the_committed_side():
    cfg = ApfConfig()
    obs = as_obstacles([[1.0, 0.0, 0.2]])
    p = np.array([[0.5, 0.0]])  # dead ahead of the robot, on the symmetry axis
    plain = apf_force(p, np.array([3.0, 0.0]), obs, np.zeros((0, 2, 2)), 0.15, cfg)
    assert plain[0, 1] == pytest.approx(0.0)  # the symmetric local minimum: no side
    left = apf_force(
        p, np.array([3.0, 0.0]), obs, np.zeros((0, 2, 2)), 0.15, cfg, Vortex(0, 1)
    )
    right = apf_force(
        p, np.array([3.0, 0.0]), obs, np.zeros((0, 2, 2)), 0.15, cfg, Vortex(0, -1)
    )
    assert left[0, 1] > 0.1 and right[0, 1] < -0.1
    assert left[0, 1] == pytest.approx(-right[0, 1])


# --------------------------------------------------------------------------- config


def test_config_defaults_are_valid_and_strict():
    cfg = AvoidanceConfig()
    assert cfg.rollout_steps == 20 and cfg.keep_out_m == pytest.approx(0.2)
    with pytest.raises(ValidationError, match="extra"):
        AvoidanceConfig(max_sped_mps=0.3)
    with pytest.raises(ValidationError):
        cfg.max_speed_mps = 1.0  # frozen


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"horizon_s": 1.05, "dt_s": 0.1}, "whole number of dt_s"),
        ({"horizon_s": 0.05, "dt_s": 0.1}, "at least dt_s"),
        ({"dt_s": 0.5, "horizon_s": 2.0}, "skip over obstacles"),
        ({"control_period_s": 3.0}, "control_period_s"),
        ({"default_corridor_width_m": 0.35}, "no room for the robot"),
        (
            {"weights": {"heading": 0, "clearance": 0, "speed": 0, "potential": 0}},
            "all of",
        ),
        (
            {"apf": {"min_distance_m": 0.6, "influence_distance_m": 0.5}},
            "min_distance_m",
        ),
        ({"recovery": {"sequence": ["wait", "wait"]}}, "twice"),
        ({"recovery": {"backup_speed_mps": 0.9}}, "backup_speed_mps"),
        ({"max_speed_mps": 0.0}, "greater than 0"),
    ],
)
def test_config_errors_name_the_option(kwargs, message):
    with pytest.raises(ValidationError, match=message):
        AvoidanceConfig(**kwargs)


def test_drive_limits_check_against_the_wheels():
    cfg = AvoidanceConfig(max_speed_mps=0.4, max_yaw_rate_rps=1.5)
    check_drive_limits(cfg, 0.065, 0.16, 200.0)  # 0.68 m/s wheels: fine
    with pytest.raises(ValueError, match="max_speed_mps"):
        check_drive_limits(cfg, 0.065, 0.16, 100.0)  # 0.34 m/s wheels
    with pytest.raises(ValueError, match="max_yaw_rate_rps"):
        check_drive_limits(cfg, 0.065, 0.6, 130.0)  # wide track: slow in-place turns
