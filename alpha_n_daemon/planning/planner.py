"""The route planner the CLI and the path executor call."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from alpha_n_daemon.planning.dijkstra import NO_TARGET, dijkstra_csr, path_to
from alpha_n_daemon.planning.floor_map import FloorMap


class PlanningError(Exception):
    """A route cannot be planned; the message says why in one line."""


class UnknownNodeError(PlanningError):
    pass


class NoRouteError(PlanningError):
    pass


@dataclass(frozen=True, slots=True)
class Route:
    nodes: tuple[str, ...]
    cost_m: float


class RoutePlanner:
    def __init__(self, floor_map: FloorMap):
        self.map = floor_map

    def shortest_route(
        self,
        source: str,
        destination: str,
        blocked: Iterable[tuple[str, str]] = (),
    ) -> Route:
        """Shortest route by Dijkstra. `blocked` lists corridors (node pairs) that cannot be
        used; a physical blockage blocks a corridor in both directions."""
        for name, node_id in (("source", source), ("destination", destination)):
            if node_id not in self.map:
                raise UnknownNodeError(f"unknown {name} node {node_id!r}")
        mask = self.blocked_mask(blocked)
        s = self.map.node(source).index
        t = self.map.node(destination).index
        D, predecessor = dijkstra_csr(
            self.map.indptr, self.map.indices, self.map.weights, mask, s, t
        )
        path = path_to(predecessor, s, t)
        if not path:
            why = " with the blocked corridors avoided" if mask.any() else ""
            raise NoRouteError(f"no route from {source!r} to {destination!r}{why}")
        ids = tuple(self.map.nodes[i].id for i in path)
        return Route(ids, float(D[t]))

    def distances_from(self, source: str) -> np.ndarray:
        """D for every node (inf where unreachable), in map node order."""
        s = self.map.node(source).index
        D, _ = dijkstra_csr(
            self.map.indptr, self.map.indices, self.map.weights,
            np.zeros(len(self.map.weights), np.bool_), s, NO_TARGET,
        )
        return D

    def blocked_mask(self, blocked: Iterable[tuple[str, str]]) -> np.ndarray:
        mask = np.zeros(len(self.map.weights), np.bool_)
        for a, b in blocked:
            for pair in ((a, b), (b, a)):
                pos = self.map.arc_position(*pair)
                if pos is not None:
                    mask[pos] = True
        return mask
