"""A mission drawn on its floor (`alpha-n plot-run`), from the report `alpha-n run` writes.

On the map, drawn faintly: the planned route and the return route as bands beside the
corridors' centre lines, each on the right-hand side of its way of travel (so a route and
its backtrack never hide each other), routes re-planned on the way dashed; the estimated
trajectory coloured by its position's standard deviation, over a band of +-3 sigma to
scale, and in simulation the true trajectory (black, dashed); the tags read (green) and
missed (red, with their id and when); each relocation scan: the stretch driven while
searching, the region it had to cover, where it started and what it found; the obstacles
(simulation: walkers with the way they walk) and the closest approach to one.

`load_run` turns a report into a `RunData` and says exactly what is wrong with one that is
not a report; `render_run` draws it and returns what it drew (`RunArtists`).
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.artist import Artist
from matplotlib.axes import Axes
from matplotlib.collections import LineCollection, PolyCollection
from matplotlib.colors import Normalize, PowerNorm
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, FancyArrowPatch, Patch, Polygon, Rectangle
from matplotlib.text import Annotation, Text
from pydantic import ValidationError

from alpha_n_daemon.map_config import MapConfig, check_map
from alpha_n_daemon.planning.floor_map import FloorMap
from alpha_n_daemon.plots.common import Canvas, new_figure, save_png
from alpha_n_daemon.plots.map_plot import MapArtists, draw_map, map_bounds

PLANNED = "#3a7bd5"
RETURN = "#e67e22"
REPLAN = "#7f8c8d"
BAND = "#d9d2e9"
TRUTH = "#111111"
READ = "#2ca02c"
MISSED = "#d62728"
SCAN = "#c2185b"
OBSTACLE = "#8c564b"
CLOSEST = "#222222"
CMAP = "viridis"
#: routes run this far right of the centre line (their way of travel), metres
ROUTE_OFFSET_M = 0.2
#: the uncertainty band's half-width, in standard deviations
BAND_SIGMAS = 3.0
#: a report larger than this is not one `alpha-n run` wrote
MAX_REPORT_BYTES = 256 * 1024 * 1024


class ReportError(ValueError):
    """The report cannot be drawn (the message says which file, which field, and why)."""


# --------------------------------------------------------------------------- the report


@dataclass(frozen=True, slots=True)
class TagRead:
    tag: str
    t: float
    x: float  # the estimate when the read arrived
    y: float


@dataclass(frozen=True, slots=True)
class TagMiss:
    tag: str
    kind: str  # "node" | "corridor"
    t: float | None  # None: an older report (ids only)


@dataclass(frozen=True, slots=True)
class Scan:
    missed: str
    found: str | None
    t: float | None
    end_t: float | None
    start: tuple[float, float] | None  # where the miss was noticed
    centre: tuple[float, float] | None  # the region swept (None: a tag read on the way)
    axis_deg: float | None
    region_m: tuple[float, float] | None  # (along, across) half-extents
    scan_s: float | None
    #: a resumed mission's search after a restart (`missed`: the tag searched around)
    resume: bool = False


@dataclass(frozen=True, slots=True)
class Obstacle:
    cls: str
    x: float
    y: float
    radius_m: float
    to: tuple[float, float] | None


@dataclass(frozen=True, slots=True)
class Closest:
    gap_m: float
    t: float | None
    robot: tuple[float, float]
    obstacle: tuple[float, float]
    cls: str


@dataclass(frozen=True)
class RunData:
    """One mission of a report, checked, with the map to draw it on."""

    floor_map: FloorMap
    index: int  # 1-based
    count: int  # missions in the report
    mission_id: str
    source: str
    destination: str
    status: str
    failure: str | None
    sim_time_s: float
    distance_m: float
    route: list[str]
    return_route: list[str]
    replans: list[list[str]]
    blocked_edges: list[tuple[str, str]]  # corridors found blocked and closed
    t: np.ndarray  # the trajectory (empty: none in the report)
    xy: np.ndarray  # (n, 2)
    sigma: np.ndarray
    true_xy: np.ndarray | None
    reads: list[TagRead]
    misses: list[TagMiss]
    scans: list[Scan]
    obstacles: list[Obstacle]
    closest: Closest | None
    tags_expected: int
    tags_first_pass: int
    collisions: int | None
    truth: dict[str, Any] | None


def read_report(path: str | Path) -> dict[str, Any]:
    """The report's JSON document; ReportError (one line) for every way it is not one."""
    shown = repr(str(path))
    p = Path(path)
    try:
        if p.is_dir():
            raise ReportError(f"report {shown}: is a directory, not a file")
        if p.stat().st_size > MAX_REPORT_BYTES:
            raise ReportError(f"report {shown}: larger than {MAX_REPORT_BYTES >> 20} MiB: "
                              "not a mission report")
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ReportError(f"report {shown}: no such file") from None
    except UnicodeDecodeError:
        raise ReportError(f"report {shown}: not UTF-8 text: not a mission report") from None
    except OSError as exc:
        raise ReportError(f"report {shown}: cannot read it: {exc.strerror or exc}") from None
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ReportError(f"report {shown}: not valid JSON ({exc.msg}, line {exc.lineno} "
                          f"column {exc.colno}): a report cut short, or not a report")from None
    if not isinstance(doc, dict) or not isinstance(doc.get("missions"), list):
        raise ReportError(f'report {shown}: not a mission report (no "missions" list)')
    return doc


class _Fields:
    """Typed access to one mission's fields, each failure naming the field."""

    def __init__(self, doc: dict[str, Any], where: str):
        self.doc, self.where = doc, where

    def fail(self, key: str, what: str) -> ReportError:
        return ReportError(f"{self.where}.{key}: {what}")

    def text(self, key: str, default: str | None = None, optional: bool = False) -> Any:
        value = self.doc.get(key, default)
        if value is None and optional:
            return None
        if not isinstance(value, str):
            raise self.fail(key, "missing, or not a string")
        return value

    def number(self, key: str, default: float | None = None, optional: bool = False) -> Any:
        value = self.doc.get(key, default)
        if value is None and optional:
            return None
        return _number(value, lambda what: self.fail(key, what))

    def ids(self, key: str) -> list[str]:
        value = self.doc.get(key, [])
        if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
            raise self.fail(key, "not a list of ids")
        return list(value)

    def records(self, key: str) -> list[dict[str, Any]]:
        value = self.doc.get(key)
        if value is None:
            return []
        if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
            raise self.fail(key, "not a list of records")
        return value


def _number(value: Any, fail: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise fail("missing, or not a finite number")
    return float(value)


def _point(value: Any, fail: Any) -> tuple[float, float] | None:
    if value is None:
        return None
    if not isinstance(value, list) or len(value) != 2:
        raise fail("not an [x, y] pair")
    return _number(value[0], fail), _number(value[1], fail)


def _report_map(doc: dict[str, Any], source: str) -> FloorMap:
    raw = doc.get("map")
    if raw is None:
        raise ReportError(f"report {source!r} carries no map (a building-sized map stays in "
                          "its config): give the config it ran with, --config FILE")
    try:
        cfg = MapConfig.model_validate(raw)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first["loc"])
        raise ReportError(f"report {source!r}: its map is not valid: map.{where}: "
                          f"{first['msg']}") from None
    problems = list(check_map(cfg))
    if problems:
        where, what = problems[0]
        raise ReportError(f"report {source!r}: its map is not valid: {where}: {what}")
    return FloorMap.from_config(cfg)


def load_run(doc: dict[str, Any], mission: int, floor_map: FloorMap | None,
             source: str = "<report>") -> RunData:
    """Mission number `mission` (1-based) of a report read by `read_report`, on
    `floor_map` (None: the map the report carries)."""
    missions = doc.get("missions")
    if not isinstance(missions, list) or not missions:
        raise ReportError(f"report {source!r}: holds no mission")
    if not 1 <= mission <= len(missions):
        raise ReportError(f"--mission {mission}: report {source!r} holds "
                          f"{len(missions)} mission(s): give 1 to {len(missions)}")
    m = missions[mission - 1]
    where = f"report {source!r}: missions[{mission - 1}]"
    if not isinstance(m, dict):
        raise ReportError(f"{where}: not a record")
    f = _Fields(m, where)
    fm = floor_map if floor_map is not None else _report_map(doc, source)

    route, return_route = f.ids("route"), f.ids("return_route")
    replans_raw = m.get("replans", [])
    if not isinstance(replans_raw, list) or not all(
            isinstance(r, list) and all(isinstance(n, str) for n in r) for r in replans_raw):
        raise f.fail("replans", "not a list of routes")
    replans = [list(r) for r in replans_raw]
    blocked_raw = m.get("blocked_edges", [])
    if not isinstance(blocked_raw, list) or not all(
            isinstance(e, list) and len(e) == 2 and all(isinstance(n, str) for n in e)
            for e in blocked_raw):
        raise f.fail("blocked_edges", "not a list of [from, to] corridors")
    blocked = [(e[0], e[1]) for e in blocked_raw]
    source_id, destination = f.text("source"), f.text("destination")
    for key, nodes in (("source", [source_id]), ("destination", [destination]),
                       ("route", route), ("return_route", return_route),
                       *((f"replans[{i}]", r) for i, r in enumerate(replans)),
                       *((f"blocked_edges[{i}]", list(e)) for i, e in enumerate(blocked))):
        unknown = next((n for n in nodes if n not in fm), None)
        if unknown is not None:
            raise f.fail(key, f"names node {unknown!r}, which the map has not: draw it on "
                              "the map the mission ran on (--config FILE)")

    t, xy, sigma, true_xy = _trajectory(m.get("trajectory"), f)
    reads = []
    for i, r in enumerate(f.records("tag_reads")):
        rf = _Fields(r, f"{where}.tag_reads[{i}]")
        reads.append(TagRead(rf.text("tag"), rf.number("t"), rf.number("x"), rf.number("y")))
    misses = []
    for i, r in enumerate(f.records("tag_misses")):
        rf = _Fields(r, f"{where}.tag_misses[{i}]")
        misses.append(TagMiss(rf.text("tag"), rf.text("kind", "node"), rf.number("t")))
    if "tag_misses" not in m:  # an older report: only the ids
        misses = ([TagMiss(n, "node", None) for n in f.ids("tags_missed")]
                  + [TagMiss(n, "corridor", None) for n in f.ids("corridor_tags_missed")])
    return RunData(
        floor_map=fm, index=mission, count=len(missions),
        mission_id=str(m.get("mission_id", mission)), source=source_id,
        destination=destination, status=f.text("status", "unknown"),
        failure=f.text("failure", optional=True),
        sim_time_s=f.number("sim_time_s", 0.0), distance_m=f.number("distance_m", 0.0),
        route=route, return_route=return_route, replans=replans, blocked_edges=blocked,
        t=t, xy=xy, sigma=sigma, true_xy=true_xy, reads=reads, misses=misses,
        scans=_scans(f, where), obstacles=_obstacles(f, where),
        closest=_closest(m.get("closest_approach"), where),
        tags_expected=int(f.number("tags_expected", 0)),
        tags_first_pass=int(f.number("tags_first_pass", 0)),
        collisions=(None if m.get("collisions") is None
                    else int(f.number("collisions"))),
        truth=m.get("truth") if isinstance(m.get("truth"), dict) else None)


def _trajectory(raw: Any, f: _Fields) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                np.ndarray | None]:
    if raw is None:
        return np.zeros(0), np.zeros((0, 2)), np.zeros(0), None
    if not isinstance(raw, dict):
        raise f.fail("trajectory", "not a record")
    columns: dict[str, np.ndarray] = {}
    for key in ("t", "x", "y", "sigma_m", "true_x", "true_y"):
        value = raw.get(key)
        if value is None and key.startswith("true_"):
            continue
        if not isinstance(value, list) or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
            raise f.fail(f"trajectory.{key}", "missing, or not a list of numbers")
        columns[key] = np.asarray(value, dtype=float)
    lengths = {len(c) for c in columns.values()}
    if len(lengths) != 1:
        raise f.fail("trajectory", "its columns differ in length")
    if not all(np.isfinite(c).all() for c in columns.values()):
        raise f.fail("trajectory", "holds a number that is not finite")
    true_xy = None
    if "true_x" in columns and "true_y" in columns:
        true_xy = np.column_stack([columns["true_x"], columns["true_y"]])
    return (columns["t"], np.column_stack([columns["x"], columns["y"]]), columns["sigma_m"],
            true_xy)


def _scans(f: _Fields, where: str) -> list[Scan]:
    areas = f.records("relocation_areas")
    summaries = f.records("relocation_scans")
    out = []
    for i, a in enumerate(areas):
        af = _Fields(a, f"{where}.relocation_areas[{i}]")
        region = _point(a.get("region_m"), lambda what, af=af: af.fail("region_m", what))
        summary = summaries[i] if i < len(summaries) else {}
        scan_s = summary.get("scan_s")
        out.append(Scan(
            missed=af.text("missed"), found=af.text("found", optional=True),
            t=af.number("t", optional=True), end_t=af.number("end_t", optional=True),
            start=_point(a.get("start"), lambda what, af=af: af.fail("start", what)),
            centre=_point(a.get("centre"), lambda what, af=af: af.fail("centre", what)),
            axis_deg=af.number("axis_deg", optional=True), region_m=region,
            scan_s=float(scan_s) if isinstance(scan_s, (int, float)) else None,
            resume=a.get("resume") is True))
    if not areas:  # an older report: what was missed and found, not where
        for i, s in enumerate(summaries):
            sf = _Fields(s, f"{where}.relocation_scans[{i}]")
            out.append(Scan(sf.text("missed"), sf.text("found", optional=True), None, None,
                            None, None, None, None, sf.number("scan_s", optional=True)))
    return out


def _obstacles(f: _Fields, where: str) -> list[Obstacle]:
    out = []
    for i, o in enumerate(f.records("obstacles")):
        of = _Fields(o, f"{where}.obstacles[{i}]")
        out.append(Obstacle(str(o.get("cls", "obstacle")), of.number("x"), of.number("y"),
                            of.number("radius_m"),
                            _point(o.get("to"), lambda what, of=of: of.fail("to", what))))
    return out


def _closest(raw: Any, where: str) -> Closest | None:
    if raw is None:
        return None
    if not isinstance(raw, dict):
        raise ReportError(f"{where}.closest_approach: not a record")
    cf = _Fields(raw, f"{where}.closest_approach")
    robot = _point(raw.get("robot"), lambda what: cf.fail("robot", what))
    obstacle = _point(raw.get("obstacle"), lambda what: cf.fail("obstacle", what))
    if robot is None or obstacle is None:
        raise cf.fail("robot" if robot is None else "obstacle", "missing")
    return Closest(cf.number("gap_m"), cf.number("t", optional=True), robot, obstacle,
                   str(raw.get("cls", "obstacle")))


# --------------------------------------------------------------------------- geometry


def offset_route(points: Sequence[tuple[float, float]], d: float) -> list[tuple[float, float]]:
    """The polyline moved `d` to the right of its way of travel, corners mitred (a U-turn
    gets both sides' points)."""
    pts = [p for i, p in enumerate(points) if i == 0 or p != points[i - 1]]
    if len(pts) < 2:
        return list(pts)

    def right(a: tuple[float, float], b: tuple[float, float]) -> tuple[float, float]:
        dx, dy = b[0] - a[0], b[1] - a[1]
        n = math.hypot(dx, dy)
        return dy / n, -dx / n

    out = []
    for i, p in enumerate(pts):
        n_in = right(pts[i - 1], p) if i > 0 else None
        n_out = right(p, pts[i + 1]) if i + 1 < len(pts) else None
        if n_in is None or n_out is None:
            n = n_in or n_out
            assert n is not None
            out.append((p[0] + d * n[0], p[1] + d * n[1]))
            continue
        dot = n_in[0] * n_out[0] + n_in[1] * n_out[1]
        if dot < -0.999:  # turning back: round the end
            out += [(p[0] + d * n_in[0], p[1] + d * n_in[1]),
                    (p[0] + d * n_out[0], p[1] + d * n_out[1])]
            continue
        k = d / (1.0 + dot)
        out.append((p[0] + k * (n_in[0] + n_out[0]), p[1] + k * (n_in[1] + n_out[1])))
    return out


def band_polygons(xy: np.ndarray, half: np.ndarray) -> list[np.ndarray]:
    """A band of half-width `half[i]` round the polyline `xy`: one quadrilateral per
    segment, and an octagon at each vertex to close the joints."""
    polys: list[np.ndarray] = []
    if len(xy) == 0:
        return polys
    d = np.diff(xy, axis=0)
    lengths = np.hypot(d[:, 0], d[:, 1])
    for i in np.nonzero(lengths > 1e-9)[0]:
        nx, ny = -d[i, 1] / lengths[i], d[i, 0] / lengths[i]
        a, b = xy[i], xy[i + 1]
        ha, hb = half[i], half[i + 1]
        polys.append(np.array([[a[0] + nx * ha, a[1] + ny * ha], [b[0] + nx * hb, b[1] + ny * hb],
                               [b[0] - nx * hb, b[1] - ny * hb], [a[0] - nx * ha, a[1] - ny * ha]]))
    angles = np.linspace(0, 2 * np.pi, 9)[:-1]
    ring = np.column_stack([np.cos(angles), np.sin(angles)])
    for p, h in zip(xy, half):
        if h > 0:
            polys.append(p + h * ring)
    return polys


def scan_region(centre: tuple[float, float], axis_deg: float,
                region_m: tuple[float, float]) -> np.ndarray:
    """The corners of the region a scan had to cover: `region_m` = (along, across) its
    axis, half-extents, round `centre`."""
    a = math.radians(axis_deg)
    u, n = np.array([math.cos(a), math.sin(a)]), np.array([-math.sin(a), math.cos(a)])
    c = np.asarray(centre, dtype=float)
    along, across = region_m
    return np.array([c + su * along * u + sn * across * n
                     for su, sn in ((1, 1), (1, -1), (-1, -1), (-1, 1))])


# --------------------------------------------------------------------------- drawing


@dataclass
class RunArtists:
    """What `render_run` drew, by what each piece stands for."""

    map: MapArtists
    routes: dict[str, Line2D] = field(default_factory=dict)  # "planned", "return", "replan 1"
    blocked: list[Line2D] = field(default_factory=list)  # corridors closed, in order
    estimate: LineCollection | None = None
    band: PolyCollection | None = None
    truth: Line2D | None = None
    #: tags drawn green (read) and red (missed), by id, where they lie
    read_tags: dict[str, tuple[float, float]] = field(default_factory=dict)
    missed_tags: dict[str, Annotation] = field(default_factory=dict)
    #: tags in the report that the map has not (not drawn)
    unplaced_tags: list[str] = field(default_factory=list)
    scans: list[Artist] = field(default_factory=list)
    obstacles: list[Circle] = field(default_factory=list)
    closest: Line2D | None = None
    #: every label placed round what it names (moved apart by `_declutter`)
    labels: list[Annotation] = field(default_factory=list)


def _title(run: RunData) -> str:
    way = f"{run.source} \u2192 {run.destination}"
    if run.return_route:
        way += f" \u2192 {run.source}"
    which = f"mission {run.index} of {run.count}" if run.count > 1 else "mission"
    head = f"{which} {run.mission_id}: {way}, {run.status}"
    if run.failure:
        head += f": {run.failure}"
    return head


def _counted(ids: Sequence[str], most: int = 8) -> str:
    """`E (2), c5-1, F`: each id once, in order, with how often when more than once."""
    counts: dict[str, int] = {}
    for i in ids:
        counts[i] = counts.get(i, 0) + 1
    shown = [f"{i} ({n})" if n > 1 else i for i, n in list(counts.items())[:most]]
    return ", ".join(shown) + (", ..." if len(counts) > most else "")


def _times(ts: Sequence[float | None], most: int = 3) -> str:
    known = [t for t in ts if t is not None]
    if not known:
        return ""
    text = ", ".join(f"{t:.0f}" for t in known[:most])
    return f" at {text}{', ...' if len(known) > most else ''} s"


def _summary(run: RunData) -> str:
    parts = [f"{run.sim_time_s:.1f} s, {run.distance_m:.1f} m driven"]
    if run.tags_expected:
        parts.append(f"tags read on the first pass {run.tags_first_pass}/{run.tags_expected}")
    if run.misses:
        parts.append(f"{len(run.misses)} missed: " + _counted([m.tag for m in run.misses]))
    if run.scans:
        found = [s.found or "nothing" for s in run.scans]
        parts.append(f"{len(run.scans)} relocation scan(s), found {_counted(found)}")
    if run.replans:
        parts.append(f"{len(run.replans)} re-plan(s)")
    if run.blocked_edges:
        parts.append("closed " + ", ".join(f"{a}-{b}" for a, b in run.blocked_edges))
    line2 = []
    if run.truth and isinstance(run.truth.get("max_position_error_m"), (int, float)):
        line2.append(f"simulation: estimate within {run.truth['max_position_error_m']:.2f} m "
                     "of the truth")
    if run.collisions is not None:
        line2.append(f"{run.collisions} collision(s)")
    if run.closest is not None:
        line2.append(f"closest approach {run.closest.gap_m:.2f} m ({run.closest.cls})")
    text = "; ".join(parts)
    return text + ("\n" + "; ".join(line2) if line2 else "")


def _route_xy(fm: FloorMap, nodes: Sequence[str]) -> list[tuple[float, float]]:
    return [fm.position_m(n) for n in nodes]


def _draw_route(ax: Axes, fm: FloorMap, nodes: Sequence[str], color: str, label: str,
                width: float, style: Any = "-", alpha: float = 0.45,
                offset: float = ROUTE_OFFSET_M, arrows: bool = True) -> Line2D | None:
    pts = offset_route(_route_xy(fm, nodes), offset)
    if len(pts) < 2:
        return None
    xs, ys = zip(*pts)
    (line,) = ax.plot(xs, ys, color=color, lw=width, ls=style, alpha=alpha, label=label,
                      solid_capstyle="butt", solid_joinstyle="miter", zorder=1.5)
    # the way of travel: an arrowhead half-way along each leg
    for (x0, y0), (x1, y1) in zip(pts, pts[1:]) if arrows else ():
        if math.hypot(x1 - x0, y1 - y0) < 0.8:
            continue
        mx, my = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
        ux, uy = (x1 - x0), (y1 - y0)
        n = math.hypot(ux, uy)
        ax.add_patch(FancyArrowPatch((mx - 0.15 * ux / n, my - 0.15 * uy / n),
                                     (mx + 0.15 * ux / n, my + 0.15 * uy / n),
                                     arrowstyle="-|>", mutation_scale=12, color=color,
                                     alpha=min(1.0, alpha + 0.35), lw=0, zorder=1.6))
    return line


def render_run(run: RunData) -> tuple[Figure, RunArtists]:
    fm = run.floor_map
    x0, x1, y0, y1 = map_bounds(fm)
    canvas = new_figure(x1 - x0, y1 - y0, top_in=1.2, colorbar=len(run.xy) >= 2)
    fig, ax = canvas.fig, canvas.ax
    out = RunArtists(draw_map(ax, fm, faint=True))
    legend: list[Artist] = []

    for key, nodes, color, label in (("planned", run.route, PLANNED, "planned route"),
                                     ("return", run.return_route, RETURN, "return route")):
        line = _draw_route(ax, fm, nodes, color, label, 5.0)
        if line is not None:
            out.routes[key] = line
            legend.append(line)
    for i, nodes in enumerate(run.replans, 1):
        line = _draw_route(ax, fm, nodes, REPLAN, "route re-planned on the way", 1.6,
                           style=(0, (4, 2)), alpha=0.9, offset=ROUTE_OFFSET_M * 1.6)
        if line is not None:
            out.routes[f"replan {i}"] = line
            if i == 1:
                legend.append(line)

    for a, b in run.blocked_edges:
        (xa, ya), (xb, yb) = fm.position_m(a), fm.position_m(b)
        (line,) = ax.plot([xa, xb], [ya, yb], color=MISSED, lw=2.5, ls=(0, (1, 1.5)),
                          alpha=0.8, zorder=2.0, label="corridor found blocked: closed")
        out.blocked.append(line)
        out.labels.append(_label(ax, (0.5 * (xa + xb), 0.5 * (ya + yb)),
                                 f"closed: {a}-{b}", MISSED, (0, -16)))
        if len(out.blocked) == 1:
            legend.append(line)

    # sigma spans a few millimetres to decimetres: a square-root scale shows both ends
    top = max(100 * float(run.sigma.max()), 1.0) if len(run.sigma) else 1.0
    norm = PowerNorm(0.5, 0.0, top)
    _draw_trajectory(ax, canvas.cax, run, norm, out, legend)
    _draw_tags(ax, run, out, legend, labels=True)
    _draw_scans(ax, run, out, legend, labels=True)
    _draw_obstacles(ax, run, out, legend, labels=True)

    fig.suptitle(_title(run), fontsize=11.5, y=1 - 0.12 / fig.get_size_inches()[1],
                 va="top")
    ax.set_title(_summary(run), fontsize=9, color="#444444")
    fig.legend(handles=legend, loc="upper left", bbox_to_anchor=canvas.legend_at,
               fontsize=8.5, frameon=False)
    close_up = _draw_close_up(canvas, ax, run, norm)
    _declutter(ax, [*out.missed_tags.values(), *out.labels,
                    *(a for a in out.scans if isinstance(a, Annotation))],
               fixed=[*out.map.node_labels.values(), *([close_up] if close_up else [])])
    return fig, out


def _label(ax: Axes, at: tuple[float, float], text: str, color: str,
           offset: tuple[float, float], bold: bool = False, framed: bool = False) -> Annotation:
    """A label `offset` points from what it names, on the side towards the middle of the
    axes (so it stays on the picture), with a thin leader line back to it."""
    (x0, x1), mid = ax.get_xlim(), 0.5 * sum(ax.get_xlim())
    dx = offset[0] if at[0] <= mid or x1 - x0 <= 0 else -offset[0]
    return ax.annotate(
        text, at, xytext=(dx, offset[1]), textcoords="offset points",
        ha="left" if dx >= 0 else "right", va="center", fontsize=8, color=color,
        fontweight="bold" if bold else "normal", zorder=6,
        arrowprops={"arrowstyle": "-", "color": color, "lw": 0.7, "shrinkA": 0,
                    "shrinkB": 4},
        bbox={"boxstyle": "round,pad=0.2", "fc": "white", "ec": color if framed else "none",
              "lw": 0.6, "alpha": 0.9})


def _declutter(ax: Axes, labels: Sequence[Annotation], fixed: Sequence[Artist]) -> None:
    """Move labels that would cover one another (or a node's id) up or down, a line at a
    time, keeping each inside the axes; the leader line still points at what it names."""
    fig = ax.figure
    renderer = fig.canvas.get_renderer()  # type: ignore[attr-defined]
    taken = [a.get_window_extent(renderer).padded(2) for a in fixed]
    frame = ax.get_window_extent(renderer)
    step = 13.0 * fig.dpi / 72  # a line of 8-point text, in pixels

    def box(a: Annotation) -> Any:
        # the text alone: an annotation's own extent takes in its leader line too
        a.update_positions(renderer)
        return Text.get_window_extent(a, renderer).padded(3)

    for label in labels:
        x, y = label.xyann
        choice = None
        for k in range(25):
            dy = ((k + 1) // 2) * (1 if k % 2 else -1) * step * 72 / fig.dpi
            label.xyann = (x, y + dy)
            b = box(label)
            inside = (frame.x0 <= b.x0 and b.x1 <= frame.x1 and frame.y0 <= b.y0
                      and b.y1 <= frame.y1)
            if inside and not any(b.overlaps(t) for t in taken):
                choice = (x, y + dy)
                break
        label.xyann = choice if choice is not None else (x, y)
        taken.append(box(label))


#: the close-up draws the trajectory from this long before what it shows to after it, s
CLOSE_UP_BEFORE_S, CLOSE_UP_AFTER_S = 8.0, 4.0


@dataclass(frozen=True, slots=True)
class CloseUp:
    x: float
    y: float
    half_m: float  # half the side of the square shown
    title: str
    #: the stretch of the mission whose trajectory it draws (None: all of it)
    during: tuple[float, float] | None


def close_up_window(run: RunData) -> CloseUp | None:
    """The close-up: round the first relocation scan (its region is centimetres across),
    else round the closest approach; None: neither."""
    for i, s in enumerate(run.scans, 1):
        at = s.centre or s.start
        if at is None:
            continue
        points = [p for p in (s.centre, s.start) if p is not None]
        if s.t is not None and s.end_t is not None and len(run.xy):
            inside = (run.t >= s.t - 1e-6) & (run.t <= s.end_t + 1e-6)
            points += [tuple(p) for p in run.xy[inside]]
        xy = np.array(points, dtype=float)
        lo, hi = xy.min(axis=0), xy.max(axis=0)
        centre = 0.5 * (lo + hi)
        half = max(0.45, 0.5 * float((hi - lo).max()) + 0.2)
        during = None
        if s.t is not None:
            during = (s.t - CLOSE_UP_BEFORE_S, (s.end_t or s.t) + CLOSE_UP_AFTER_S)
        return CloseUp(float(centre[0]), float(centre[1]), half,
                       f"close-up: relocation scan {i}", during)
    c = run.closest
    if c is not None:
        radius = max((ob.radius_m for ob in run.obstacles), default=0.3)
        half = max(0.6, 0.5 * math.dist(c.robot, c.obstacle) + radius + 0.25)
        during = None if c.t is None else (c.t - 2 * CLOSE_UP_BEFORE_S,
                                           c.t + 2 * CLOSE_UP_BEFORE_S)
        return CloseUp(0.5 * (c.robot[0] + c.obstacle[0]), 0.5 * (c.robot[1] + c.obstacle[1]),
                       half, "close-up: the closest approach", during)
    return None


def _draw_close_up(canvas: Canvas, main: Axes, run: RunData, norm: Normalize) -> Axes | None:
    window = close_up_window(run)
    if window is None:
        return None
    cx, cy, half = window.x, window.y, window.half_m
    zax = canvas.side_axes(3.0)
    full = run
    if window.during is not None and len(run.t):  # only then: the way back would hide it
        keep = (run.t >= window.during[0]) & (run.t <= window.during[1])
        run = dataclasses.replace(
            run, t=run.t[keep], xy=run.xy[keep], sigma=run.sigma[keep],
            true_xy=None if run.true_xy is None else run.true_xy[keep])
    scratch = RunArtists(draw_map(zax, run.floor_map, faint=True, zoomed=True))
    ignored: list[Artist] = []
    for nodes, color in ((run.route, PLANNED), (run.return_route, RETURN)):
        _draw_route(zax, run.floor_map, nodes, color, "", 9.0, arrows=False)
    _draw_trajectory(zax, None, run, norm, scratch, ignored, width=3.0)
    _draw_tags(zax, run, scratch, ignored, labels=False)
    _draw_scans(zax, run, scratch, ignored, labels=False)
    _draw_obstacles(zax, run, scratch, ignored, labels=False)
    zax.set_xlim(cx - half, cx + half)
    zax.set_ylim(cy - half, cy + half)
    zax.set_aspect("equal", adjustable="box")
    zax.set_xlabel("x (m)", fontsize=7.5)
    zax.set_ylabel("y (m)", fontsize=7.5)
    zax.tick_params(labelsize=7)
    title = window.title
    if window.during is not None:
        title += (f"\n(trajectory from {max(0.0, window.during[0]):.0f} s to "
                  f"{min(full.sim_time_s or math.inf, window.during[1]):.0f} s)")
    zax.set_title(title, fontsize=8.5)
    main.add_patch(Rectangle((cx - half, cy - half), 2 * half, 2 * half, fill=False,
                             edgecolor="#555555", lw=0.8, ls=(0, (2, 2)), zorder=6))
    main.annotate("close-up", (cx - half, cy + half), xytext=(-2, 2), ha="right",
                  textcoords="offset points", fontsize=7, color="#555555", zorder=6)
    return zax


def _draw_trajectory(ax: Axes, cax: Axes | None, run: RunData, norm: Normalize,
                     out: RunArtists, legend: list[Artist], width: float = 2.4) -> None:
    if len(run.xy) == 0:
        ax.text(0.5, 0.02, "no trajectory in this report (written by an older alpha-n?)",
                transform=ax.transAxes, ha="center", fontsize=8, color=MISSED)
        return
    # over the floor, under the walls and centre lines (a wide band would hide them)
    band = PolyCollection(band_polygons(run.xy, BAND_SIGMAS * run.sigma), facecolors=BAND,
                          edgecolors="none", zorder=0.7)
    ax.add_collection(band)
    out.band = band
    legend.append(Patch(facecolor=BAND, label=f"\u00b1{BAND_SIGMAS:g}\u03c3 of the estimate "
                                              "(to scale)"))
    if len(run.xy) >= 2:
        segments = np.stack([run.xy[:-1], run.xy[1:]], axis=1)
        sigma_cm = 100 * 0.5 * (run.sigma[:-1] + run.sigma[1:])
        lc = LineCollection(list(segments), array=sigma_cm, cmap=CMAP, norm=norm,
                            linewidths=width, zorder=3.2, capstyle="round")
        ax.add_collection(lc)
        out.estimate = lc
        if cax is not None:
            bar = cax.figure.colorbar(lc, cax=cax, orientation="horizontal")
            bar.set_label("estimated trajectory, coloured by its position \u03c3 (cm)",
                          fontsize=8.5)
            bar.ax.tick_params(labelsize=7.5)
        legend.append(Line2D([], [], color="#21918c", lw=2.4,
                             label="estimated trajectory (colour: \u03c3)"))
    if run.true_xy is not None and len(run.true_xy) >= 2:
        (truth,) = ax.plot(run.true_xy[:, 0], run.true_xy[:, 1], color=TRUTH,
                           lw=0.8 * width / 2.4, ls=(0, (2.5, 2)), alpha=0.75, zorder=3.3,
                           label="true trajectory (simulation)")
        out.truth = truth
        legend.append(truth)


def _draw_tags(ax: Axes, run: RunData, out: RunArtists, legend: list[Artist],
               labels: bool) -> None:
    fm = run.floor_map
    for r in run.reads:
        if not fm.is_tag(r.tag):
            out.unplaced_tags.append(r.tag)
        elif r.tag not in out.read_tags:
            out.read_tags[r.tag] = fm.tag_position_m(r.tag)
    corridor = [xy for tag, xy in out.read_tags.items() if tag not in fm]
    nodes = [xy for tag, xy in out.read_tags.items() if tag in fm]
    if corridor:
        xy = np.array(corridor)
        ax.scatter(xy[:, 0], xy[:, 1], s=46, facecolors=READ, edgecolors="white",
                   linewidths=0.8, zorder=4)
    if nodes:  # round the node's label, which would hide a dot
        xy = np.array(nodes)
        ax.scatter(xy[:, 0], xy[:, 1], s=420 if labels else 160, facecolors="none",
                   edgecolors=READ, linewidths=2.2, zorder=5.5)
    if out.read_tags:
        legend.append(Line2D([], [], ls="none", marker="o", markersize=7,
                             markerfacecolor=READ, markeredgecolor="white",
                             label="tag read (at a node: a green ring)"))
    by_tag: dict[str, list[float | None]] = {}
    for m in run.misses:
        if not fm.is_tag(m.tag):
            out.unplaced_tags.append(m.tag)
            continue
        by_tag.setdefault(m.tag, []).append(m.t)
    for tag, when in by_tag.items():
        x, y = fm.tag_position_m(tag)
        ax.scatter([x], [y], marker="x", s=90 if labels else 60, color=MISSED,
                   linewidths=2.2, zorder=5.6)
        if labels:  # once per tag, every time it was missed
            out.missed_tags[tag] = _label(ax, (x, y), f"missed {tag}{_times(when)}", MISSED,
                                          (12, 12), bold=True)
    if run.misses:
        legend.append(Line2D([], [], ls="none", marker="x", markersize=8, color=MISSED,
                             markeredgewidth=2.2, label="tag missed"))


def _draw_scans(ax: Axes, run: RunData, out: RunArtists, legend: list[Artist],
                labels: bool) -> None:
    drawn = False
    #: scans of one missed tag at one place share a label
    groups: dict[tuple[str, float, float], list[tuple[int, Scan]]] = {}
    for i, s in enumerate(run.scans, 1):
        if s.t is not None and s.end_t is not None and len(run.xy):
            inside = (run.t >= s.t - 1e-6) & (run.t <= s.end_t + 1e-6)
            if inside.sum() >= 2:
                (line,) = ax.plot(run.xy[inside, 0], run.xy[inside, 1], color=SCAN,
                                  lw=4.5 if labels else 7.0, alpha=0.35,
                                  solid_capstyle="round", zorder=3.0)
                out.scans.append(line)
        at = s.centre or s.start
        if s.centre is not None and s.axis_deg is not None and s.region_m is not None:
            corners = scan_region(s.centre, s.axis_deg, s.region_m)
            patch = Polygon(corners, closed=True, facecolor=SCAN, alpha=0.2, edgecolor=SCAN,
                            lw=1.2, zorder=3.5)
            ax.add_patch(patch)
            out.scans.append(patch)
        if s.start is not None:
            out.scans.append(ax.scatter([s.start[0]], [s.start[1]], marker="o",
                                        s=28 if labels else 45, facecolors="white",
                                        edgecolors=SCAN, linewidths=1.5, zorder=4.6))
        if at is None:
            continue
        drawn = True
        if labels:  # a ring round it: a scan's region is often a few centimetres across
            out.scans.append(ax.scatter([at[0]], [at[1]], marker="o", s=260,
                                        facecolors="none", edgecolors=SCAN, linewidths=1.4,
                                        zorder=4.6))
        groups.setdefault((s.missed, round(at[0], 1), round(at[1], 1)), []).append((i, s))
    for (missed, _, _), scans in groups.items() if labels else ():
        at = scans[0][1].centre or scans[0][1].start
        assert at is not None
        numbers = ", ".join(str(i) for i, _ in scans)
        found = ", ".join(s.found or "nothing (lost)" for _, s in scans)
        took = ", ".join(f"{s.scan_s:.1f} s" for _, s in scans if s.scan_s is not None)
        name = "relocation scan" + ("s" if len(scans) > 1 else "")
        why = (f"after a restart, around {missed}" if all(s.resume for _, s in scans)
               else f"missed {missed}")
        out.scans.append(_label(ax, at, f"{name} {numbers}: {why}, found {found}"
                                        + (f" ({took})" if took else ""), SCAN, (16, -30),
                                framed=True))
    if drawn:
        legend.append(Line2D([], [], color=SCAN, lw=4.5, alpha=0.35,
                             label="relocation scan: driven while searching"))
        legend.append(Patch(facecolor=SCAN, alpha=0.2, edgecolor=SCAN,
                            label="relocation scan: the region to cover"))
        legend.append(Line2D([], [], ls="none", marker="o", markersize=5,
                             markerfacecolor="white", markeredgecolor=SCAN,
                             label="where the miss was noticed"))


def _draw_obstacles(ax: Axes, run: RunData, out: RunArtists, legend: list[Artist],
                    labels: bool) -> None:
    for ob in run.obstacles:
        circle = Circle((ob.x, ob.y), ob.radius_m, facecolor=OBSTACLE, edgecolor="#3e2723",
                        alpha=0.7, zorder=3.6)
        ax.add_patch(circle)
        out.obstacles.append(circle)
        if ob.to is not None:
            ax.add_patch(Circle(ob.to, ob.radius_m, facecolor="none", edgecolor=OBSTACLE,
                                ls="--", lw=1.0, zorder=3.6))
            ax.add_patch(FancyArrowPatch((ob.x, ob.y), ob.to, arrowstyle="-|>",
                                         mutation_scale=12, color=OBSTACLE, lw=1.0,
                                         ls="--", zorder=3.6))
        if labels:
            out.labels.append(ax.annotate(ob.cls, (ob.x, ob.y), xytext=(0, -14),
                                          textcoords="offset points", ha="center",
                                          fontsize=7, color="#3e2723", zorder=6))
    if run.obstacles:
        legend.append(Patch(facecolor=OBSTACLE, alpha=0.7, label="obstacle (simulation)"))
        if any(ob.to is not None for ob in run.obstacles):
            legend.append(Line2D([], [], color=OBSTACLE, ls="--", lw=1.0,
                                 label="walker: where it walks"))
    c = run.closest
    if c is not None:
        (line,) = ax.plot([c.robot[0], c.obstacle[0]], [c.robot[1], c.obstacle[1]],
                          color=CLOSEST, lw=1.2, marker="o", markersize=4, zorder=5,
                          label="closest approach (robot centre to obstacle centre)")
        out.closest = line
        legend.append(line)
        if labels:
            when = "" if c.t is None else f" at {c.t:.0f} s"
            out.labels.append(_label(ax, c.robot, f"closest: {c.gap_m:.2f} m from the "
                                                  f"{c.cls}{when}", CLOSEST, (10, 16)))


def plot_run(run: RunData, path: str | Path) -> RunArtists:
    """Draw the mission and write it as a PNG (atomically); what was drawn comes back."""
    fig, drawn = render_run(run)
    save_png(fig, path)
    return drawn
