"""Dijkstra against networkx on many random graphs; blocked corridors; directed edges."""

from __future__ import annotations

import networkx as nx
import numpy as np
import pytest

from alpha_n_daemon.config import parse_config
from alpha_n_daemon.planning import FloorMap, NoRouteError, RoutePlanner, UnknownNodeError
from alpha_n_daemon.planning.dijkstra import NO_TARGET, dijkstra_csr
from tests.maps import map_toml, office_toml


def random_grid_map(rng: np.random.Generator, side: int):
    """Nodes on a side x side grid; random straight corridors (some one-way, some heavy)."""
    nodes = [(f"n{r}_{c}", r, c) for r in range(side) for c in range(side)]
    edges = []
    for r in range(side):
        for c in range(side):
            for dr, dc in ((0, 1), (1, 0)):
                if r + dr < side and c + dc < side and rng.random() < 0.75:
                    a, b = f"n{r}_{c}", f"n{r + dr}_{c + dc}"
                    weight = (
                        float(np.round(rng.uniform(0.5, 9.0), 3)) if rng.random() < 0.5 else None
                    )
                    if rng.random() < 0.2:
                        a, b = b, a
                    edges.append((a, b, weight, rng.random() > 0.25))
    return nodes, edges


def reference_graph(nodes, edges, cell=1.0) -> nx.DiGraph:
    pos = {n: (r, c) for n, r, c in nodes}
    g = nx.DiGraph()
    g.add_nodes_from(pos)
    for a, b, w, both in edges:
        if w is None:
            w = (abs(pos[a][0] - pos[b][0]) + abs(pos[a][1] - pos[b][1])) * cell
        g.add_edge(a, b, weight=w)
        if both:
            g.add_edge(b, a, weight=w)
    return g


@pytest.mark.parametrize("seed", range(40))
def test_costs_match_networkx_on_random_graphs(seed):
    rng = np.random.default_rng(seed)
    nodes, edges = random_grid_map(rng, side=int(rng.integers(3, 8)))
    if not edges:
        pytest.skip("empty draw")
    cfg = parse_config(map_toml(nodes, edges))
    planner = RoutePlanner(FloorMap.from_config(cfg.map))
    ref = reference_graph(nodes, edges)
    ids = [n for n, _, _ in nodes]
    for _ in range(6):
        s, t = rng.choice(ids, 2, replace=False)
        try:
            expected = nx.dijkstra_path_length(ref, s, t)
        except nx.NetworkXNoPath:
            with pytest.raises(NoRouteError):
                planner.shortest_route(s, t)
            continue
        route = planner.shortest_route(s, t)
        assert route.cost_m == pytest.approx(expected, abs=1e-9)
        # the route itself is a real path with exactly that cost
        assert route.nodes[0] == s and route.nodes[-1] == t
        assert sum(ref[a][b]["weight"] for a, b in zip(route.nodes, route.nodes[1:])) == \
            pytest.approx(route.cost_m)
    # all-node distances as well
    D = planner.distances_from(ids[0])
    lengths = nx.single_source_dijkstra_path_length(ref, ids[0])
    for node in planner.map.nodes:
        assert D[node.index] == pytest.approx(lengths.get(node.id, np.inf))


def test_matches_scipy_on_a_larger_graph():
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import dijkstra

    from alpha_n_daemon.bench.planner_bench import grid_graph, to_csr

    n, tails, heads, weights = grid_graph(2500, 0.15, np.random.default_rng(3))
    indptr, indices, arcs = to_csr(n, tails, heads, weights)
    for source in (0, 777, 2499):
        D, _ = dijkstra_csr(indptr, indices, arcs, np.zeros(len(arcs), np.bool_), source, NO_TARGET)
        ref = dijkstra(csr_matrix((arcs, indices, indptr), shape=(n, n)), indices=source)
        np.testing.assert_allclose(D, ref)


def office_planner() -> RoutePlanner:
    return RoutePlanner(FloorMap.from_config(parse_config(office_toml()).map))


def test_office_routes_both_ways_and_the_loop():
    planner = office_planner()
    there = planner.shortest_route("A", "F")
    back = planner.shortest_route("F", "A")
    assert there.nodes == ("A", "D", "E", "F") and there.cost_m == 19
    assert back.nodes == tuple(reversed(there.nodes)) and back.cost_m == 19
    # block the shortest route's middle corridor: the loop's other side wins
    detour = planner.shortest_route("A", "F", blocked=[("E", "D")])
    assert detour.nodes == ("A", "B", "C", "F") and detour.cost_m == 20.5


def test_no_route_when_blocked_and_unknown_nodes():
    planner = office_planner()
    with pytest.raises(NoRouteError, match="blocked"):
        planner.shortest_route("A", "G", blocked=[("E", "G")])
    with pytest.raises(UnknownNodeError, match="unknown source node 'Q'"):
        planner.shortest_route("Q", "A")


def test_directed_edges_are_honoured():
    text = map_toml([("A", 0, 0), ("B", 0, 4), ("C", 3, 4), ("D", 3, 0)],
                    [("A", "B", None, False), ("B", "C", None, False), ("C", "D"), ("D", "A")])
    planner = RoutePlanner(FloorMap.from_config(parse_config(text).map))
    assert planner.shortest_route("A", "B").nodes == ("A", "B")
    # B -> A must go round: the corridor A -> B is one-way
    assert planner.shortest_route("B", "A").nodes == ("B", "C", "D", "A")
    assert planner.shortest_route("B", "A").cost_m == 3 + 4 + 3


def test_same_source_and_destination_is_a_zero_route():
    route = office_planner().shortest_route("C", "C")
    assert route.nodes == ("C",) and route.cost_m == 0
