"""The `[map]` section: rooms and junctions on a 2-D grid joined by straight corridors.

Rows grow to the south and columns to the east (row 0 is the north edge of the map). Only
the shape of each entry is checked here; whether the entries fit together (known node ids,
straight corridors, no duplicates) is checked by `check_map`, which can name the exact
entry that is wrong.
"""

from __future__ import annotations

import re
from collections.abc import Iterator

from pydantic import Field, field_validator

from alpha_n_daemon.config_base import StrictModel

NODE_ID_PATTERN = re.compile(r"^[A-Za-z0-9_-]{1,8}$")


class NodeConfig(StrictModel):
    """A room or a junction: a graph node placed on a grid cell."""

    id: str
    row: int = Field(ge=0)
    col: int = Field(ge=0)
    kind: str = "room"  # "room" | "junction": rooms take deliveries, junctions only route
    #: an RFID tag lies on the floor at this node (the robot expects and verifies it)
    tag: bool = True

    @field_validator("id")
    @classmethod
    def _id_fits_a_tag(cls, value: str) -> str:
        # Node ids are written into the RFID tags' 16-byte payload, so they stay short.
        if not NODE_ID_PATTERN.match(value):
            raise ValueError("must be 1-8 characters of letters, digits, '_' or '-'")
        return value

    @field_validator("kind")
    @classmethod
    def _known_kind(cls, value: str) -> str:
        if value not in ("room", "junction"):
            raise ValueError("must be 'room' or 'junction'")
        return value


class EdgeConfig(StrictModel):
    """A straight corridor between two nodes in the same row or the same column."""

    from_: str = Field(alias="from")
    to: str
    weight_m: float | None = None  # default: grid distance x cell_size_m
    bidirectional: bool = True
    width_m: float | None = Field(default=None, gt=0)  # default: [map] corridor_width_m

    @field_validator("weight_m")
    @classmethod
    def _positive_weight(cls, value: float | None) -> float | None:
        if value is not None and not value > 0:
            raise ValueError(f"must be a positive number of metres, got {value}")
        return value


class MapConfig(StrictModel):
    cell_size_m: float = Field(gt=0)
    corridor_width_m: float = Field(default=1.2, gt=0)
    nodes: list[NodeConfig] = Field(min_length=2)
    edges: list[EdgeConfig] = Field(min_length=1)


def check_map(cfg: MapConfig) -> Iterator[tuple[str, str]]:
    """Yield (location, problem) for every way the map's entries do not fit together."""
    positions: dict[str, tuple[int, int]] = {}
    cells: dict[tuple[int, int], str] = {}
    for i, node in enumerate(cfg.nodes):
        where = f"map.nodes[{i}].id"
        if node.id in positions:
            yield where, f"duplicate node id {node.id!r}"
            continue
        cell = (node.row, node.col)
        if cell in cells:
            yield f"map.nodes[{i}]", (
                f"node {node.id!r} is on the same cell (row {node.row}, col {node.col}) "
                f"as node {cells[cell]!r}"
            )
        positions[node.id] = cell
        cells.setdefault(cell, node.id)

    seen: dict[tuple[str, str], int] = {}
    for i, edge in enumerate(cfg.edges):
        where = f"map.edges[{i}]"
        unknown = False
        for key, node_id in (("from", edge.from_), ("to", edge.to)):
            if node_id not in positions:
                yield f"{where}.{key}", f"unknown node {node_id!r}"
                unknown = True
        if unknown:
            continue
        if edge.from_ == edge.to:
            yield where, f"joins node {edge.from_!r} to itself"
            continue
        (r1, c1), (r2, c2) = positions[edge.from_], positions[edge.to]
        if r1 != r2 and c1 != c2:
            yield where, (
                f"{edge.from_!r} (row {r1}, col {c1}) and {edge.to!r} (row {r2}, col {c2}) "
                "are not in the same row or column: a corridor must be straight"
            )
            continue
        for other_id, (r, c) in positions.items():
            if other_id in (edge.from_, edge.to):
                continue
            on_segment = (r1 == r2 == r and min(c1, c2) < c < max(c1, c2)) or (
                c1 == c2 == c and min(r1, r2) < r < max(r1, r2)
            )
            if on_segment:
                # A tag at that node would be read mid-corridor: the route must know it.
                yield where, (
                    f"corridor {edge.from_!r}-{edge.to!r} passes over node {other_id!r}; "
                    "split it into two edges"
                )
                break
        pairs = [(edge.from_, edge.to)]
        if edge.bidirectional:
            pairs.append((edge.to, edge.from_))
        for pair in pairs:
            if pair in seen:
                yield where, (
                    f"duplicates map.edges[{seen[pair]}]: corridor {pair[0]!r} -> {pair[1]!r} "
                    "is defined twice"
                )
                break
            seen[pair] = i
