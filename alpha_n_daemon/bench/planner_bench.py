"""Planner benchmark: our Dijkstra against scipy.sparse.csgraph.dijkstra on one graph.

A building-sized floor: a square grid of about `nodes` junctions, 4-neighbour corridors with
random weights, a fraction of corridors missing. Both planners get the same CSR arrays;
each timing is the median of several sources, and the ratio is ours / scipy's.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from alpha_n_daemon.planning.dijkstra import NO_TARGET, dijkstra_csr
from alpha_n_daemon.planning.floor_map import Corridor, FloorMap, MapNode
from alpha_n_daemon.planning.planner import RoutePlanner


@dataclass(frozen=True)
class PlannerBenchResult:
    nodes: int
    arcs: int
    ours_s: float
    scipy_s: float
    point_to_point_s: float
    small_map_plan_s: float
    costs_agree: bool
    max_cost_diff: float

    @property
    def ratio(self) -> float:
        return self.ours_s / self.scipy_s


def grid_graph(
    nodes: int, missing: float, rng: np.random.Generator
) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
    """(n, tails, heads, weights) of a random grid floor, both directions of each corridor."""
    side = int(math.isqrt(nodes))
    idx = np.arange(side * side).reshape(side, side)
    east = np.stack([idx[:, :-1].ravel(), idx[:, 1:].ravel()], axis=1)
    south = np.stack([idx[:-1, :].ravel(), idx[1:, :].ravel()], axis=1)
    pairs = np.concatenate([east, south])
    pairs = pairs[rng.random(len(pairs)) >= missing]
    weights = np.round(rng.uniform(1.0, 10.0, len(pairs)), 2)
    tails = np.concatenate([pairs[:, 0], pairs[:, 1]])
    heads = np.concatenate([pairs[:, 1], pairs[:, 0]])
    return side * side, tails, heads, np.concatenate([weights, weights])


def to_csr(n: int, tails: np.ndarray, heads: np.ndarray, weights: np.ndarray):
    order = np.lexsort((heads, tails))
    indptr = np.zeros(n + 1, np.int64)
    np.add.at(indptr, tails + 1, 1)
    return np.cumsum(indptr), heads[order].astype(np.int64), weights[order].astype(np.float64)


def run_planner_bench(nodes: int = 100_000, missing: float = 0.1, sources: int = 7,
                      seed: int = 1) -> PlannerBenchResult:
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import dijkstra as scipy_dijkstra

    rng = np.random.default_rng(seed)
    n, tails, heads, weights = grid_graph(nodes, missing, rng)
    indptr, indices, arcs = to_csr(n, tails, heads, weights)
    graph = csr_matrix((arcs, indices, indptr), shape=(n, n))
    unblocked = np.zeros(len(arcs), np.bool_)
    dijkstra_csr(indptr, indices, arcs, unblocked, 0, NO_TARGET)  # compile / load cache

    ours, theirs, worst, agree = [], [], 0.0, True
    for s in rng.integers(0, n, sources):
        t0 = time.perf_counter()
        D, _ = dijkstra_csr(indptr, indices, arcs, unblocked, int(s), NO_TARGET)
        ours.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        # scipy-stubs type `indices` as an array only; scipy takes (and documents) an int
        D_ref = scipy_dijkstra(  # type: ignore[call-overload]
            graph, directed=True, indices=int(s), return_predecessors=True
        )[0]
        theirs.append(time.perf_counter() - t0)
        same_reach = np.array_equal(np.isinf(D), np.isinf(D_ref))
        finite = np.isfinite(D)
        diff = float(np.max(np.abs(D[finite] - D_ref[finite]))) if finite.any() else 0.0
        worst = max(worst, diff)
        agree = agree and same_reach and diff <= 1e-9 * max(1.0, float(D[finite].max()))

    # The library API end to end (blocked-edge mask, early exit at the target, route walk).
    floor = _floor_map_from_arrays(n, tails, heads, weights)
    planner = RoutePlanner(floor)
    a, b = floor.nodes[0].id, floor.nodes[-1].id
    p2p = []
    for _ in range(3):
        t0 = time.perf_counter()
        planner.shortest_route(a, b)
        p2p.append(time.perf_counter() - t0)

    small_n, st, sh, sw = grid_graph(400, missing, rng)
    small = RoutePlanner(_floor_map_from_arrays(small_n, st, sh, sw))
    small_times = []
    for _ in range(200):
        t0 = time.perf_counter()
        try:
            small.shortest_route(small.map.nodes[0].id, small.map.nodes[-1].id)
        except Exception:  # noqa: BLE001 - a random small map may be disconnected
            pass
        small_times.append(time.perf_counter() - t0)

    return PlannerBenchResult(
        nodes=n, arcs=len(arcs), ours_s=float(np.median(ours)), scipy_s=float(np.median(theirs)),
        point_to_point_s=float(np.median(p2p)), small_map_plan_s=float(np.median(small_times)),
        costs_agree=agree, max_cost_diff=worst,
    )


def _floor_map_from_arrays(n, tails, heads, weights) -> FloorMap:
    side = int(math.isqrt(n))
    nodes = [MapNode(f"n{i}", i, i // side, i % side, "junction") for i in range(n)]
    arcs = [Corridor(f"n{t}", f"n{h}", float(w), 1.0, 1.2)
            for t, h, w in zip(tails.tolist(), heads.tolist(), weights.tolist())]
    return FloorMap(nodes, arcs, cell_size_m=1.0)


def format_result(r: PlannerBenchResult) -> str:
    return "\n".join([
        f"planner benchmark: {r.nodes} nodes, {r.arcs} arcs (grid, random weights)",
        f"  scipy.sparse.csgraph.dijkstra  {r.scipy_s * 1e3:9.2f} ms  (single source, all nodes)",
        f"  alpha-n dijkstra_csr          {r.ours_s * 1e3:9.2f} ms  (same work)",
        f"  ratio ours/scipy              {r.ratio:9.2f}    (target <= 1.5)",
        f"  costs agree                   {'yes' if r.costs_agree else 'NO'} "
        f"(max diff {r.max_cost_diff:.3g} m)",
        f"  RoutePlanner corner to corner {r.point_to_point_s * 1e3:9.2f} ms  (early exit)",
        f"  small map (400 nodes) plan    {r.small_map_plan_s * 1e6:9.1f} us",
    ])
