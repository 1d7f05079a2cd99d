"""Obstacle avoidance and re-planning in whole simulated missions (virtual time)."""

from __future__ import annotations

import math

from alpha_n_daemon import exit_codes
from tests.sim.harness import RELIABLE_SIM, config, make_daemon

# corridor D-E runs along row 6 from col 0 to col 5; it is 1.2 m wide


def min_gap_tracker(daemon):
    """Smallest robot-footprint-to-obstacle gap over the run, sampled every sub-step."""
    gaps = []
    world = daemon.devices.world
    step = world._step

    def tracking(dt):
        step(dt)
        for ob in world.present_obstacles():
            gaps.append(math.hypot(world.x - ob.x, world.y - ob.y) - ob.radius_m
                        - world.cfg.robot.radius_m)

    world._step = tracking
    return gaps


async def run(cfg):
    daemon = make_daemon(cfg)
    gaps: list[float] = []

    def wrap(devices):
        nonlocal gaps
        gaps = min_gap_tracker(type("D", (), {"devices": devices})())
        return devices

    daemon.devices_factory = _wrapping(daemon.devices_factory, wrap)
    code = await daemon.run()
    return daemon, code, gaps


def _wrapping(factory, wrap):
    def built(*args):
        return wrap(factory(*args))
    return built


async def test_a_box_half_way_across_a_wide_corridor_is_passed_without_contact():
    # 0.35 m south of the centre line, radius 0.2: a 0.75 m gap on the north side
    cfg = config(RELIABLE_SIM, {"simulation": {"obstacles": [
        {"row": 6.35, "col": 2.5, "radius_m": 0.2, "cls": "box"}]}})
    daemon, code, gaps = await run(cfg)
    assert code == exit_codes.OK
    (m,) = daemon.executor.results
    assert m.status == "completed" and m.collisions == 0 and m.blocked_edges == []
    assert m.route == ["A", "D", "E", "F"]  # it drove round the box, no detour
    assert min(gaps) > 0.02


async def test_a_person_crossing_in_front_is_yielded_to():
    # walks north across corridor D-E at col 3 while the robot approaches from D
    cfg = config(RELIABLE_SIM, {"simulation": {"obstacles": [
        {"row": 8.0, "col": 3.0, "to_row": 4.0, "to_col": 3.0, "speed_mps": 0.6,
         "radius_m": 0.2, "cls": "person_legs", "appear_at_s": 24.0}]}})
    daemon, code, gaps = await run(cfg)
    assert code == exit_codes.OK
    (m,) = daemon.executor.results
    assert m.status == "completed" and m.collisions == 0 and m.blocked_edges == []
    assert min(gaps) > 0.0


async def test_a_fully_blocked_corridor_is_replanned_around_through_the_loop():
    cfg = config(RELIABLE_SIM, {
        "simulation": {"obstacles": [{"row": 6.0, "col": 2.5, "radius_m": 0.55}]},
        "runtime": {"replan_after_blocked_s": 10}})
    daemon, code, gaps = await run(cfg)
    assert code == exit_codes.OK
    (m,) = daemon.executor.results
    assert m.status == "completed" and m.collisions == 0
    assert m.blocked_edges == [["D", "E"]]
    assert m.replans[0] == ["D", "A", "B", "C", "F"]  # back to D, round the loop
    assert m.return_route == ["F", "C", "B", "A"]  # the closed corridor stays closed
    assert min(gaps) > 0.0


async def test_the_only_corridor_blocked_fails_safely_as_no_route():
    cfg = config(RELIABLE_SIM, {
        "missions": [{"source": "A", "destination": "G", "wait_s": 10}],
        "simulation": {"obstacles": [{"row": 8.0, "col": 5.0, "radius_m": 0.55}]},
        "runtime": {"replan_after_blocked_s": 10, "no_route_wait_s": 20}})
    daemon, code, gaps = await run(cfg)
    assert code == exit_codes.MISSION_FAILED
    (m,) = daemon.executor.results
    assert m.status == "failed" and m.failure.startswith("no route from 'E' to 'G'")
    assert m.blocked_edges == [["E", "G"], ["E", "G"]]  # closed, waited, looked again, closed
    assert m.sim_time_s < 200 and m.collisions == 0
    world = daemon.devices.world
    assert (world.left.duty, world.right.duty) == (0.0, 0.0)


async def test_cluttered_corridors_over_seeds():
    clutter = [{"row": 5.75, "col": 1.8, "radius_m": 0.15}, {"row": 6.3, "col": 3.4, "radius_m": 0.2},
               {"row": 5.7, "col": 8.0, "radius_m": 0.15}, {"row": 6.3, "col": 10.5, "radius_m": 0.2}]
    for seed in (1, 2, 3):
        cfg = config({"simulation": {"seed": seed, "wheel_slip": 0.001,
                                     "tag_read_probability": 1.0, "obstacles": clutter}})
        daemon, code, gaps = await run(cfg)
        (m,) = daemon.executor.results
        assert m.status == "completed", (seed, m.failure)
        assert m.collisions == 0 and min(gaps) > 0.0
