"""Grid Count Method moves on hand-checked routes."""

from __future__ import annotations

import pytest

from alpha_n_daemon.config import parse_config
from alpha_n_daemon.planning import FloorMap, Turn, grid_moves
from alpha_n_daemon.planning.grid_count import heading_between, turn_between
from tests.maps import map_toml, office_toml


def office() -> FloorMap:
    return FloorMap.from_config(parse_config(office_toml()).map)


def test_office_route_moves_by_hand():
    moves = grid_moves(office(), ["A", "D", "E", "F", "H"], start_heading="E")
    got = [(m.heading, m.cells, m.length_m, m.turn) for m in moves]
    assert got == [
        ("S", 6, 6.0, Turn.RIGHT),  # facing east, turn clockwise to face south
        ("E", 5, 5.0, Turn.LEFT),  # south to east is counter-clockwise
        ("E", 8, 8.0, Turn.STRAIGHT),
        ("S", 4, 4.0, Turn.RIGHT),
    ]


def test_backtrack_starts_with_an_about_turn():
    route = ["A", "D", "E", "F"]
    forward = grid_moves(office(), route, start_heading="N")
    back = grid_moves(office(), route[::-1], start_heading=forward[-1].heading)
    assert forward[0].turn is Turn.ABOUT  # facing north, first corridor goes south
    assert back[0].turn is Turn.ABOUT and back[0].heading == "W"
    assert [m.heading for m in back] == ["W", "W", "N"]


def test_cell_size_scales_lengths_and_no_start_heading_means_straight():
    fm = FloorMap.from_config(parse_config(map_toml([("A", 2, 0), ("B", 0, 0), ("C", 0, 3)],
                                                    [("A", "B"), ("B", "C")],
                                                    cell_size_m=0.5)).map)
    moves = grid_moves(fm, ["A", "B", "C"])
    assert [(m.heading, m.cells, m.length_m, m.turn) for m in moves] == [
        ("N", 2, 1.0, Turn.STRAIGHT), ("E", 3, 1.5, Turn.RIGHT)]


@pytest.mark.parametrize("before,after,turn", [
    ("N", "E", Turn.RIGHT), ("E", "S", Turn.RIGHT), ("S", "W", Turn.RIGHT), ("W", "N", Turn.RIGHT),
    ("N", "W", Turn.LEFT), ("W", "S", Turn.LEFT), ("N", "S", Turn.ABOUT), ("E", "W", Turn.ABOUT),
    ("S", "S", Turn.STRAIGHT)])
def test_turns(before, after, turn):
    assert turn_between(before, after) is turn


def test_headings_rows_grow_south():
    assert heading_between(3, 1, 1, 1) == "N"
    assert heading_between(1, 1, 3, 1) == "S"
    assert heading_between(1, 1, 1, 4) == "E"
    assert heading_between(1, 4, 1, 1) == "W"
    with pytest.raises(ValueError):
        heading_between(0, 0, 1, 1)
