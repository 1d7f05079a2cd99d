"""The floor as a picture (`alpha-n plot-map`): the quickest way to check a hand-written map.

Drawn to scale in the map's world frame (x east, y north: north up, rows growing south; the
top and right axes give the grid's columns and rows): each corridor as the floor it is (its
width, extended half a width past its nodes, as the simulated walls and the local planner
take it) with its walls and centre line; its length, and its planning cost where that is
not the length (`6 m, cost 9`); arrows on the one-way corridors; rooms (squares) and
junctions (circles) with their ids, ringed in gold where a tag lies at the node (dashed
grey: no tag); each corridor tag as a gold diamond with its id.

`corridor_shapes` and `one_way_arrows` are the pure geometry; `draw_map` draws on an axes
and returns what it drew (`MapArtists`), which the run picture and the tests use.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.artist import Artist
from matplotlib.axes import Axes
from matplotlib.collections import LineCollection, PolyCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import FancyArrowPatch, Patch
from matplotlib.text import Text
from matplotlib.ticker import MaxNLocator

from alpha_n_daemon.navigation.geometry import free_space_from_floor_map
from alpha_n_daemon.planning.floor_map import FloorMap
from alpha_n_daemon.plots.common import new_figure, save_png

FLOOR = "#ececec"
FAINT_FLOOR = "#f5f5f5"
WALL = "#6b6b6b"
CENTRE_LINE = "#b5b5b5"
ROOM = "#dbe9f6"
JUNCTION = "#ffffff"
TAG = "#d4a017"  # gold: an RFID tag, at a node (its ring) or on a corridor (a diamond)
TAG_EDGE = "#7a5c00"
ONE_WAY = "#6a3d9a"
LABEL = "#333333"

#: past these counts labels are only ink: the picture is drawn without them
MAX_NODE_LABELS = 300
MAX_CORRIDOR_LABELS = 300
MAX_TAG_LABELS = 400
#: the walls (the union's boundary) are worked out for maps up to this many corridors
MAX_WALL_CORRIDORS = 5000
#: the margin round the floor, metres (room for the outermost labels)
MARGIN_M = 1.0


def _num(value: float) -> str:
    return f"{round(value, 2):g}"


@dataclass(frozen=True, slots=True)
class CorridorShape:
    """One physical corridor between nodes `a` and `b`, with the directions it is driven."""

    a: str
    b: str
    start: tuple[float, float]  # a's position
    end: tuple[float, float]  # b's position
    width_m: float
    length_m: float
    #: (from, to, planning cost) for each direction there is an arc
    weights: tuple[tuple[str, str, float], ...]

    @property
    def one_way(self) -> tuple[str, str] | None:
        """(from, to) of a corridor driven one way only; None for a two-way one."""
        if len(self.weights) == 1:
            return self.weights[0][0], self.weights[0][1]
        return None

    @property
    def horizontal(self) -> bool:
        return self.start[1] == self.end[1]

    @property
    def midpoint(self) -> tuple[float, float]:
        return 0.5 * (self.start[0] + self.end[0]), 0.5 * (self.start[1] + self.end[1])

    def label(self) -> str:
        """Its length, and its cost where the planner does not take the length."""
        text = f"{_num(self.length_m)} m"
        costs = {round(w, 6) for _, _, w in self.weights}
        if costs == {round(self.length_m, 6)}:
            return text
        if len(costs) == 1:
            return f"{text}, cost {_num(self.weights[0][2])}"
        ways = " / ".join(f"{_num(w)} {f}\u2192{t}" for f, t, w in self.weights)
        return f"{text}, cost {ways}"


def corridor_shapes(floor_map: FloorMap) -> list[CorridorShape]:
    """Each physical corridor once, in the order of the map's arcs."""
    by_pair: dict[frozenset[str], list[tuple[str, str, float]]] = {}
    first: dict[frozenset[str], tuple[str, str, float, float]] = {}
    for arc in floor_map.arcs:
        key = frozenset((arc.from_id, arc.to_id))
        by_pair.setdefault(key, []).append((arc.from_id, arc.to_id, arc.weight_m))
        first.setdefault(key, (arc.from_id, arc.to_id, arc.width_m, arc.length_m))
    shapes = []
    for key, (a, b, width, length) in first.items():
        shapes.append(CorridorShape(a, b, floor_map.position_m(a), floor_map.position_m(b),
                                    width, length, tuple(by_pair[key])))
    return shapes


@dataclass(frozen=True, slots=True)
class Arrow:
    """An arrow on a one-way corridor's centre line, pointing the way it may be driven."""

    from_id: str
    to_id: str
    tail: tuple[float, float]
    head: tuple[float, float]


def one_way_arrows(shapes: Sequence[CorridorShape]) -> list[Arrow]:
    """Two arrows on each one-way corridor (one on a short one), a quarter of the way in
    from each end: clear of the label and of a tag at the middle."""
    arrows = []
    for shape in shapes:
        way = shape.one_way
        if way is None:
            continue
        p0 = shape.start if way[0] == shape.a else shape.end
        p1 = shape.end if way[0] == shape.a else shape.start
        length = math.hypot(p1[0] - p0[0], p1[1] - p0[1])
        if length <= 0:
            continue
        ux, uy = (p1[0] - p0[0]) / length, (p1[1] - p0[1]) / length
        half = min(0.35, length / 8)
        for f in ((0.25, 0.75) if length >= 2.5 else (0.5,)):
            cx, cy = p0[0] + f * (p1[0] - p0[0]), p0[1] + f * (p1[1] - p0[1])
            arrows.append(Arrow(way[0], way[1], (cx - half * ux, cy - half * uy),
                                (cx + half * ux, cy + half * uy)))
    return arrows


def map_bounds(floor_map: FloorMap) -> tuple[float, float, float, float]:
    """(x_min, x_max, y_min, y_max) of the floor and its margin."""
    xy = np.array([floor_map.position_m(n.id) for n in floor_map.nodes], dtype=float)
    widest = max((a.width_m for a in floor_map.arcs), default=1.0)
    pad = widest / 2 + MARGIN_M
    return (float(xy[:, 0].min() - pad), float(xy[:, 0].max() + pad),
            float(xy[:, 1].min() - pad), float(xy[:, 1].max() + pad))


@dataclass
class MapArtists:
    """What `draw_map` drew, by what each piece stands for."""

    corridors: list[CorridorShape]
    arrows: list[tuple[Arrow, FancyArrowPatch]] = field(default_factory=list)
    #: corridor (a, b) -> its length / cost label
    weight_labels: dict[tuple[str, str], Text] = field(default_factory=dict)
    node_labels: dict[str, Text] = field(default_factory=dict)
    #: corridor tag id -> its label (a node's tag is labelled by the node's id)
    tag_labels: dict[str, Text] = field(default_factory=dict)
    #: every tag drawn, nodes' and corridors', -> where it lies
    tags: dict[str, tuple[float, float]] = field(default_factory=dict)
    legend: list[Artist] = field(default_factory=list)


def _floor_polygon(shape: CorridorShape) -> list[tuple[float, float]]:
    """The corridor's floor: `width` wide round its centre line, half a width past each
    node (so junctions are filled, as navigation.geometry models them)."""
    (x0, y0), (x1, y1) = shape.start, shape.end
    length = max(math.hypot(x1 - x0, y1 - y0), 1e-9)
    ux, uy = (x1 - x0) / length, (y1 - y0) / length
    h = shape.width_m / 2
    nx, ny = -uy * h, ux * h
    ax0, ay0 = x0 - ux * h, y0 - uy * h
    ax1, ay1 = x1 + ux * h, y1 + uy * h
    return [(ax0 + nx, ay0 + ny), (ax1 + nx, ay1 + ny), (ax1 - nx, ay1 - ny),
            (ax0 - nx, ay0 - ny)]


def draw_map(ax: Axes, floor_map: FloorMap, *, faint: bool = False,
             zoomed: bool = False) -> MapArtists:
    """Draw the floor on `ax` (equal aspect, limits to the floor). `faint`: the background
    of the run picture: lighter, and only the nodes' ids labelled. `zoomed`: a close-up
    (the caller sets the limits): nodes as small crosses with their id beside, no grid
    axes."""
    shapes = corridor_shapes(floor_map)
    out = MapArtists(shapes)
    # opaque colours, lighter when faint: overlapping translucent floors would darken
    # every junction
    ax.add_collection(PolyCollection([_floor_polygon(s) for s in shapes],
                                     facecolors=FAINT_FLOOR if faint else FLOOR,
                                     edgecolors="none", zorder=0.5))
    if len(shapes) <= MAX_WALL_CORRIDORS:
        walls = free_space_from_floor_map(floor_map).walls
        ax.add_collection(LineCollection(list(walls), colors="#a8a8a8" if faint else WALL,
                                         linewidths=0.9 if faint else 1.0, zorder=0.8))
    ax.add_collection(LineCollection([[s.start, s.end] for s in shapes],
                                     colors="#d0d0d0" if faint else CENTRE_LINE,
                                     linewidths=0.8, linestyles="--", zorder=0.9))
    out.legend += [Patch(facecolor=FLOOR, edgecolor=WALL, label="corridor (to scale)")]

    labels = not faint
    if labels and len(shapes) <= MAX_CORRIDOR_LABELS:
        for s in shapes:
            out.weight_labels[(s.a, s.b)] = _side_label(ax, s, s.midpoint, s.label(),
                                                        above=True, size=8, color=LABEL)
    for arrow in one_way_arrows(shapes):
        patch = FancyArrowPatch(arrow.tail, arrow.head, arrowstyle="-|>",
                                mutation_scale=9 if faint else 14,
                                color=CENTRE_LINE if faint else ONE_WAY,
                                linewidth=1.4, zorder=2.5)
        ax.add_patch(patch)
        out.arrows.append((arrow, patch))
    if out.arrows and not faint:
        out.legend.append(Line2D([], [], color=ONE_WAY, marker=">", markersize=7, lw=1.4,
                                 label="one-way corridor"))

    corridor_tags = floor_map.corridor_tags
    if corridor_tags:
        xy = np.array([(t.x, t.y) for t in corridor_tags], dtype=float)
        ax.scatter(xy[:, 0], xy[:, 1], marker="D", s=14 if faint else 26,
                   facecolors="#cfcfcf" if faint else TAG,
                   edgecolors="#9a9a9a" if faint else TAG_EDGE, linewidths=0.7, zorder=3)
        by_corridor = {frozenset((s.a, s.b)): s for s in shapes}
        for t in corridor_tags:
            out.tags[t.id] = (t.x, t.y)
            shape = by_corridor.get(frozenset((t.a, t.b)))
            if labels and shape is not None and len(corridor_tags) <= MAX_TAG_LABELS:
                out.tag_labels[t.id] = _side_label(ax, shape, (t.x, t.y), t.id, above=False,
                                                   size=7, color=TAG_EDGE)
        if not faint:
            out.legend.append(Line2D([], [], ls="none", marker="D", markersize=6,
                                     markerfacecolor=TAG, markeredgecolor=TAG_EDGE,
                                     label="corridor tag (its id)"))
    _draw_nodes(ax, floor_map, out, faint, zoomed)

    x0, x1, y0, y1 = map_bounds(floor_map)
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m), east")
    ax.set_ylabel("y (m), north")
    ax.grid(alpha=0.25, linewidth=0.5, zorder=0)
    ax.set_axisbelow(True)
    if zoomed:
        return out
    cell = floor_map.cell_size_m

    def to_grid(v: Any) -> np.ndarray:  # x -> col; y -> -row (and back: the same scale)
        return np.asarray(v, dtype=float) / cell

    def from_grid(v: Any) -> np.ndarray:
        return np.asarray(v, dtype=float) * cell

    def to_row(v: Any) -> np.ndarray:
        return -to_grid(v)

    def from_row(v: Any) -> np.ndarray:
        return -from_grid(v)

    top = ax.secondary_xaxis("top", functions=(to_grid, from_grid))
    top.set_xlabel("col", fontsize=8, color="#777777")
    right = ax.secondary_yaxis("right", functions=(to_row, from_row))
    right.set_ylabel("row (grows south)", fontsize=8, color="#777777")
    for secondary in (top, right):
        secondary.tick_params(labelsize=7, colors="#777777")
    top.xaxis.set_major_locator(MaxNLocator(integer=True))
    right.yaxis.set_major_locator(MaxNLocator(integer=True))
    return out


def _side_label(ax: Axes, shape: CorridorShape, at: tuple[float, float], text: str,
                above: bool, size: float, color: str) -> Text:
    """A label beside a corridor, outside its floor: a length above (north of) a corridor
    running east-west or left (west) of one running north-south; a tag's id on the other
    side, so the two never meet."""
    gap = shape.width_m / 2 + 0.08
    x, y = at
    if shape.horizontal:
        return ax.text(x, y + gap if above else y - gap, text, ha="center",
                       va="bottom" if above else "top", fontsize=size, color=color, zorder=4)
    return ax.text(x - gap if above else x + gap, y, text, ha="right" if above else "left",
                   va="center", fontsize=size, color=color, zorder=4)


def _draw_nodes(ax: Axes, floor_map: FloorMap, out: MapArtists, faint: bool,
                zoomed: bool) -> None:
    nodes = floor_map.nodes
    for node in nodes:
        if node.tagged:
            out.tags[node.id] = floor_map.position_m(node.id)
    if zoomed:  # a label box would hide what the close-up is for
        xy = np.array([floor_map.position_m(n.id) for n in nodes])
        ax.scatter(xy[:, 0], xy[:, 1], marker="+", s=40, color="#777777", linewidths=1,
                   zorder=5)
        for node in nodes:
            x, y = floor_map.position_m(node.id)
            out.node_labels[node.id] = ax.annotate(
                node.id, (x, y), xytext=(4, 4), textcoords="offset points", fontsize=8,
                color="#555555", fontweight="bold", zorder=5, annotation_clip=True)
    elif len(nodes) > MAX_NODE_LABELS:  # markers only
        for kind, marker, size in (("room", "s", 16), ("junction", "o", 10)):
            xy = np.array([floor_map.position_m(n.id) for n in nodes if n.kind == kind])
            if len(xy):
                ax.scatter(xy[:, 0], xy[:, 1], marker=marker, s=size,
                           facecolors=ROOM if kind == "room" else JUNCTION,
                           edgecolors=TAG_EDGE, linewidths=0.6, zorder=5)
    else:
        for node in nodes:
            x, y = floor_map.position_m(node.id)
            box = {"boxstyle": "square,pad=0.35" if node.kind == "room" else "circle,pad=0.3",
                   "facecolor": ROOM if node.kind == "room" else JUNCTION,
                   "edgecolor": (TAG if node.tagged else "#8a8a8a"),
                   "linewidth": (2.0 if node.tagged else 1.2) * (0.7 if faint else 1.0),
                   "linestyle": "-" if node.tagged else "--",
                   "alpha": 0.8 if faint else 1.0}
            out.node_labels[node.id] = ax.text(
                x, y, node.id, ha="center", va="center", fontsize=7.5 if faint else 10,
                fontweight="bold", color=LABEL, bbox=box, zorder=5)
    if faint:
        return
    out.legend += [
        Line2D([], [], ls="none", marker="s", markersize=10, markerfacecolor=ROOM,
               markeredgecolor=TAG, markeredgewidth=2, label="room, tag at the node"),
        Line2D([], [], ls="none", marker="o", markersize=10, markerfacecolor=JUNCTION,
               markeredgecolor=TAG, markeredgewidth=2, label="junction, tag at the node"),
    ]
    if any(not n.tagged for n in nodes):
        out.legend.append(Line2D([], [], ls="none", marker="o", markersize=10,
                                 markerfacecolor=JUNCTION, markeredgecolor="#8a8a8a",
                                 label="node without a tag (dashed)"))


def map_figure(floor_map: FloorMap, title: str) -> tuple[Figure, MapArtists]:
    x0, x1, y0, y1 = map_bounds(floor_map)
    canvas = new_figure(x1 - x0, y1 - y0)
    drawn = draw_map(canvas.ax, floor_map)
    canvas.ax.set_title(title, fontsize=11)
    handles = [*drawn.legend,
               Line2D([], [], ls="none", label="labels: length, and the planning\n"
                                               "cost where it is not the length")]
    canvas.fig.legend(handles=handles, loc="upper left", bbox_to_anchor=canvas.legend_at,
                      fontsize=8.5, frameon=False)
    return canvas.fig, drawn


def plot_map(floor_map: FloorMap, path: str | Path, title: str) -> MapArtists:
    """Draw the floor and write it as a PNG (atomically); what was drawn comes back."""
    fig, drawn = map_figure(floor_map, title)
    save_png(fig, path)
    return drawn


def map_title(floor_map: FloorMap, source: str) -> str:
    corridors = len({frozenset((a.from_id, a.to_id)) for a in floor_map.arcs})
    tags = sum(n.tagged for n in floor_map.nodes) + len(floor_map.corridor_tags)
    return (f"floor map {source}: {len(floor_map.nodes)} nodes, {corridors} corridors, {tags} tags "
            f"(cell {_num(floor_map.cell_size_m)} m)")
