"""The floor as a weighted directed graph in compressed sparse row form.

The paper's adjacency matrix `arcs[j][k]` (infinity where there is no corridor) is stored
sparsely: the arcs leaving node j are `indices[indptr[j]:indptr[j+1]]` with weights
`weights[...]`; an arc that is absent is the paper's infinity. Building a building-sized map
(100,000 nodes) this way takes memory proportional to the corridors, not to nodes squared.

World frame used by everything that moves: x to the east = col x cell_size_m, y to the north
= -row x cell_size_m, headings counter-clockwise from east in radians.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from alpha_n_daemon.map_config import MapConfig


@dataclass(frozen=True, slots=True)
class MapNode:
    id: str
    index: int
    row: int
    col: int
    kind: str
    tagged: bool = True


@dataclass(frozen=True, slots=True)
class Corridor:
    """A directed arc of the graph, with what the robot needs to drive it."""

    from_id: str
    to_id: str
    weight_m: float  # planning cost
    length_m: float  # physical length along the grid
    width_m: float


class FloorMap:
    def __init__(
        self,
        nodes: Sequence[MapNode],
        arcs: Sequence[Corridor],
        cell_size_m: float,
    ):
        self.nodes: tuple[MapNode, ...] = tuple(nodes)
        self.cell_size_m = cell_size_m
        self._by_id = {n.id: n for n in self.nodes}
        order = sorted(
            range(len(arcs)),
            key=lambda a: (self._by_id[arcs[a].from_id].index, self._by_id[arcs[a].to_id].index),
        )
        self.arcs: tuple[Corridor, ...] = tuple(arcs[a] for a in order)
        sources = np.fromiter((self._by_id[a.from_id].index for a in self.arcs), np.int64)
        self.indices = np.fromiter((self._by_id[a.to_id].index for a in self.arcs), np.int64)
        self.weights = np.fromiter((a.weight_m for a in self.arcs), np.float64)
        self.indptr = np.zeros(len(self.nodes) + 1, np.int64)
        np.add.at(self.indptr, sources + 1, 1)
        np.cumsum(self.indptr, out=self.indptr)
        self._arc_index = {(a.from_id, a.to_id): i for i, a in enumerate(self.arcs)}

    @classmethod
    def from_config(cls, cfg: MapConfig) -> "FloorMap":
        """Build from a validated map section (config.check_map has passed)."""
        nodes = [MapNode(n.id, i, n.row, n.col, n.kind, n.tag) for i, n in enumerate(cfg.nodes)]
        by_id = {n.id: n for n in nodes}
        arcs: list[Corridor] = []
        for edge in cfg.edges:
            a, b = by_id[edge.from_], by_id[edge.to]
            length = (abs(a.row - b.row) + abs(a.col - b.col)) * cfg.cell_size_m
            weight = edge.weight_m if edge.weight_m is not None else length
            width = edge.width_m if edge.width_m is not None else cfg.corridor_width_m
            arcs.append(Corridor(a.id, b.id, weight, length, width))
            if edge.bidirectional:
                arcs.append(Corridor(b.id, a.id, weight, length, width))
        return cls(nodes, arcs, cfg.cell_size_m)

    def __contains__(self, node_id: object) -> bool:
        return node_id in self._by_id

    def node(self, node_id: str) -> MapNode:
        return self._by_id[node_id]

    def arc(self, from_id: str, to_id: str) -> Corridor | None:
        i = self._arc_index.get((from_id, to_id))
        return None if i is None else self.arcs[i]

    def arc_position(self, from_id: str, to_id: str) -> int | None:
        """Index of the arc in the CSR arrays (None if there is no such corridor)."""
        return self._arc_index.get((from_id, to_id))

    def position_m(self, node_id: str) -> tuple[float, float]:
        node = self._by_id[node_id]
        return node.col * self.cell_size_m, -node.row * self.cell_size_m

    def corridors(self) -> list[Corridor]:
        """Each physical corridor once (one arc of every pair of opposite arcs)."""
        seen: set[frozenset[str]] = set()
        out = []
        for arc in self.arcs:
            key = frozenset((arc.from_id, arc.to_id))
            if key not in seen:
                seen.add(key)
                out.append(arc)
        return out
