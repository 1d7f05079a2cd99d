"""Seeded generators of floor maps for experiments and benchmarks.

Every generator is deterministic for its seed (one numpy Generator, seeded with the family's
salt and the seed, so the families' streams never coincide) and returns the `[map]` section
as a plain dict, ready for `alpha_n_daemon.config.validate_config`, plus missions whose route
exists (checked with the route planner). Four floor families:

- `grid_floor`: an irregular lattice of junctions with up to a quarter of its corridors
  removed (the floor stays connected and keeps at least half its loops);
- `corridor_floor`: a tree of long straight corridors (each edge up to 12 m) ending in dead
  ends;
- `oneway_floor`: a rectangular one-way loop (`bidirectional = false`, clockwise or
  counter-clockwise) with two-way spurs to rooms;
- `office_floor`: a spine corridor (sometimes two, joined into a loop) with rooms off it on
  short doors, some of them bent.

`path_floor` builds the experiments' path: one chain of nodes of a given total length and
number of straight legs, each joined to the next by a 90-degree turn, with a given number of
tags on it in total (the nodes' tags plus corridor tags in `[[map.tags]]`).

Cells are 1-2 m, corridors 1.0-1.5 m wide. Two corridors that do not share a node keep their
centre lines at least `MIN_SEPARATION_M` apart, so their free space never merges.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from alpha_n_daemon.config import load_config
from alpha_n_daemon.map_config import MapConfig
from alpha_n_daemon.planning import FloorMap, RoutePlanner
from alpha_n_daemon.planning.planner import PlanningError

#: the cell sizes generators draw from (each divides 40 m and 60 m into whole cells or nearly)
CELL_SIZES_M = (1.0, 1.25, 1.5, 2.0)
CORRIDOR_WIDTH_M = (1.0, 1.5)
#: centre line to centre line, between corridors that share no node
MIN_SEPARATION_M = 2.0
MAX_CORRIDOR_M = 12.0
#: the shipped config: the other sections of every generated config by default
SHIPPED_CONFIG = Path(__file__).absolute().parents[2] / "config.toml"

_SALT = {"grid": 11, "corridors": 12, "oneway": 13, "office": 14, "path": 15}
_DIRS = {"N": (-1, 0), "E": (0, 1), "S": (1, 0), "W": (0, -1)}  # (drow, dcol)
_LEFT = {"N": "W", "W": "S", "S": "E", "E": "N"}
_RIGHT = {v: k for k, v in _LEFT.items()}


class Floor(NamedTuple):
    """A generated floor: the `[map]` section and missions (source, destination) that have
    a route."""

    map: dict[str, Any]
    missions: list[tuple[str, str]]


@dataclass(frozen=True)
class PathFloor:
    """A single path: nodes P0 (source) ... Pn (destination) joined by n straight legs."""

    map: dict[str, Any]
    nodes: tuple[str, ...]
    cells: tuple[tuple[int, int], ...]  # (row, col) of each node
    leg_cells: tuple[int, ...]  # length of each leg in cells
    headings: tuple[str, ...]  # N/E/S/W of each leg
    cell_size_m: float
    corridor_width_m: float
    tags: int  # tags on the path in total: nodes' and corridor tags

    @property
    def legs(self) -> int:
        return len(self.leg_cells)

    @property
    def length_m(self) -> float:
        return sum(self.leg_cells) * self.cell_size_m

    @property
    def source(self) -> str:
        return self.nodes[0]

    @property
    def destination(self) -> str:
        return self.nodes[-1]

    @property
    def missions(self) -> list[tuple[str, str]]:
        return [(self.source, self.destination)]


# --------------------------------------------------------------------------- configs


def base_config_raw(path: str | Path | None = None) -> dict[str, Any]:
    """A validated config (the shipped one by default), as a plain dict with every default
    filled in: the sections a generated floor does not replace."""
    return load_config(path or SHIPPED_CONFIG).model_dump(by_alias=True)


def config_for(floor_map: dict[str, Any], missions: Sequence[tuple[str, str]],
               base: dict[str, Any], simulation: dict[str, Any] | None = None,
               **sections: dict[str, Any]) -> dict[str, Any]:
    """A whole config: `base` with the map replaced, one-way missions (no wait, no return)
    and `simulation` (and any other section given) merged over base's."""
    raw = copy.deepcopy(base)
    raw["map"] = copy.deepcopy(floor_map)
    raw["missions"] = [{"source": s, "destination": d, "wait_s": 0.0,
                        "return_to_source": False} for s, d in missions]
    for name, override in (("simulation", simulation or {}), *sections.items()):
        raw[name] = {**raw.get(name, {}), **copy.deepcopy(override)}
    return raw


def floor_map_of(map_dict: dict[str, Any]) -> FloorMap:
    return FloorMap.from_config(MapConfig.model_validate(map_dict))


def routable(map_dict: dict[str, Any], pairs: Sequence[tuple[str, str]]) -> list[tuple[str, str]]:
    """The pairs that have a route on this map."""
    planner = RoutePlanner(floor_map_of(map_dict))
    out = []
    for source, destination in pairs:
        try:
            planner.shortest_route(source, destination)
        except PlanningError:
            continue
        out.append((source, destination))
    return out


# --------------------------------------------------------------------------- geometry


Point = tuple[float, float]


def _seg_point_dist(p: Point, a: Point, b: Point) -> float:
    ax, ay = a
    bx, by = b
    dx, dy = bx - ax, by - ay
    n2 = dx * dx + dy * dy
    t = 0.0 if n2 == 0 else max(0.0, min(1.0, ((p[0] - ax) * dx + (p[1] - ay) * dy) / n2))
    return math.hypot(p[0] - ax - t * dx, p[1] - ay - t * dy)


def _segments_cross(a, b, c, d) -> bool:
    def orient(p, q, r):
        v = (q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0])
        return (v > 1e-12) - (v < -1e-12)

    o1, o2, o3, o4 = orient(a, b, c), orient(a, b, d), orient(c, d, a), orient(c, d, b)
    if o1 != o2 and o3 != o4:
        return True
    return False


def segment_distance(a, b, c, d) -> float:
    """Shortest distance between the segments a-b and c-d (0 where they cross)."""
    if _segments_cross(a, b, c, d):
        return 0.0
    return min(_seg_point_dist(a, c, d), _seg_point_dist(b, c, d),
               _seg_point_dist(c, a, b), _seg_point_dist(d, a, b))


class _Layout:
    """Nodes on grid cells and straight corridors between them, grown one piece at a time;
    a corridor is added only where it keeps `MIN_SEPARATION_M` from every corridor that
    shares no node with it and does not run along one that does."""

    def __init__(self, cell_size_m: float, separation_m: float = MIN_SEPARATION_M):
        self.cell = cell_size_m
        self.sep = separation_m
        self.nodes: dict[str, tuple[int, int]] = {}
        self.kinds: dict[str, str] = {}
        self.edges: list[dict[str, Any]] = []
        self._by_cell: dict[tuple[int, int], str] = {}

    def add_node(self, node_id: str, row: int, col: int, kind: str = "room") -> None:
        assert (row, col) not in self._by_cell and node_id not in self.nodes
        self.nodes[node_id] = (row, col)
        self.kinds[node_id] = kind
        self._by_cell[(row, col)] = node_id

    def node_at(self, row: int, col: int) -> str | None:
        return self._by_cell.get((row, col))

    def _xy(self, rc: tuple[int, int]) -> tuple[float, float]:
        return rc[1] * self.cell, -rc[0] * self.cell

    def degree(self, node_id: str) -> int:
        return sum(node_id in (e["from"], e["to"]) for e in self.edges)

    def used_headings(self, node_id: str) -> set[str]:
        out = set()
        for e in self.edges:
            if node_id in (e["from"], e["to"]):
                other = e["to"] if e["from"] == node_id else e["from"]
                out.add(_heading(self.nodes[node_id], self.nodes[other]))
        return out

    def fits(self, a: tuple[int, int], b: tuple[int, int], a_id: str | None,
             b_id: str | None = None) -> bool:
        """Can a corridor from cell a (node a_id, or a new node) to cell b (node b_id, or a
        new node there) be added?"""
        if a == b or (a[0] != b[0] and a[1] != b[1]):
            return False
        if b_id is None and b in self._by_cell:
            return False
        pa, pb = self._xy(a), self._xy(b)
        ends = {a_id, b_id} - {None}
        for node_id, rc in self.nodes.items():  # over no node, and keeping off the others
            if node_id not in ends and _seg_point_dist(self._xy(rc), pa, pb) < self.sep:
                return False
        for e in self.edges:
            shared = ends & {e["from"], e["to"]}
            if len(shared) == 2:
                return False  # the same pair twice
            if shared:
                (s,) = shared
                here, there = (a, b) if s == a_id else (b, a)
                other = self.nodes[e["to"] if e["from"] == s else e["from"]]
                if _heading(here, there) == _heading(here, other):
                    return False  # along an existing corridor
                continue
            u, v = self._xy(self.nodes[e["from"]]), self._xy(self.nodes[e["to"]])
            if segment_distance(pa, pb, u, v) < self.sep:
                return False
        return True

    def add_edge(self, a_id: str, b_id: str, **extra: Any) -> None:
        self.edges.append({"from": a_id, "to": b_id, **extra})

    def try_grow(self, a_id: str, heading: str, cells: int, new_id: str, kind: str = "room",
                 **extra: Any) -> bool:
        r, c = self.nodes[a_id]
        dr, dc = _DIRS[heading]
        b = (r + dr * cells, c + dc * cells)
        if not self.fits((r, c), b, a_id):
            return False
        self.add_node(new_id, *b, kind=kind)
        self.add_edge(a_id, new_id, **extra)
        return True

    def map_dict(self, corridor_width_m: float, kinds: dict[str, str] | None = None,
                 **extra: Any) -> dict[str, Any]:
        """The `[map]` section, shifted so that the smallest row and column are 0."""
        r0 = min(r for r, _ in self.nodes.values())
        c0 = min(c for _, c in self.nodes.values())
        kinds = kinds or self.kinds
        nodes = [{"id": i, "row": r - r0, "col": c - c0, "kind": kinds[i]}
                 for i, (r, c) in self.nodes.items()]
        return {"cell_size_m": self.cell, "corridor_width_m": corridor_width_m,
                "nodes": nodes, "edges": copy.deepcopy(self.edges), **extra}


def _heading(a: tuple[int, int], b: tuple[int, int]) -> str:
    if a[0] == b[0]:
        return "E" if b[1] > a[1] else "W"
    return "S" if b[0] > a[0] else "N"


def _rng(family: str, seed: int) -> np.random.Generator:
    return np.random.default_rng([_SALT[family], int(seed)])


def _cells(rng: np.random.Generator, lo_m: float, hi_m: float, cell: float) -> int:
    """A corridor length drawn in [lo_m, hi_m], in whole cells (at least lo_m)."""
    lo = math.ceil(lo_m / cell - 1e-9)
    hi = max(lo, math.floor(hi_m / cell + 1e-9))
    return int(rng.integers(lo, hi + 1))


def _width(rng: np.random.Generator) -> float:
    return round(float(rng.uniform(*CORRIDOR_WIDTH_M)), 2)


def _missions(rng: np.random.Generator, map_dict: dict[str, Any],
              count: int) -> list[tuple[str, str]]:
    """Up to `count` distinct (source, destination) pairs of rooms that have a route."""
    rooms = [n["id"] for n in map_dict["nodes"] if n["kind"] == "room"]
    pairs = [(a, b) for a in rooms for b in rooms if a != b]
    order = rng.permutation(len(pairs))
    ok = routable(map_dict, [pairs[i] for i in order])
    return ok[:count]


def _connected(nodes: Sequence[str], edges: Sequence[tuple[str, str]]) -> bool:
    parent = {n: n for n in nodes}

    def find(x: str) -> str:
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    for a, b in edges:
        parent[find(a)] = find(b)
    return len({find(n) for n in nodes}) == 1


# --------------------------------------------------------------------------- families


def grid_floor(seed: int, missions: int = 8) -> Floor:
    """(a) A lattice of 3-4 x 3-5 junctions, irregularly spaced (2.5-6 m), up to a quarter of
    its corridors removed where the floor stays connected and keeps at least half its loops
    (two or more), so routes compete."""
    rng = _rng("grid", seed)
    cell = float(rng.choice(CELL_SIZES_M))
    rows, cols = int(rng.integers(3, 5)), int(rng.integers(3, 6))
    row_at = np.cumsum([0] + [_cells(rng, 2.5, 6.0, cell) for _ in range(rows - 1)])
    col_at = np.cumsum([0] + [_cells(rng, 2.5, 6.0, cell) for _ in range(cols - 1)])
    layout = _Layout(cell)
    for r in range(rows):
        for c in range(cols):
            layout.add_node(f"R{r}C{c}", int(row_at[r]), int(col_at[c]))
    pairs = [(f"R{r}C{c}", f"R{r + dr}C{c + dc}") for r in range(rows) for c in range(cols)
             for dr, dc in ((0, 1), (1, 0)) if r + dr < rows and c + dc < cols]
    keep = list(pairs)
    loops = len(pairs) - (rows * cols - 1)  # independent cycles of the full lattice
    for i in rng.permutation(len(pairs)):
        if rng.random() < 0.25:
            trial = [p for p in keep if p != pairs[i]]
            # stays connected, and keeps at least half the lattice's loops (two or more)
            if (len(trial) - (rows * cols - 1) >= max(2, loops // 2)
                    and _connected(list(layout.nodes), trial)):
                keep = trial
    for a, b in keep:
        layout.add_edge(a, b)
    kinds = {n: ("junction" if layout.degree(n) >= 3 else "room") for n in layout.nodes}
    map_dict = layout.map_dict(_width(rng), kinds)
    return Floor(map_dict, _missions(rng, map_dict, missions))


def corridor_floor(seed: int, missions: int = 8) -> Floor:
    """(b) A tree of long straight corridors (4-12 m each, often continued straight through
    a junction) ending in dead ends; no loops."""
    rng = _rng("corridors", seed)
    cell = float(rng.choice(CELL_SIZES_M))
    layout = _Layout(cell)
    layout.add_node("N0", 0, 0)
    target = int(rng.integers(8, 13))
    last_heading: dict[str, str] = {}
    attempts = 0
    while len(layout.nodes) < target and attempts < 400:
        attempts += 1
        ids = list(layout.nodes)
        a = ids[int(rng.integers(len(ids)))]
        used = layout.used_headings(a)
        if len(used) >= 3:
            continue
        if a in last_heading and rng.random() < 0.5:
            heading = last_heading[a]  # carry on straight: a long corridor through a junction
        else:
            heading = str(rng.choice(sorted(set(_DIRS) - used)))
        if heading in used:
            continue
        new_id = f"N{len(layout.nodes)}"
        if layout.try_grow(a, heading, _cells(rng, 4.0, MAX_CORRIDOR_M, cell), new_id):
            last_heading[new_id] = heading
    kinds = {n: ("room" if layout.degree(n) <= 1 else "junction") for n in layout.nodes}
    map_dict = layout.map_dict(_width(rng), kinds)
    return Floor(map_dict, _missions(rng, map_dict, missions))


def oneway_floor(seed: int, missions: int = 8) -> Floor:
    """(c) A rectangular loop (8-16 m by 6-12 m) of one-way corridors, clockwise or
    counter-clockwise, with nodes along its sides and two-way spurs out to rooms."""
    rng = _rng("oneway", seed)
    cell = float(rng.choice(CELL_SIZES_M))
    width_c, height_c = _cells(rng, 8.0, 16.0, cell), _cells(rng, 6.0, 12.0, cell)
    sep_c = math.ceil(MIN_SEPARATION_M / cell - 1e-9)
    layout = _Layout(cell)
    corners = [(0, 0), (0, width_c), (height_c, width_c), (height_c, 0)]  # clockwise NW NE SE SW
    ring: list[tuple[int, int]] = []
    for k in range(4):
        ca, cb = corners[k], corners[(k + 1) % 4]
        ring.append(ca)
        span = abs(cb[0] - ca[0]) + abs(cb[1] - ca[1])
        stops = sorted(int(x) for x in _spaced(rng, span, sep_c, int(rng.integers(0, 3))))
        for s in stops:
            ring.append((ca[0] + (cb[0] - ca[0]) * s // span,
                         ca[1] + (cb[1] - ca[1]) * s // span))
    ids = [f"L{i}" for i in range(len(ring))]
    for node_id, rc in zip(ids, ring):
        layout.add_node(node_id, *rc, kind="junction")
    clockwise = bool(rng.random() < 0.5)
    order = ids if clockwise else ids[::-1]
    for a, b in zip(order, order[1:] + order[:1]):
        layout.add_edge(a, b, bidirectional=False)
    # two-way spurs out of the loop
    kinds = dict.fromkeys(ids, "junction")
    spurs = 0
    for i in rng.permutation(len(ids)):
        node_id = ids[int(i)]
        r, c = layout.nodes[node_id]
        outward = [h for h, ok in (("N", r == 0), ("S", r == height_c), ("W", c == 0),
                                   ("E", c == width_c)) if ok]
        heading = str(rng.choice(outward))
        new_id = f"S{spurs}"
        if rng.random() < 0.7 and layout.try_grow(node_id, heading,
                                                  _cells(rng, 2.0, 5.0, cell), new_id):
            kinds[new_id] = "room"
            spurs += 1
        elif rng.random() < 0.3:
            kinds[node_id] = "room"  # a room right on the loop
    if sum(k == "room" for k in kinds.values()) < 2:
        kinds[ids[0]] = kinds[ids[len(ids) // 2]] = "room"
    map_dict = layout.map_dict(_width(rng), kinds)
    return Floor(map_dict, _missions(rng, map_dict, missions))


def office_floor(seed: int, missions: int = 8) -> Floor:
    """(d) An office: a spine corridor of 5-9 junctions irregularly spaced (2-5 m) with rooms
    off it on 2-4 m doors (some doors bend into a second room); half the floors have a second
    spine 5-8 m away, joined to the first by two cross corridors (a loop)."""
    rng = _rng("office", seed)
    cell = float(rng.choice(CELL_SIZES_M))
    layout = _Layout(cell)
    count = int(rng.integers(5, 10))
    cols = np.concatenate([[0], np.cumsum([_cells(rng, 2.0, 5.0, cell) for _ in range(count - 1)])])
    spine = [f"A{i}" for i in range(count)]
    for node_id, c in zip(spine, cols):
        layout.add_node(node_id, 0, int(c), kind="junction")
    for a, b in zip(spine, spine[1:]):
        layout.add_edge(a, b)
    sides = {"A": ["N", "S"]}
    if rng.random() < 0.5:
        gap = _cells(rng, 5.0, 8.0, cell)
        picks = sorted(rng.choice(count, size=2, replace=False).tolist())
        lo, hi = picks[0], picks[1]
        second = [f"B{i}" for i in range(lo, hi + 1)]
        for node_id, c in zip(second, cols[lo:hi + 1]):
            layout.add_node(node_id, gap, int(c), kind="junction")
        for a, b in zip(second, second[1:]):
            layout.add_edge(a, b)
        layout.add_edge(f"A{lo}", f"B{lo}")
        layout.add_edge(f"A{hi}", f"B{hi}")
        sides = {"A": ["N", "S"], "B": ["S", "N"]}
    kinds = dict(layout.kinds)
    rooms = 0
    for node_id in [n for n in list(layout.nodes) if n[0] in sides]:
        for heading in sides[node_id[0]]:
            if rng.random() < 0.35 or heading in layout.used_headings(node_id):
                continue
            door = f"D{rooms}"
            if not layout.try_grow(node_id, heading, _cells(rng, 2.0, 4.0, cell), door):
                continue
            kinds[door] = "room"
            rooms += 1
            if rng.random() < 0.3:  # a bent door: on to a second room round the corner
                turn = str(rng.choice([_LEFT[heading], _RIGHT[heading]]))
                inner = f"D{rooms}"
                if layout.try_grow(door, turn, _cells(rng, 2.0, 3.0, cell), inner):
                    kinds[door], kinds[inner] = "junction", "room"
                    rooms += 1
    for end in (spine[0], spine[-1]):
        if layout.degree(end) == 1:
            kinds[end] = "room"
    if sum(k == "room" for k in kinds.values()) < 2:
        kinds[spine[0]] = kinds[spine[-1]] = "room"
    map_dict = layout.map_dict(_width(rng), kinds)
    return Floor(map_dict, _missions(rng, map_dict, missions))


FAMILIES: dict[str, Callable[..., Floor]] = {
    "grid": grid_floor,
    "corridors": corridor_floor,
    "oneway": oneway_floor,
    "office": office_floor,
}


def _spaced(rng: np.random.Generator, span: int, sep: int, count: int) -> list[int]:
    """Up to `count` distinct points in (0, span), at least `sep` from each other and from
    both ends."""
    out: list[int] = []
    for _ in range(count):
        free = [s for s in range(sep, span - sep + 1) if all(abs(s - o) >= sep for o in out)]
        if not free:
            break
        out.append(int(rng.choice(free)))
    return out


# --------------------------------------------------------------------------- the path


def path_floor(seed: int, length_m: float = 60.0, legs: int = 6, tags: int | None = None,
               cell_size_m: float | None = None, corridor_width_m: float | None = None,
               min_leg_m: float = 2.0) -> PathFloor:
    """A path of about `length_m` (whole cells) in `legs` straight legs, each turning 90
    degrees left or right from the one before, never coming closer than MIN_SEPARATION_M to
    itself (a random self-avoiding walk; a staircase if none is found).

    `tags`: tags on the path in total; None puts one at each node only. With fewer tags
    than nodes the source and destination keep theirs and the others are spread evenly;
    with more, the extra ones are corridor tags on the cells that leave the largest gaps.
    """
    if legs < 1:
        raise ValueError("a path needs at least one leg")
    rng = _rng("path", seed)
    if cell_size_m is None:
        feasible = [c for c in CELL_SIZES_M if _path_fits(length_m, legs, tags, c, min_leg_m)]
        if not feasible:
            raise ValueError(f"no cell size fits {legs} legs and {tags} tags into {length_m} m")
        cell = float(feasible[int(rng.integers(len(feasible)))])
    else:
        cell = float(cell_size_m)
        if not _path_fits(length_m, legs, tags, cell, min_leg_m):
            raise ValueError(f"{legs} legs of >= {min_leg_m} m and {tags} tags do not fit "
                             f"{length_m} m in {cell} m cells")
    width = _width(rng) if corridor_width_m is None else float(corridor_width_m)
    total = round(length_m / cell)
    min_leg = math.ceil(min_leg_m / cell - 1e-9)
    sep_m = max(MIN_SEPARATION_M, width + 0.5)
    first = str(rng.choice(list(_DIRS)))
    lengths: list[int] = []
    headings: list[str] = []
    for _attempt in range(500):
        lengths = _composition(rng, total, legs, min_leg)
        turns = rng.random(legs - 1) < 0.5
        headings = [first]
        for left in turns:
            headings.append(_LEFT[headings[-1]] if left else _RIGHT[headings[-1]])
        if _self_avoiding(_walk(lengths, headings), cell, sep_m):
            break
    else:  # a staircase (left, right, left, ...) always keeps its distance
        headings = [first]
        for k in range(legs - 1):
            headings.append(_LEFT[headings[-1]] if k % 2 == 0 else _RIGHT[headings[-1]])
    cells = _walk(lengths, headings)
    r0, c0 = min(r for r, _ in cells), min(c for _, c in cells)
    cells = [(r - r0, c - c0) for r, c in cells]
    nodes = [f"P{i}" for i in range(legs + 1)]
    offsets = [0, *np.cumsum(lengths).tolist()]
    node_tagged = [True] * len(nodes)
    corridor_offsets: list[int] = []
    if tags is not None:
        if tags < 2:
            raise ValueError("a path needs at least 2 tags: the source's and the destination's")
        if tags < len(nodes):
            chosen = _farthest_points([offsets[0], offsets[-1]], offsets[1:-1], tags - 2)
            node_tagged = [o in chosen or i in (0, legs) for i, o in enumerate(offsets)]
        else:
            inner = sorted(set(range(1, total)) - set(offsets))
            corridor_offsets = sorted(_farthest_points(offsets, inner, tags - len(nodes)))
    map_nodes = []
    for i, (node_id, (r, c)) in enumerate(zip(nodes, cells)):
        node = {"id": node_id, "row": r, "col": c,
                "kind": "room" if i in (0, legs) else "junction"}
        if not node_tagged[i]:
            node["tag"] = False
        map_nodes.append(node)
    map_tags = []
    for k, off in enumerate(corridor_offsets, start=1):
        r, c = _cell_at(cells, offsets, off)
        map_tags.append({"id": f"T{k}", "row": r, "col": c})
    map_dict = {"cell_size_m": cell, "corridor_width_m": width, "nodes": map_nodes,
                "edges": [{"from": a, "to": b} for a, b in zip(nodes, nodes[1:])],
                "tags": map_tags}
    count = sum(node_tagged) + len(map_tags)
    return PathFloor(map_dict, tuple(nodes), tuple(cells), tuple(lengths), tuple(headings),
                     cell, width, count)


def _path_fits(length_m: float, legs: int, tags: int | None, cell: float,
               min_leg_m: float) -> bool:
    total = round(length_m / cell)
    min_leg = math.ceil(min_leg_m / cell - 1e-9)
    return total >= legs * min_leg and (tags is None or tags <= total + 1)


def _composition(rng: np.random.Generator, total: int, parts: int, minimum: int) -> list[int]:
    extra = total - parts * minimum
    if extra <= 0:
        return [minimum] * parts
    share = rng.multinomial(extra, rng.dirichlet(np.full(parts, 2.0)))
    return [minimum + int(s) for s in share]


def _walk(lengths: Sequence[int], headings: Sequence[str]) -> list[tuple[int, int]]:
    cells = [(0, 0)]
    for n, h in zip(lengths, headings):
        dr, dc = _DIRS[h]
        r, c = cells[-1]
        cells.append((r + dr * n, c + dc * n))
    return cells


def _self_avoiding(cells: Sequence[tuple[int, int]], cell: float, sep_m: float) -> bool:
    xy = [(c * cell, -r * cell) for r, c in cells]
    segs = list(zip(xy, xy[1:]))
    for i in range(len(segs)):
        for j in range(i + 2, len(segs)):
            if segment_distance(*segs[i], *segs[j]) < sep_m - 1e-9:
                return False
    return True


def _farthest_points(fixed: Sequence[int], candidates: Sequence[int], count: int) -> set[int]:
    """`count` of the candidates, each in turn the one farthest from those already placed
    (ties: the smallest): evenly spread tags."""
    placed = sorted(set(fixed))
    chosen: set[int] = set()
    pool = sorted(set(candidates) - set(placed))
    for _ in range(count):
        if not pool:
            raise ValueError("not enough cells for the tags asked for")
        best = max(pool, key=lambda p: (min(abs(p - q) for q in placed), -p))
        pool.remove(best)
        placed.append(best)
        chosen.add(best)
    return chosen


def _cell_at(cells: Sequence[tuple[int, int]], offsets: Sequence[int], off: int) -> tuple[int, int]:
    for i in range(len(cells) - 1):
        if offsets[i] <= off <= offsets[i + 1]:
            (r0, c0), (r1, c1) = cells[i], cells[i + 1]
            k, n = off - offsets[i], offsets[i + 1] - offsets[i]
            return r0 + (r1 - r0) * k // n, c0 + (c1 - c0) * k // n
    raise ValueError(f"offset {off} is beyond the path")


def point_on_leg(path: PathFloor, leg: int, along_m: float,
                 lateral_m: float = 0.0) -> tuple[float, float]:
    """Grid coordinates (row, col, fractional) of a point `along_m` into leg `leg`, shifted
    `lateral_m` to the left of the direction of travel."""
    (r0, c0), (r1, c1) = path.cells[leg], path.cells[leg + 1]
    n = abs(r1 - r0) + abs(c1 - c0)
    f = along_m / (n * path.cell_size_m)
    dr, dc = (r1 - r0) / n, (c1 - c0) / n
    # left of travel: heading (dr, dc) in (row, col) turns to (-dc, dr) (rows grow south)
    lr, lc = -dc, dr
    lat = lateral_m / path.cell_size_m
    return r0 + f * (r1 - r0) + lat * lr, c0 + f * (c1 - c0) + lat * lc
