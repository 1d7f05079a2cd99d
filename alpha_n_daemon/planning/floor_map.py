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

from alpha_n_daemon.map_config import MapConfig, spaced_tag_id, spaced_tag_offsets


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


@dataclass(frozen=True, slots=True)
class CorridorTag:
    """A tag on a corridor's floor, between the nodes `a` and `b` (a corridor is physical:
    the tag is passed in both directions of travel)."""

    id: str
    a: str
    b: str
    x: float
    y: float


class FloorMap:
    def __init__(
        self,
        nodes: Sequence[MapNode],
        arcs: Sequence[Corridor],
        cell_size_m: float,
        corridor_tags: Sequence[CorridorTag] = (),
    ):
        self.nodes: tuple[MapNode, ...] = tuple(nodes)
        self.cell_size_m = cell_size_m
        self._by_id = {n.id: n for n in self.nodes}
        self.corridor_tags: tuple[CorridorTag, ...] = tuple(corridor_tags)
        self._tag_by_id = {t.id: t for t in self.corridor_tags}
        self._tags_by_corridor: dict[frozenset[str], list[CorridorTag]] = {}
        for tag in self.corridor_tags:
            self._tags_by_corridor.setdefault(frozenset((tag.a, tag.b)), []).append(tag)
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
    def from_config(cls, cfg: MapConfig) -> FloorMap:
        """Build from a validated map section (config.check_map has passed)."""
        nodes = [MapNode(n.id, i, n.row, n.col, n.kind, n.tag) for i, n in enumerate(cfg.nodes)]
        by_id = {n.id: n for n in nodes}
        arcs: list[Corridor] = []
        tags: list[CorridorTag] = []
        cell = cfg.cell_size_m
        inner: dict[tuple[int, int], tuple[str, str]] = {}
        spaced: set[frozenset[str]] = set()
        for i, edge in enumerate(cfg.edges):
            a, b = by_id[edge.from_], by_id[edge.to]
            length = (abs(a.row - b.row) + abs(a.col - b.col)) * cfg.cell_size_m
            steps = round(length / cell)
            for k in range(1, steps):
                r = a.row + (b.row - a.row) * k // steps
                c = a.col + (b.col - a.col) * k // steps
                inner.setdefault((r, c), (a.id, b.id))
            spacing = cfg.tag_spacing_m if edge.tag_spacing_m is None else edge.tag_spacing_m
            if frozenset((a.id, b.id)) not in spaced:
                spaced.add(frozenset((a.id, b.id)))
                (xa, ya), (xb, yb) = (a.col * cell, -a.row * cell), (b.col * cell, -b.row * cell)
                for k, along in enumerate(spaced_tag_offsets(length, spacing), start=1):
                    f = along / length
                    tags.append(CorridorTag(spaced_tag_id(i, k), a.id, b.id,
                                            xa + f * (xb - xa), ya + f * (yb - ya)))
            weight = edge.weight_m if edge.weight_m is not None else length
            width = edge.width_m if edge.width_m is not None else cfg.corridor_width_m
            arcs.append(Corridor(a.id, b.id, weight, length, width))
            if edge.bidirectional:
                arcs.append(Corridor(b.id, a.id, weight, length, width))
        for tag in cfg.tags:
            a_id, b_id = inner[(tag.row, tag.col)]
            tags.append(CorridorTag(tag.id, a_id, b_id, tag.col * cell, -tag.row * cell))
        return cls(nodes, arcs, cfg.cell_size_m, tags)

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

    def is_tag(self, tag_id: str) -> bool:
        """A node's tag or a corridor tag of this map."""
        return tag_id in self._by_id or tag_id in self._tag_by_id

    def tag_position_m(self, tag_id: str) -> tuple[float, float]:
        """Where a tag (a node's or a corridor's) lies on the floor."""
        tag = self._tag_by_id.get(tag_id)
        return (tag.x, tag.y) if tag is not None else self.position_m(tag_id)

    def corridor_tag(self, tag_id: str) -> CorridorTag | None:
        return self._tag_by_id.get(tag_id)

    def tags_along(self, from_id: str, to_id: str) -> list[tuple[CorridorTag, float]]:
        """The corridor tags met driving from `from_id` to `to_id`, in order, each with its
        distance from `from_id`."""
        x0, y0 = self.position_m(from_id)
        tags = self._tags_by_corridor.get(frozenset((from_id, to_id)), [])
        return sorted(((t, abs(t.x - x0) + abs(t.y - y0)) for t in tags), key=lambda p: p[1])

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
