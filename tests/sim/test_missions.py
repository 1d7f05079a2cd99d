"""Delivery missions end to end in the simulated world (virtual time)."""

from __future__ import annotations

import json

import pytest

from alpha_n_daemon.config import validate_config
from tests.sim.harness import RELIABLE_SIM, config, config_raw, grid_map, make_daemon


async def test_shipped_mission_delivers_and_returns(tmp_path):
    report = tmp_path / "r.json"
    daemon = make_daemon(config(RELIABLE_SIM), report)
    assert await daemon.run() == 0
    (m,) = json.loads(report.read_text())["missions"]
    assert m["status"] == "completed" and m["failure"] is None
    assert m["route"] == ["A", "D", "E", "F"] and m["return_route"] == ["F", "E", "D", "A"]
    assert m["visited"] == m["route"] + m["return_route"][1:]
    assert m["sim_time_s"] > 120 + 2 * 19 / 0.3 * 0.9  # the wait plus two trips at cruise
    assert m["distance_m"] == pytest.approx(38, rel=0.03)
    assert m["collisions"] == 0 and m["tags_missed"] == []
    # the robot really is back on the source's tag
    world = daemon.devices.world
    assert ((world.x, world.y) == pytest.approx((0, 0), abs=0.06))


@pytest.mark.parametrize("destination,wait_s", [("B", 0.0), ("C", 0.0), ("C", 5.0)])
async def test_turning_round_on_the_destination_tag_keeps_the_heading(destination, wait_s):
    # Noise-free, so every tag must be read: the return starts with a turn-around on the
    # destination's tag, a pass that leaves the field where it entered it. Its chord (a few
    # millimetres of noise) once turned the heading 4 degrees, and the robot got lost.
    cfg = config(RELIABLE_SIM, {"missions": [
        {"source": "A", "destination": destination, "wait_s": wait_s}]})
    daemon = make_daemon(cfg)
    assert await daemon.run() == 0
    (m,) = daemon.executor.results
    assert m.status == "completed", m.failure
    assert m.tags_missed == [] and m.corridor_tags_missed == [] and m.relocations == 0


@pytest.mark.parametrize("source,destination", [
    ("R0C0", "R2C3"),
    ("R2C0", "R0C2"),
    ("R1C3", "R1C0"),
])
async def test_missions_on_a_grid_map_follow_the_plan(source, destination):
    # three corridors of the middle row missing: some routes must go round
    floor = grid_map(3, 4, missing=(("R1C1", "R1C2"), ("R1C2", "R1C3"), ("R1C0", "R1C1")))
    cfg = config(RELIABLE_SIM, {"map": floor, "missions": [
        {"source": source, "destination": destination, "wait_s": 5}]})
    daemon = make_daemon(cfg)
    assert await daemon.run() == 0
    (m,) = daemon.executor.results
    assert m.status == "completed", m.failure
    # a real route: consecutive nodes share a corridor, ends as asked
    assert m.route[0] == source and m.route[-1] == destination
    assert m.return_route == m.route[::-1]
    assert m.visited == m.route + m.return_route[1:]
    assert m.collisions == 0


async def test_one_way_corridors_and_several_missions():
    floor = {"cell_size_m": 1.0, "nodes": [
        {"id": "A", "row": 0, "col": 0}, {"id": "B", "row": 0, "col": 4},
        {"id": "C", "row": 3, "col": 4}, {"id": "D", "row": 3, "col": 0}],
        "edges": [{"from": "A", "to": "B", "bidirectional": False},
                  {"from": "B", "to": "C", "bidirectional": False},
                  {"from": "C", "to": "D"}, {"from": "D", "to": "A", "weight_m": 9.0}]}
    cfg = config(RELIABLE_SIM, {"map": floor, "missions": [
        {"source": "A", "destination": "B", "wait_s": 10},
        {"source": "A", "destination": "C", "wait_s": 0, "return_to_source": False}]})
    daemon = make_daemon(cfg)
    assert await daemon.run() == 0
    first, second = daemon.executor.results
    assert first.route == ["A", "B"] and first.return_route == ["B", "C", "D", "A"]
    assert first.visited == ["A", "B", "C", "D", "A"]
    assert second.route == ["A", "B", "C"] and second.return_route == []
    assert second.visited == ["A", "B", "C"] and second.status == "completed"


async def test_nodes_without_a_tag_are_driven_by_odometry_alone():
    raw = config_raw(RELIABLE_SIM)
    for node in raw["map"]["nodes"]:
        if node["id"] == "E":
            node["tag"] = False
    daemon = make_daemon(validate_config(raw))
    assert await daemon.run() == 0
    (m,) = daemon.executor.results
    assert m.status == "completed" and m.relocations == 0
    assert m.visited == ["A", "D", "F", "D", "A"] and m.tags_missed == []


def test_same_seed_same_run():
    """Two runs on fresh loops with the same seed are identical, drift and all."""
    import asyncio

    from alpha_n_daemon.runtime.virtual_time import VirtualTimeLoop

    runs = []
    for _ in range(2):
        daemon = make_daemon(config({"simulation": {"seed": 11, "wheel_slip": 0.002}}))
        with asyncio.Runner(loop_factory=VirtualTimeLoop) as runner:
            runner.run(daemon.run())
        world = daemon.devices.world
        (m,) = daemon.executor.results
        runs.append((world.x, world.y, world.theta, m.visited, m.sim_time_s))
    assert runs[0] == runs[1]
