"""A person walking head-on down the corridor: the robot gives way (scenarios/head_on_walker),
over 20 seeds, in virtual time; and someone too wide to pass beside in the corridor
(scenarios/head_on_wide_walker): the robot backs off to the junction and steps aside."""

from __future__ import annotations

import pytest

from alpha_n_daemon import exit_codes
from alpha_n_daemon.config import load_config
from tests.sim.harness import REPO, make_daemon

SEEDS = range(1, 21)


def scenario(seed: int, name: str = "head_on_walker"):
    cfg = load_config(REPO / "scenarios" / f"{name}.toml")
    return cfg.model_copy(update={"simulation": cfg.simulation.model_copy(update={"seed": seed})})


def test_the_scenario_is_a_head_on_walk_down_a_1_2_m_corridor():
    cfg = scenario(1)
    (walker,) = cfg.simulation.obstacles
    (mission,) = cfg.missions
    assert (mission.source, mission.destination) == ("D", "E")
    d, e = (next(n for n in cfg.map.nodes if n.id == i) for i in ("D", "E"))
    # on the centre line of D-E, starting ahead of the robot and walking towards it
    assert walker.row == walker.to_row == d.row == e.row
    assert walker.col >= e.col and walker.to_col <= d.col
    assert walker.speed_mps == 0.3 and walker.appear_at_s == 0.0
    assert cfg.map.corridor_width_m == 1.2 and cfg.robot.cruise_speed_mps == 0.3


@pytest.mark.parametrize("seed", SEEDS)
async def test_the_robot_gives_way_to_a_person_walking_head_on(seed):
    daemon = make_daemon(scenario(seed))
    assert await daemon.run() == exit_codes.OK
    (m,) = daemon.executor.results
    assert m.status == "completed", m.failure
    assert m.collisions == 0  # neither the person nor a wall
    assert daemon.devices.world.wall_contacts == 0
    assert m.min_clearance_m is not None and m.min_clearance_m > 0.02
    assert m.blocked_edges == [] and m.replans == []  # it let them pass, did not go round
    assert m.visited[0] == "D" and m.visited[-1] == "E"


@pytest.mark.parametrize("seed", range(1, 6))
async def test_with_no_room_beside_the_person_the_robot_backs_off_and_steps_aside(seed):
    daemon = make_daemon(scenario(seed, "head_on_wide_walker"))
    assert await daemon.run() == exit_codes.OK
    (m,) = daemon.executor.results
    assert m.status == "completed", m.failure
    assert m.collisions == 0 and daemon.devices.world.wall_contacts == 0
    assert m.min_clearance_m is not None and m.min_clearance_m > 0.02
    assert m.blocked_edges == [] and m.replans == []
