"""The Grid Count Method: a route of nodes becomes grid moves the robot can drive.

Consecutive nodes of a route lie in one row or one column (corridors are straight), so each
leg is a heading (N/E/S/W) and a count of cells: the row-to-row or column-to-column distance
(paper section 3). The turn at the start of each leg is relative to the heading before it.
"""

from __future__ import annotations

import enum
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

from alpha_n_daemon.planning.floor_map import FloorMap

Heading = Literal["N", "E", "S", "W"]
HEADINGS: tuple[Heading, ...] = ("N", "E", "S", "W")  # clockwise order
#: heading in the world frame (radians counter-clockwise from east)
HEADING_RAD: dict[str, float] = {"E": 0.0, "N": 1.5707963267948966, "W": 3.141592653589793,
                                 "S": -1.5707963267948966}


class Turn(str, enum.Enum):
    STRAIGHT = "straight"
    RIGHT = "right"  # clockwise quarter turn
    ABOUT = "about"  # half turn
    LEFT = "left"  # counter-clockwise quarter turn

    @property
    def quarter_turns_clockwise(self) -> int:
        return {"straight": 0, "right": 1, "about": 2, "left": -1}[self.value]


@dataclass(frozen=True, slots=True)
class GridMove:
    from_node: str
    to_node: str
    heading: Heading
    cells: int
    length_m: float
    turn: Turn

    def as_dict(self) -> dict[str, object]:
        return {
            "from": self.from_node,
            "to": self.to_node,
            "heading": self.heading,
            "cells": self.cells,
            "length_m": self.length_m,
            "turn": self.turn.value,
        }


def heading_between(row_from: int, col_from: int, row_to: int, col_to: int) -> Heading:
    """Rows grow to the south, columns to the east."""
    if row_from == row_to and col_to != col_from:
        return "E" if col_to > col_from else "W"
    if col_from == col_to and row_to != row_from:
        return "S" if row_to > row_from else "N"
    raise ValueError(
        f"cells ({row_from},{col_from}) and ({row_to},{col_to}) are not on one straight line"
    )


def turn_between(before: Heading, after: Heading) -> Turn:
    steps = (HEADINGS.index(after) - HEADINGS.index(before)) % 4
    return (Turn.STRAIGHT, Turn.RIGHT, Turn.ABOUT, Turn.LEFT)[steps]


def grid_moves(
    floor_map: FloorMap, route: Sequence[str], start_heading: Heading | None = None
) -> list[GridMove]:
    """One move per corridor of the route. `start_heading` is where the robot faces before
    the first move; None means it already faces the first corridor."""
    moves: list[GridMove] = []
    heading = start_heading
    for a_id, b_id in zip(route, route[1:]):
        a, b = floor_map.node(a_id), floor_map.node(b_id)
        new_heading = heading_between(a.row, a.col, b.row, b.col)
        cells = abs(a.row - b.row) + abs(a.col - b.col)
        turn = Turn.STRAIGHT if heading is None else turn_between(heading, new_heading)
        moves.append(
            GridMove(a_id, b_id, new_heading, cells, cells * floor_map.cell_size_m, turn)
        )
        heading = new_heading
    return moves
