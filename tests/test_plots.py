"""`alpha-n plot-map` and `alpha-n plot-run`: the geometry they draw, the report fields they
draw from (the decimated trajectory, tags, scans, obstacles), the PNGs, and bad inputs."""

from __future__ import annotations

import asyncio
import json
import math
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from alpha_n_daemon import exit_codes
from alpha_n_daemon.cli import main
from alpha_n_daemon.config import load_config
from alpha_n_daemon.map_config import MapConfig
from alpha_n_daemon.messages import NodeObservation, Pose, TagEvent
from alpha_n_daemon.mission_report import MissionResult, report_json
from alpha_n_daemon.mission_track import TRACK_EVERY_M, TRACK_EVERY_S, MissionTrack
from alpha_n_daemon.planning import FloorMap
from alpha_n_daemon.plots.map_plot import corridor_shapes, map_figure, one_way_arrows
from alpha_n_daemon.plots.run_plot import (
    band_polygons,
    close_up_window,
    load_run,
    offset_route,
    read_report,
    render_run,
    scan_region,
)
from alpha_n_daemon.runtime.supervisor import Daemon
from alpha_n_daemon.runtime.virtual_time import VirtualTimeLoop
from tests.sim.harness import config

REPO = Path(__file__).resolve().parents[1]
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"

#: a square of four nodes, two corridors one-way (A->B, C->D), a named corridor tag t1 on
#: C-D, a node without a tag (D) and a corridor whose cost is not its length (D-A)
ONE_WAY_MAP = """\
extends = "{base}"

[map]
cell_size_m = 1.0
[[map.nodes]]
id = "A"
row = 0
col = 0
[[map.nodes]]
id = "B"
row = 0
col = 4
[[map.nodes]]
id = "C"
row = 3
col = 4
[[map.nodes]]
id = "D"
row = 3
col = 0
kind = "junction"
tag = false
[[map.edges]]
from = "A"
to = "B"
bidirectional = false
[[map.edges]]
from = "B"
to = "C"
[[map.edges]]
from = "C"
to = "D"
bidirectional = false
tag_spacing_m = 0
[[map.edges]]
from = "D"
to = "A"
weight_m = 9
[[map.tags]]
id = "t1"
row = 3
col = 2

[[missions]]
source = "A"
destination = "C"
"""


def cli(*args: str) -> tuple[int, str, str]:
    """`alpha-n ARGS` in this process: (exit code, stdout, stderr)."""
    import contextlib
    import io

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(list(args))
        except SystemExit as exc:  # a config error: load_config_or_exit's exit 2
            code = int(exc.code or 0)
    return code, out.getvalue(), err.getvalue()


def png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == PNG_SIGNATURE, "not a PNG"
    assert data[12:16] == b"IHDR"
    width, height = struct.unpack(">II", data[16:24])
    return width, height


@pytest.fixture
def one_way_config(tmp_path: Path) -> Path:
    path = tmp_path / "one_way.toml"
    path.write_text(ONE_WAY_MAP.format(base=REPO / "config.toml"))
    return path


def floor(path: Path | str) -> FloorMap:
    return FloorMap.from_config(load_config(path).map)


# --------------------------------------------------------------------------- the map picture


def test_corridor_labels_give_the_length_and_a_cost_that_differs():
    labels = {(s.a, s.b): s.label() for s in corridor_shapes(floor(REPO / "config.toml"))}
    assert len(labels) == 9  # each physical corridor once, not each arc
    assert labels[("A", "B")] == "5 m"
    assert labels[("B", "E")] == "6 m, cost 9"  # the kitchen door
    assert labels[("C", "F")] == "6 m, cost 7.5"  # the ramp


def test_two_one_way_arcs_with_their_own_costs_are_one_corridor_with_both():
    cfg = MapConfig.model_validate({
        "cell_size_m": 0.5, "nodes": [{"id": "A", "row": 0, "col": 0},
                                      {"id": "B", "row": 0, "col": 6}],
        "edges": [{"from": "A", "to": "B", "bidirectional": False, "weight_m": 2},
                  {"from": "B", "to": "A", "bidirectional": False, "weight_m": 4}]})
    (shape,) = corridor_shapes(FloorMap.from_config(cfg))
    assert shape.one_way is None  # both ways can be driven: no arrow
    assert shape.label() == "3 m, cost 2 A\u2192B / 4 B\u2192A"
    assert one_way_arrows([shape]) == []


def test_one_way_corridors_get_arrows_pointing_their_way(one_way_config: Path):
    fm = floor(one_way_config)
    shapes = corridor_shapes(fm)
    assert {s.one_way for s in shapes} == {("A", "B"), ("C", "D"), None}
    fig, drawn = map_figure(fm, "one way")
    assert {(a.from_id, a.to_id) for a, _ in drawn.arrows} == {("A", "B"), ("C", "D")}
    assert len(drawn.arrows) == 4  # two on each corridor of 4 m
    ax = fig.axes[0]
    for arrow, patch in drawn.arrows:
        (x0, y0), (x1, y1) = fm.position_m(arrow.from_id), fm.position_m(arrow.to_id)
        (tx, ty), (hx, hy) = arrow.tail, arrow.head
        assert (hx - tx) * (x1 - x0) + (hy - ty) * (y1 - y0) > 0  # from -> to, not back
        assert min(x0, x1) <= tx <= max(x0, x1) and min(y0, y1) <= ty <= max(y0, y1)
        assert patch in ax.patches


def test_every_tag_and_node_is_marked_and_labelled_with_its_id(one_way_config: Path):
    fm = floor(one_way_config)
    _, drawn = map_figure(fm, "one way")
    corridor_ids = {t.id for t in fm.corridor_tags}
    assert corridor_ids == {"c0-1", "t1"}  # spaced on A-B (4 m > 3 m), named on C-D
    assert set(drawn.tag_labels) == corridor_ids
    assert all(label.get_text() == tag for tag, label in drawn.tag_labels.items())
    assert set(drawn.node_labels) == {"A", "B", "C", "D"}
    assert all(label.get_text() == node for node, label in drawn.node_labels.items())
    # node tags where a tag lies, and only there (D has none)
    assert set(drawn.tags) == {"A", "B", "C"} | corridor_ids
    assert drawn.tags["t1"] == pytest.approx(fm.tag_position_m("t1"))
    ring = {n: drawn.node_labels[n].get_bbox_patch().get_linestyle() for n in "AD"}
    assert ring["A"] != ring["D"]  # a tagged node's ring is solid, an untagged one dashed
    labels = {frozenset(k): t.get_text() for k, t in drawn.weight_labels.items()}
    assert labels[frozenset("DA")] == "3 m, cost 9" and labels[frozenset("AB")] == "4 m"


def test_plot_map_writes_the_shipped_floor_and_a_one_way_one(tmp_path: Path,
                                                             one_way_config: Path):
    for cfg in (REPO / "config.toml", one_way_config):
        out = tmp_path / f"{cfg.stem}.png"
        code, stdout, stderr = cli("plot-map", "--config", str(cfg), "-o", str(out))
        assert code == 0, stderr
        assert stdout.strip() == f"wrote {out}"
        width, height = png_size(out)
        assert width > 800 and height > 600
        assert out.stat().st_size > 20_000  # a drawing, not an empty canvas
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []  # no temp


def test_plot_map_with_a_bad_config_names_the_problem(tmp_path: Path):
    bad = tmp_path / "bad.toml"
    text = ONE_WAY_MAP.format(base=REPO / "config.toml")
    bad.write_text(text.replace('to = "C"\n[[', 'to = "X"\n[['))
    out = tmp_path / "m.png"
    code, _, stderr = cli("plot-map", "--config", str(bad), "-o", str(out))
    assert code == exit_codes.USAGE
    assert "is not a valid config" in stderr and "map.edges[1].to: unknown node 'X'" in stderr
    assert not out.exists()


@pytest.mark.parametrize("where,expected", [
    ("missing/dir/m.png", "does not exist"),
    ("", "the path is empty"),
    (".", "is a directory"),
])
def test_plot_map_to_an_unwritable_output_exits_2(tmp_path: Path, monkeypatch, where, expected):
    monkeypatch.chdir(tmp_path)
    code, _, stderr = cli("plot-map", "--config", str(REPO / "config.toml"), "-o", where)
    assert code == exit_codes.USAGE
    assert stderr.startswith("error: -o") and expected in stderr


# --------------------------------------------------------------------------- the trajectory


def _pose(x: float, y: float, t: float, travelled: float, sigma: float = 0.01) -> Pose:
    return Pose(x, y, 0.0, t, (sigma**2, 0.0, sigma**2, 0.0, 0.0, 1e-4), travelled)


def test_the_trajectory_keeps_the_sparser_of_half_a_second_and_5_cm():
    track, result = MissionTrack(100.0), MissionResult("1", "A", "B")
    period, now, x = 0.05, 100.0, 0.0
    for _ in range(200):  # 10 s at 0.3 m/s: one sample per 0.5 s (15 cm > 5 cm)
        pose = _pose(x, 0.0, now, x)
        if track.due(now, pose):
            track.add(now, pose, (x + 0.01, 0.0))
        now, x = now + period, x + 0.3 * period
    for _ in range(200):  # standing for 10 s: nothing
        pose = _pose(x, 0.0, now, x)
        if track.due(now, pose):
            track.add(now, pose, (x, 0.0))
        now += period
    for _ in range(100):  # creeping at 1 cm/s for 5 s: one sample per 5 cm
        pose = _pose(x, 0.0, now, x)
        if track.due(now, pose):
            track.add(now, pose, (x, 0.0))
        now, x = now + period, x + 0.01 * period
    track.finish(result, now, _pose(x, 0.0, now, x), (x, 0.0))
    tr = result.trajectory
    assert tr is not None
    t = np.array(tr["t"])
    assert t[0] == 0.0 and t[-1] == pytest.approx(now - 100.0, abs=0.01)  # first and last
    gaps = np.diff(t[:-1])
    assert (gaps >= TRACK_EVERY_S - 1e-9).all()
    moving = t[t <= 10.0]
    assert 18 <= len(moving) <= 21  # about every 0.5 s, not every period
    assert not ((t > 10.5) & (t < 20.0)).any()  # standing: no sample
    assert np.diff(np.array(tr["x"])[:-1]).min() >= TRACK_EVERY_M - 1e-9
    assert len(tr["true_x"]) == len(tr["x"]) == len(tr["sigma_m"]) == len(t)
    assert tr["true_x"][1] == pytest.approx(tr["x"][1] + 0.01, abs=1e-3)
    assert tr["sigma_m"][0] == pytest.approx(0.01, abs=1e-4)


def test_a_ten_minute_mission_adds_well_under_100_kb():
    track, result = MissionTrack(0.0), MissionResult("1", "A", "B")
    now, x = 0.0, 0.0
    while now < 600.0:  # driving all the time, the worst case
        pose = _pose(13.0 * math.sin(x / 13.0), -6.0 + 0.1 * math.cos(x), now, x, 0.0123)
        if track.due(now, pose):
            track.add(now, pose, (pose.x + 0.123, pose.y - 0.045))
        now, x = now + 0.05, x + 0.3 * 0.05
    empty = len(report_json({"missions": [vars(MissionResult("1", "A", "B"))]}))
    track.finish(result, now, None, None)
    size = len(report_json({"missions": [vars(result)]})) - empty
    assert len(result.trajectory["t"]) > 1000
    assert size < 70_000


def test_tag_reads_misses_and_scans_are_recorded_with_where_and_when():
    track, result = MissionTrack(10.0), MissionResult("1", "A", "F")
    tag = TagEvent("AA", "D", None, 15.0)
    track.observed(NodeObservation(tag, True, 0.01, ""), _pose(0.0, -6.0, 15.0, 6.0))
    track.observed(NodeObservation(tag, False, math.nan, ""), _pose(0.0, -6.0, 15.1, 6.05))
    track.event("corridor_tag_missed", {"tag": "c5-1", "sigma_m": 0.02}, 20.0,
                _pose(2.6, -6.0, 20.0, 8.6))
    track.event("tag_missed", {"node": "E", "sigma_m": 0.03}, 30.0, _pose(5.1, -6.0, 30, 11))
    track.event("relocation_started", {"missed": "E", "centre": [5.0, -6.0],
                                       "region_m": [0.08, 0.1], "axis_deg": 180}, 31.0,
                Pose(5.0, -6.01, math.pi - 0.1, 31.0, None, 11.1))
    track.event("relocated", {"node": "E"}, 38.0, _pose(5.0, -5.98, 38.0, 12.0))
    track.finish(result, 40.0, _pose(5.0, -6.0, 40.0, 12.0), None)
    assert result.tag_reads == [{"tag": "D", "t": 5.0, "x": 0.0, "y": -6.0}]  # once a pass
    assert [(m["tag"], m["kind"], m["t"]) for m in result.tag_misses] == [
        ("c5-1", "corridor", 10.0), ("E", "node", 20.0)]
    (scan,) = result.relocation_areas
    assert scan == {"missed": "E", "t": 20.0, "start": [5.1, -6.0], "centre": [5.0, -6.0],
                    "axis_deg": 180, "region_m": [0.08, 0.1], "sweep_start": [5.0, -6.01],
                    "found": "E", "end_t": 28.0, "end": [5.0, -5.98]}
    assert "true_x" not in result.trajectory  # no truth: not a simulation


def test_the_report_keeps_long_columns_on_one_line_and_reads_back_the_same():
    doc = {"missions": [{"route": ["A", "B"], "trajectory": {"every_s": 0.5, "t": [0, 0.5, 1],
                                                             "x": [0.0, 0.15, 0.3]},
                         "tag_reads": [{"tag": "A", "t": 0.0, "x": 0.0, "y": 0.0}]}],
           "map": {"cell_size_m": 1.0, "nodes": [{"id": "A", "row": 0, "col": 0}]},
           "rfid": {"polls": 3}}
    before = json.dumps(doc)
    text = report_json(doc)
    assert json.loads(text) == doc and json.dumps(doc) == before  # same data, doc untouched
    lines = text.splitlines()
    assert '        "t": [0, 0.5, 1],' in lines
    assert '        {"tag": "A", "t": 0.0, "x": 0.0, "y": 0.0}' in lines
    assert '      {"id": "A", "row": 0, "col": 0}' in lines
    assert '        "A",' in lines  # the old fields as before: one value a line


# --------------------------------------------------------------------------- the run picture


def test_offset_routes_run_right_of_their_way_with_mitred_corners():
    # east 4 m, then south 3 m: right of east is south, right of south is west
    pts = offset_route([(0.0, 0.0), (4.0, 0.0), (4.0, -3.0)], 0.2)
    assert np.allclose(pts, [(0.0, -0.2), (3.8, -0.2), (3.8, -3.0)])
    back = offset_route([(4.0, -3.0), (4.0, 0.0), (0.0, 0.0)], 0.2)
    assert np.allclose(back, [(4.2, -3.0), (4.2, 0.2), (0.0, 0.2)])  # the other side
    u_turn = offset_route([(0.0, 0.0), (2.0, 0.0), (0.0, 0.0)], 0.2)
    assert np.allclose(u_turn, [(0.0, -0.2), (2.0, -0.2), (2.0, 0.2), (0.0, 0.2)])


def test_scan_regions_and_bands_are_to_scale():
    corners = scan_region((5.0, -6.0), 180, (0.08, 0.1))
    assert corners[:, 0].min() == pytest.approx(4.92) and corners[:, 0].max() == pytest.approx(5.08)
    assert corners[:, 1].min() == pytest.approx(-6.1) and corners[:, 1].max() == pytest.approx(-5.9)
    xy = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 0.0], [1.0, -1.0]])
    polys = band_polygons(xy, np.array([0.1, 0.1, 0.1, 0.3]))
    assert len(polys) == 2 + 4  # a quad per segment of some length, a cap per vertex
    assert polys[1][:, 0].min() == pytest.approx(0.7)  # the widening leg: 0.1 -> 0.3


@pytest.fixture(scope="module")
def sim_report(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A short simulated mission A -> B -> A on the shipped floor: a corridor tag missing
    (c0-1, missed both ways), a box beside the corridor (the closest approach)."""
    report = tmp_path_factory.mktemp("run") / "r.json"
    cfg = config({"missions": [{"source": "A", "destination": "B", "wait_s": 1}],
                  "simulation": {"seed": 5, "tag_read_probability": 1.0,
                                 "missing_tags": ["c0-1"],
                                 "obstacles": [{"row": 0.5, "col": 3.5, "radius_m": 0.1}]}})
    daemon = Daemon(cfg, report)
    with asyncio.Runner(loop_factory=VirtualTimeLoop) as runner:
        assert runner.run(daemon.run()) == exit_codes.OK
    return report


def test_the_simulated_report_has_what_the_picture_needs(sim_report: Path):
    doc = json.loads(sim_report.read_text())
    (m,) = doc["missions"]
    assert m["status"] == "completed" and m["route"] == ["A", "B"]  # the old fields stay
    tr = m["trajectory"]
    assert {len(tr[k]) for k in ("t", "x", "y", "sigma_m", "true_x", "true_y")} == {len(tr["t"])}
    assert len(tr["t"]) >= 20
    assert tr["t"] == sorted(tr["t"]) and np.diff(tr["t"][:-1]).min() >= 0.5 - 1e-9
    error = np.hypot(np.subtract(tr["x"], tr["true_x"]), np.subtract(tr["y"], tr["true_y"]))
    assert error.max() <= m["truth"]["max_position_error_m"] + 0.01  # the same truth
    assert [r["tag"] for r in m["tag_reads"]][:2] == ["A", "B"]
    assert [r["tag"] for r in m["tag_misses"] if r["kind"] == "corridor"] == ["c0-1"] * 2
    assert ([r["tag"] for r in m["tag_misses"] if r["kind"] == "node"] == m["tags_missed"]
            == [a["missed"] for a in m["relocation_areas"]])  # a scan for each node missed
    for area, scan in zip(m["relocation_areas"], m["relocation_scans"]):
        assert area["found"] == scan["found"] and area["region_m"] == scan["region_m"]
        assert area["end_t"] - area["t"] == pytest.approx(scan["scan_s"], abs=0.2)
    assert m["obstacles"] == [{"cls": "box", "x": 3.5, "y": -0.5, "radius_m": 0.1,
                               "appear_at_s": 0.0, "remove_at_s": None, "to": None,
                               "speed_mps": 0.0}]
    closest = m["closest_approach"]
    assert closest["gap_m"] == m["min_clearance_m"] > 0
    assert closest["obstacle"] == [3.5, -0.5] and 2.5 < closest["robot"][0] < 4.5
    assert doc["map"]["nodes"][0] == {"id": "A", "row": 0, "col": 0}  # the map rides along


def test_the_run_picture_draws_reads_misses_truth_and_the_closest_approach(sim_report):
    run = load_run(read_report(sim_report), 1, None, source=str(sim_report))
    fig, drawn = render_run(run)
    assert set(drawn.routes) == {"planned", "return"}
    assert {"A", "B"} <= set(drawn.read_tags) and "c0-1" not in drawn.read_tags
    assert set(drawn.missed_tags) == {m.tag for m in run.misses} >= {"c0-1"}
    assert drawn.missed_tags["c0-1"].get_text().count(" s") == 1  # one label, both misses
    assert drawn.estimate is not None and len(drawn.estimate.get_segments()) == len(run.xy) - 1
    assert drawn.truth is not None and len(drawn.truth.get_xdata()) == len(run.xy)
    assert len(drawn.obstacles) == 1 and drawn.obstacles[0].get_radius() == 0.1
    assert drawn.closest is not None
    assert list(drawn.closest.get_xydata()[1]) == [3.5, -0.5]
    window = close_up_window(run)
    assert window is not None
    if not run.scans:  # the close-up is on the closest approach
        assert math.dist((window.x, window.y), (3.5, -0.5)) < 1.0


def test_plot_run_writes_a_png_from_the_report_alone_or_with_its_config(sim_report, tmp_path):
    out = tmp_path / "run.png"
    code, stdout, stderr = cli("plot-run", str(sim_report), "-o", str(out))
    assert code == 0, stderr
    width, height = png_size(out)
    assert width > 800 and height > 600 and out.stat().st_size > 30_000
    code, _, stderr = cli("plot-run", str(sim_report), "-o", str(out), "--config",
                             str(REPO / "config.toml"))
    assert code == 0, stderr


def test_relocation_scans_are_drawn_where_they_ran():
    report = {"missions": [{
        "mission_id": "1-x", "source": "A", "destination": "F", "status": "completed",
        "route": ["A", "D", "E", "F"], "return_route": [],
        "trajectory": {"t": [0, 1, 2, 3], "x": [4.8, 5.0, 4.9, 5.0],
                       "y": [-6.0, -6.0, -6.05, -6.0], "sigma_m": [0.01, 0.02, 0.02, 0.01]},
        "tag_misses": [{"tag": "E", "kind": "node", "t": 1.0}],
        "relocation_scans": [{"missed": "E", "found": "E", "scan_s": 2.0}],
        "relocation_areas": [{"missed": "E", "t": 1.0, "start": [5.0, -6.0],
                              "centre": [5.0, -6.0], "axis_deg": 0, "region_m": [0.1, 0.05],
                              "found": "E", "end_t": 3.0, "end": [5.0, -6.0]}]}]}
    fm = floor(REPO / "config.toml")
    run = load_run(report, 1, fm)
    (scan,) = run.scans
    assert scan.region_m == (0.1, 0.05) and scan.scan_s == 2.0
    _, drawn = render_run(run)
    regions = [a for a in drawn.scans if hasattr(a, "get_xy") and len(a.get_xy()) >= 4]
    (region,) = regions
    xy = region.get_xy()
    assert xy[:, 0].min() == pytest.approx(4.9) and xy[:, 1].max() == pytest.approx(-5.95)
    labels = [a.get_text() for a in drawn.scans if hasattr(a, "get_text")]
    assert labels == ["relocation scan 1: missed E, found E (2.0 s)"]
    window = close_up_window(run)
    assert window is not None and window.title == "close-up: relocation scan 1"


# --------------------------------------------------------------------------- bad inputs


@pytest.mark.parametrize("content,expected", [
    (None, "no such file"),
    ('{"missions": [{"source": "A", "destin', "not valid JSON"),
    ("[1, 2, 3]", 'not a mission report (no "missions" list)'),
    ('{"missions": []}', "holds no mission"),
    ('{"missions": [{"source": "A", "destination": "F"}]}', "carries no map"),
    (b"\xff\xfe\x00junk", "not UTF-8"),
])
def test_plot_run_on_a_report_that_is_not_one_exits_2(tmp_path: Path, content, expected):
    report = tmp_path / "r.json"
    if isinstance(content, bytes):
        report.write_bytes(content)
    elif content is not None:
        report.write_text(content)
    out = tmp_path / "run.png"
    code, _, stderr = cli("plot-run", str(report), "-o", str(out))
    assert code == exit_codes.USAGE
    assert stderr.startswith("error: report ") and expected in stderr
    assert len(stderr.splitlines()) == 1 and not out.exists()


def test_plot_run_names_the_field_that_is_wrong(sim_report: Path, tmp_path: Path):
    doc = json.loads(sim_report.read_text())
    doc["missions"][0]["trajectory"]["x"].pop()
    broken = tmp_path / "r.json"
    broken.write_text(json.dumps(doc))
    code, _, stderr = cli("plot-run", str(broken), "-o", str(tmp_path / "o.png"))
    assert code == exit_codes.USAGE and "missions[0].trajectory: its columns differ" in stderr
    # drawn on a map the mission did not run on
    other = tmp_path / "other.toml"
    other.write_text(ONE_WAY_MAP.format(base=REPO / "config.toml").replace('"B"', '"Q"'))
    code, _, stderr = cli("plot-run", str(sim_report), "-o", str(tmp_path / "o.png"),
                             "--config", str(other))
    assert code == exit_codes.USAGE and "names node 'B'" in stderr and "--config" in stderr
    code, _, stderr = cli("plot-run", str(sim_report), "-o", str(tmp_path / "o.png"),
                             "--mission", "2")
    assert code == exit_codes.USAGE and "holds 1 mission(s)" in stderr


def test_plot_run_to_an_unwritable_output_exits_2(sim_report: Path, tmp_path: Path):
    code, _, stderr = cli("plot-run", str(sim_report), "-o", str(tmp_path / "no" / "o.png"))
    assert code == exit_codes.USAGE and "does not exist" in stderr


def test_bad_inputs_as_a_process_print_one_line_and_no_traceback(tmp_path: Path):
    corrupt = tmp_path / "r.json"
    corrupt.write_text("{")
    for args in (["plot-run", str(tmp_path / "missing.json"), "-o", str(tmp_path / "a.png")],
                 ["plot-run", str(corrupt), "-o", str(tmp_path / "a.png")],
                 ["plot-map", "--config", str(REPO / "config.toml"), "-o", str(tmp_path)]):
        proc = subprocess.run([sys.executable, "-m", "alpha_n_daemon", *args],
                              capture_output=True, text=True, cwd=REPO, timeout=120)
        assert proc.returncode == exit_codes.USAGE, proc.stderr
        assert "Traceback" not in proc.stderr and proc.stderr.startswith("error: ")
        assert len(proc.stderr.splitlines()) == 1
