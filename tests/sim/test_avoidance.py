"""Obstacle avoidance and re-planning in whole simulated missions (virtual time)."""

from __future__ import annotations

import math

from alpha_n_daemon import exit_codes
from alpha_n_daemon.config import load_config
from tests.sim.harness import CALIBRATED, REPO, make_daemon


def scenario(name: str, **runtime):
    """A scenario file from scenarios/ (the same ones `alpha-n run --config` runs)."""
    cfg = load_config(REPO / "scenarios" / f"{name}.toml")
    if runtime:
        cfg = cfg.model_copy(update={"runtime": cfg.runtime.model_copy(update=runtime)})
    return cfg

# corridor D-E runs along row 6 from col 0 to col 5; it is 1.2 m wide


async def run(cfg):
    """Run the daemon; (daemon, exit code, smallest footprint-to-obstacle gap per mission)."""
    daemon = make_daemon(cfg)
    code = await daemon.run()
    gaps = [m.min_clearance_m for m in daemon.executor.results if m.min_clearance_m is not None]
    return daemon, code, gaps or [math.inf]


async def test_a_box_half_way_across_a_wide_corridor_is_passed_without_contact():
    # 0.35 m south of the centre line, radius 0.2: a 0.75 m gap on the north side
    daemon, code, gaps = await run(scenario("box_in_corridor"))
    assert code == exit_codes.OK
    (m,) = daemon.executor.results
    assert m.status == "completed" and m.collisions == 0 and m.blocked_edges == []
    assert m.route == ["A", "D", "E", "F"]  # it drove round the box, no detour
    assert min(gaps) > 0.02


async def test_a_person_crossing_in_front_is_yielded_to():
    # walks north across corridor D-E at col 3 while the robot approaches from D
    daemon, code, gaps = await run(scenario("person_crossing"))
    assert code == exit_codes.OK
    (m,) = daemon.executor.results
    assert m.status == "completed" and m.collisions == 0 and m.blocked_edges == []
    assert min(gaps) > 0.0


async def test_a_fully_blocked_corridor_is_replanned_around_through_the_loop():
    daemon, code, gaps = await run(scenario("blocked_corridor"))
    assert code == exit_codes.OK
    (m,) = daemon.executor.results
    assert m.status == "completed" and m.collisions == 0
    assert m.blocked_edges == [["D", "E"]]
    assert m.replans[0] == ["D", "A", "B", "C", "F"]  # back to D, round the loop
    assert m.return_route == ["F", "C", "B", "A"]  # the closed corridor stays closed
    assert min(gaps) > 0.0


async def test_the_only_corridor_blocked_fails_safely_as_no_route():
    daemon, code, gaps = await run(scenario("only_corridor_blocked"))
    assert code == exit_codes.MISSION_FAILED
    (m,) = daemon.executor.results
    assert m.status == "failed" and m.failure.startswith("no route from 'E' to 'G'")
    assert m.blocked_edges == [["E", "G"], ["E", "G"]]  # closed, waited, looked again, closed
    assert m.sim_time_s < 200 and m.collisions == 0
    world = daemon.devices.world
    assert (world.left.duty, world.right.duty) == (0.0, 0.0)


async def test_cluttered_corridors_over_seeds():
    base = scenario("cluttered")
    completed = []
    for seed in (1, 2, 3):
        # avoidance alone: calibrated wheels (the localization benchmark covers the rest)
        cfg = base.model_copy(update={"simulation": base.simulation.model_copy(
            update={"seed": seed, **CALIBRATED})})
        daemon, code, gaps = await run(cfg)
        (m,) = daemon.executor.results
        assert min(gaps) > 0.0  # never touches the clutter
        if m.status == "completed":
            completed.append(seed)
            assert m.collisions == 0
    # a detour round clutter can still cost the robot a node's tag, and a search after it
    # may end lost (how often: scripts/bench_localization.py); avoidance never fails it
    assert len(completed) >= 2, completed
