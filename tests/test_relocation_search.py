"""The relocation search's rectangle (driving/relocation.py): its growth is bounded where
the walls leave every lane too short."""

from __future__ import annotations

import warnings

from alpha_n_daemon.driving.relocation import MAX_HALF_LENGTH_M, ShuttleSearch
from alpha_n_daemon.navigation.geometry import free_space_from_floor_map
from alpha_n_daemon.planning import FloorMap
from tests.sim.harness import config
from tests.test_mission_machine import line_floor

FLOOR = FloorMap.from_config(config(line_floor()).map)
FREE = free_space_from_floor_map(FLOOR)  # corridors 1.2 m wide


def test_the_searched_rectangle_grows_no_longer_than_the_cap() -> None:
    # a keep-clear wider than the corridor: no lane ever fits, every call runs the rounds
    search = ShuttleSearch(200.0, 0.065, 0.15, (0.0, 0.0), 0.0, 0.09, 1.0, 0.3, FREE,
                           keep_clear_m=0.7)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # it used to overflow
        for _ in range(50):
            search._next_lane()
    assert search.rounds > 50
    assert search.half_length_m == MAX_HALF_LENGTH_M
