"""Property-based fuzzing (Hypothesis) of the three parsers that read what the outside world
writes: the config loader, the RFID tag payload decoder and the serial motor board's frame
parser. Each may refuse its input only in its own documented way, never with another
exception.

The example count is kept small for CI; each property held for 20,000 random inputs:

    ALPHA_N_FUZZ_EXAMPLES=20000 .venv/bin/python -m pytest -q tests/test_fuzz.py
"""

from __future__ import annotations

import copy
import os
import re
import string
import subprocess
import tomllib
import types
import typing
from pathlib import Path

import pytest
from hypothesis import HealthCheck, assume, event, given, settings
from hypothesis import strategies as st
from pydantic import BaseModel

from alpha_n_daemon.config import (
    AlphaNConfig,
    ConfigError,
    decode_config_bytes,
    load_config,
    parse_config,
    validate_config,
)
from alpha_n_daemon.drivers.serial_motor_protocol import (
    MAX_PAYLOAD,
    MSG_PING,
    MSG_SET_SPEED,
    MSG_STOP,
    MSG_TELEMETRY,
    SET_SPEED_LEN,
    SYNC,
    TELEMETRY_LEN,
    BadFrame,
    Frame,
    FrameParser,
    encode_frame,
)
from alpha_n_daemon.map_config import MapConfig, check_map
from alpha_n_daemon.planning import FloorMap, RoutePlanner
from alpha_n_daemon.rfid.payload import (
    NotAlphaNTagError,
    TagPayload,
    decode_payload,
    encode_payload,
)

REPO = Path(__file__).resolve().parents[1]
SHIPPED_TEXT = (REPO / "config.toml").read_text()
SHIPPED = tomllib.loads(SHIPPED_TEXT)

EXAMPLES = int(os.environ.get("ALPHA_N_FUZZ_EXAMPLES", "200"))
# no example database (it would be a folder left in the work tree), no deadline (a shared CI
# machine is slow at times: a slow example is not a failure)
FUZZ = settings(max_examples=EXAMPLES, deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much,
                                       HealthCheck.data_too_large])


# ================================================================================ config

def _problems_are_plain(exc: ConfigError) -> None:
    assert exc.problems
    for problem in exc.problems:
        text = str(problem)
        assert problem.where and problem.what
        assert "Traceback" not in text
        assert len(text) < 1000, text
        assert not re.search(r"\d{40}", text), text  # numbers in :g form, not in full


def _usable(cfg: AlphaNConfig) -> None:
    """What a valid config promises: its map builds, and every mission leg has a route."""
    floor_map = FloorMap.from_config(cfg.map)
    planner = RoutePlanner(floor_map)
    for mission in cfg.missions:
        planner.shortest_route(mission.source, mission.destination)
        if mission.return_to_source:
            planner.shortest_route(mission.destination, mission.source)


def _validates_or_refuses(raw: object) -> None:
    try:
        cfg = validate_config(raw, "fuzz.toml")  # type: ignore[arg-type]
    except ConfigError as exc:
        event("refused")
        _problems_are_plain(exc)
    else:
        event("valid")
        _usable(cfg)


def _parses_or_refuses(text: str) -> None:
    try:
        cfg = parse_config(text, "fuzz.toml")
    except ConfigError as exc:
        event("refused")
        _problems_are_plain(exc)
    else:
        event("valid")
        _usable(cfg)


def _field_paths(model: type[BaseModel], path: tuple) -> list[tuple]:
    """Every key of the config (lists of tables at index 0), and its tables."""
    out = []
    for name, field in model.model_fields.items():
        key = field.alias or name
        out.append((*path, key))
        for item in (field.annotation, *typing.get_args(field.annotation)):
            index: tuple = ()
            if typing.get_origin(item) is list:
                item, index = typing.get_args(item)[0], (0,)
            if isinstance(item, type) and issubclass(item, BaseModel):
                out += _field_paths(item, (*path, key, *index))
                break
    return out


KNOWN_KEYS = _field_paths(AlphaNConfig, ())
KEY_NAMES = sorted({p[-1] for p in KNOWN_KEYS if isinstance(p[-1], str)})

toml_scalars = st.one_of(
    st.booleans(),
    st.integers(-3, 70),
    st.integers(min_value=-(2**80), max_value=2**80),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, 1e308, -1e308, 1e-308, 5e-324, 0.001, 0.05, 0.5, 2.5, 120.0]),
    st.text(max_size=12),
    st.sampled_from(["sim", "robot", "gpio", "serial", "mfrc522", "virtual", "real", "model",
                     "ground_truth", "builtin", "A", "B", "F", "N", "", "FFFFFFFFFFFF",
                     "00-01-11", "/dev/ttyACM0", "none"]),
    st.dates(), st.datetimes(), st.times(),
)
toml_values = st.recursive(
    toml_scalars,
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(
        st.sampled_from(KEY_NAMES) | st.text(max_size=6), inner, max_size=4),
    max_leaves=8)


def _set(raw: dict, path: tuple, value: object) -> None:
    node: object = raw
    for part in path[:-1]:
        if isinstance(part, int):
            if not isinstance(node, list):
                return
            while len(node) <= part:
                node.append({})
            node = node[part]
        else:
            if not isinstance(node, dict):
                return
            child = node.get(part)
            if not isinstance(child, (dict, list)):
                child = node[part] = {} if not isinstance(path[path.index(part) + 1], int) \
                    else [{}]
            node = child
    if isinstance(node, dict):
        node[path[-1]] = value


@FUZZ
@given(st.lists(st.tuples(st.sampled_from(KNOWN_KEYS), toml_values), min_size=1, max_size=5))
def test_random_values_for_known_keys(changes):
    raw = copy.deepcopy(SHIPPED)
    for path, value in changes:
        _set(raw, path, value)
    _validates_or_refuses(raw)


@FUZZ
@given(st.sampled_from(KNOWN_KEYS), st.sampled_from([
    10**18, -10**18, 2**64, -1, 0, 1e308, -1e308, float("inf"), float("-inf"), float("nan"),
    1e-300, True, "7", [1], {"a": 1}]))
def test_edge_values_for_every_key(path, value):
    raw = copy.deepcopy(SHIPPED)
    _set(raw, path, value)
    _validates_or_refuses(raw)


def _field_at(path: tuple):
    model, field = AlphaNConfig, None
    for part in path:
        if isinstance(part, int):
            continue
        field = next(f for n, f in model.model_fields.items() if (f.alias or n) == part)
        model = next((t for t in (field.annotation, *typing.get_args(field.annotation),
                                  *(a for x in typing.get_args(field.annotation)
                                    for a in typing.get_args(x)))
                      if isinstance(t, type) and issubclass(t, BaseModel)), None)
    return field


def _bounds(path: tuple) -> tuple[type, float, float] | None:
    """(int or float, low, high) of a number with both bounds in its field."""
    field = _field_at(path)
    kinds = [t for t in (field.annotation, *typing.get_args(field.annotation))
             if t in (int, float)]
    lo = next((getattr(m, k) for m in field.metadata for k in ("ge", "gt")
               if getattr(m, k, None) is not None), None)
    hi = next((getattr(m, k) for m in field.metadata for k in ("le", "lt")
               if getattr(m, k, None) is not None), None)
    if not kinds or lo is None or hi is None:
        return None
    return kinds[0], lo, hi


BOUNDED = [(p, b) for p in KNOWN_KEYS if (b := _bounds(p)) is not None]


@st.composite
def near_bounds(draw) -> tuple[tuple, object]:
    path, (kind, lo, hi) = draw(st.sampled_from(BOUNDED))
    if kind is int:
        value = draw(st.sampled_from([lo, hi, lo - 1, hi + 1, (lo + hi) // 2])
                     | st.integers(lo, hi))
    else:
        value = draw(st.sampled_from([lo, hi, lo - 1e-9, hi * (1 + 1e-9) + 1e-12,
                                      (lo + hi) / 2]) | st.floats(lo, hi))
    return path, value


@FUZZ
@given(st.lists(near_bounds(), min_size=1, max_size=3))
def test_numbers_in_and_just_out_of_their_range(changes):
    """Values at, inside and just past each number's range, several at once: the cross-field
    checks meet values they rarely see (a config that validates must still plan)."""
    raw = copy.deepcopy(SHIPPED)
    for path, value in changes:
        _set(raw, path, value)
    _validates_or_refuses(raw)


node_ids = st.sampled_from(["A", "B", "C", "D", "E", "c0-1", "c1-1", "T1"])
spacings = st.sampled_from([0.0, 0.7, 2.0, 2.5])


@st.composite
def map_entries(draw) -> dict:
    """A small floor: sometimes well formed (distinct nodes, straight corridors), often not
    (duplicates, bends, corridors over nodes, tags off the corridors, clashing tag ids)."""
    tidy = draw(st.booleans())
    cells = st.tuples(st.integers(0, 6), st.integers(0, 6))
    if tidy:  # on a coarse lattice (nodes line up), the first two in one row
        places = draw(st.lists(st.tuples(st.integers(0, 3), st.integers(0, 3)).map(
            lambda rc: (2 * rc[0], 2 * rc[1])), min_size=1, max_size=6, unique=True))
        r0, c0 = places[0]
        second = (r0, c0 + draw(st.sampled_from([-1, 1, 3])))
        if second[1] >= 0 and second not in places:
            places.insert(1, second)
        if len(places) < 2:
            places.append((r0 + 1, c0))
        nodes = [{"id": f"N{k}", "row": r, "col": c} for k, (r, c) in enumerate(places)]
    else:
        nodes = [{"id": i, "row": r, "col": c} for i, (r, c) in
                 draw(st.lists(st.tuples(node_ids, cells), min_size=2, max_size=7))]
    ids = [n["id"] for n in nodes]
    at = {(n["row"], n["col"]) for n in nodes}

    def inner(a: dict, b: dict) -> list[tuple[int, int]]:
        if a["row"] == b["row"]:
            lo, hi = sorted((a["col"], b["col"]))
            return [(a["row"], c) for c in range(lo + 1, hi)]
        lo, hi = sorted((a["row"], b["row"]))
        return [(r, a["col"]) for r in range(lo + 1, hi)]

    # corridors a tidy floor may have: straight, over no node
    straight = {(a["id"], b["id"]): inner(a, b) for a in nodes for b in nodes
                if a is not b and (a["row"] == b["row"]) != (a["col"] == b["col"])
                and not at & set(inner(a, b))}
    if tidy and straight:
        chosen = draw(st.lists(st.sampled_from(sorted(straight)), min_size=1, max_size=8,
                               unique_by=frozenset))
    else:
        chosen = draw(st.lists(st.tuples(st.sampled_from(ids) | node_ids,
                                         st.sampled_from(ids) | node_ids),
                               min_size=1, max_size=8))
    edges = []
    for a, b in chosen:
        edge = {"from": a, "to": b}
        edge.update(draw(st.fixed_dictionaries({}, optional={
            "bidirectional": st.booleans(), "tag_spacing_m": spacings,
            "weight_m": st.sampled_from([1.0, 9.0])})))
        edges.append(edge)
    on_corridors = sorted({cell for pair in chosen for cell in straight.get(pair, ())})
    tag_cells = st.sampled_from(on_corridors) if tidy and on_corridors else st.tuples(
        st.integers(0, 6), st.integers(0, 6))
    if tidy:
        tags = [{"id": f"T{k}", "row": r, "col": c} for k, (r, c) in
                enumerate(draw(st.lists(tag_cells, max_size=3, unique=True)))]
    else:
        tags = [{"id": i, "row": r, "col": c} for i, (r, c) in draw(st.lists(st.tuples(
            st.sampled_from(["T1", "T2", "c0-1", "c2-1"]) | st.sampled_from(ids), tag_cells),
            max_size=3))]
    table = {"cell_size_m": draw(st.sampled_from([0.3, 1.0, 2.5])), "nodes": nodes,
             "edges": edges, "tags": tags}
    if draw(st.booleans()):
        table["tag_spacing_m"] = draw(st.sampled_from([0.7, 2.0, 2.5]))
    return table


@FUZZ
@given(st.data())
def test_random_maps(data):
    """Random small floors: check_map and the floor map agree (a map that validates builds,
    with its corridor tags where check_map said), and every mission leg that validates has
    its route."""
    map_table = data.draw(map_entries())
    ids = [n["id"] for n in map_table["nodes"]]
    some_node = st.sampled_from(ids) | node_ids if data.draw(st.booleans()) else \
        st.sampled_from(ids)
    missions = data.draw(st.lists(st.tuples(some_node, some_node, st.booleans()), max_size=2))
    raw = {"map": map_table,
           "missions": [{"source": a, "destination": b, "return_to_source": back}
                        for a, b, back in missions],
           "simulation": {"missing_tags": data.draw(st.lists(some_node, max_size=2))}}
    _validates_or_refuses(raw)


def _baseline_check_map():
    """check_map before it was made near-linear (from git), for a differential test."""
    rev = "de3b395d1de3f9e7d3f615f45d4829a49147086e"
    try:
        source = subprocess.run(["git", "show", f"{rev}:alpha_n_daemon/map_config.py"],
                                cwd=REPO, capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return None
    module = types.ModuleType("_baseline_map_config")
    exec(compile(source, "baseline_map_config.py", "exec"), module.__dict__)
    return module.check_map


BASELINE_CHECK_MAP = _baseline_check_map()


@FUZZ
@given(map_entries())
def test_check_map_finds_what_it_found_before(map_table):
    """The same problems as the quadratic check_map it replaced; only the node a corridor
    passes over may be another one on the corridor (now: the one nearest its `from`)."""
    if BASELINE_CHECK_MAP is None:
        pytest.skip("the baseline revision is not in this clone")
    try:
        cfg = MapConfig.model_validate(map_table)
    except Exception:  # noqa: BLE001 - shapes are validate_config's business, tested above
        assume(False)
        return
    over = re.compile(r"passes over node '[^']*'")
    new = [(w, over.sub("passes over node ?", m)) for w, m in check_map(cfg)]
    old = [(w, over.sub("passes over node ?", m)) for w, m in BASELINE_CHECK_MAP(cfg)]
    assert new == old


toml_headers = st.sampled_from(
    ["[map]", "[[map.nodes]]", "[[map.edges]]", "[[map.tags]]", "[runtime]", "[robot]",
     "[simulation]", "[[simulation.obstacles]]", "[motors]", "[motors.left]",
     "[motors.speed_loop]", "[motors.serial]", "[rfid]", "[camera]", "[detector]",
     "[avoidance]", "[avoidance.recovery]", "[localization]", "[[missions]]", "[imu]",
     "[nope]"])
toml_literals = st.sampled_from(
    ["1", "0", "-1", "1.5", "inf", "-inf", "nan", "1e308", "1e-400", "0x7fffffffffffffffff",
     "true", "false", '"A"', '"F"', '"sim"', '"robot"', '""', "[1, 2.5]", '["wait", "wait"]',
     "{ a = 1 }", "1979-05-27", "07:32:00", "1979-05-27T07:32:00Z", "[[1]]", "'''x'''",
     "=", "[", '"\\u0000"', '"\\uD800"', "1_000", "+0.0"])
toml_lines = st.one_of(
    toml_headers,
    st.builds(lambda k, v: f"{k} = {v}", st.sampled_from(KEY_NAMES), toml_literals),
    st.builds(lambda k, v: f"{k} = {v}", st.sampled_from(KEY_NAMES),
              toml_scalars.map(repr)),
    st.text(alphabet=string.printable, max_size=30),
)


@FUZZ
@given(st.lists(toml_lines, max_size=12).map("\n".join))
def test_toml_ish_text_after_the_shipped_config(extra):
    _parses_or_refuses(SHIPPED_TEXT + "\n" + extra + "\n")


@FUZZ
@given(st.lists(toml_lines, max_size=20).map("\n".join))
def test_toml_ish_text_alone(text):
    _parses_or_refuses(text)


@FUZZ
@given(st.text(max_size=300))
def test_random_text(text):
    _parses_or_refuses(text)


@FUZZ
@given(st.binary(max_size=300))
def test_random_bytes(data):
    try:
        text = decode_config_bytes(data, "fuzz.toml")
    except ConfigError as exc:
        _problems_are_plain(exc)
        return
    _parses_or_refuses(text)


@settings(FUZZ, max_examples=min(EXAMPLES, 50))
@given(st.binary(max_size=200) | st.text(max_size=200).map(str.encode))
def test_random_files(tmp_path_factory, data):
    path = tmp_path_factory.mktemp("fuzz") / "c.toml"
    path.write_bytes(data)
    try:
        load_config(path)
    except ConfigError as exc:
        _problems_are_plain(exc)


# ======================================================================= RFID tag payload

@FUZZ
@given(st.binary(min_size=16, max_size=16))
def test_random_blocks_decode_or_are_not_alpha_n_tags(block):
    try:
        payload = decode_payload(block)
    except NotAlphaNTagError:
        event("refused")
        return
    event("decoded")
    assert isinstance(payload, TagPayload)


@FUZZ
@given(st.binary(max_size=40))
def test_blocks_of_any_size(block):
    try:
        assert isinstance(decode_payload(block), TagPayload)
    except NotAlphaNTagError:
        pass


ids = st.text(alphabet=string.ascii_letters + string.digits + "_-", min_size=1, max_size=8)


@FUZZ
@given(ids, st.lists(st.tuples(st.integers(0, 15), st.integers(0, 255)), min_size=1,
                     max_size=3))
def test_damaged_real_payloads(node_id, damage):
    """A real tag's block with a few bytes changed: decoded (the change kept it valid) or
    refused, nothing else; the undamaged block decodes."""
    block = bytearray(encode_payload(node_id))
    assert isinstance(decode_payload(bytes(block)), TagPayload)
    for offset, value in damage:
        block[offset] = value
    try:
        assert isinstance(decode_payload(bytes(block)), TagPayload)
        event("decoded")
    except NotAlphaNTagError:
        event("refused")


# ================================================================== serial frame parser

def _feed_in_chunks(data: bytes, cuts: list[int]) -> tuple[FrameParser, list]:
    parser = FrameParser()
    out: list = []
    start = 0
    for cut in sorted(c % (len(data) + 1) for c in cuts):
        out += parser.feed(data[start:cut])
        start = cut
    out += parser.feed(data[start:])
    return parser, out


@FUZZ
@given(st.binary(max_size=600), st.lists(st.integers(0, 600), max_size=8))
def test_random_bytes_in_random_chunks(data, cuts):
    parser, out = _feed_in_chunks(data, cuts)
    assert all(isinstance(item, (Frame, BadFrame)) for item in out)
    assert parser.frames == sum(isinstance(item, Frame) for item in out)
    assert parser.bad_frames == sum(isinstance(item, BadFrame) for item in out)
    assert all(len(f.payload) <= MAX_PAYLOAD for f in out if isinstance(f, Frame))
    # how the bytes were split into reads changes nothing
    _, whole = _feed_in_chunks(data, [])
    assert out == whole


#: the message types whose payload has a fixed size (a frame of another size is refused)
SIZED = {MSG_SET_SPEED: SET_SPEED_LEN, MSG_STOP: 0, MSG_PING: 0, MSG_TELEMETRY: TELEMETRY_LEN}
frames = st.one_of(
    st.builds(encode_frame, st.integers(0, 255).filter(lambda t: t not in SIZED),
              st.binary(max_size=MAX_PAYLOAD)),
    st.sampled_from(sorted(SIZED)).flatmap(
        lambda t: st.builds(encode_frame, st.just(t), st.binary(min_size=SIZED[t],
                                                                max_size=SIZED[t]))))
noise = st.binary(max_size=120).filter(lambda b: SYNC not in b)


@FUZZ
@given(st.lists(st.tuples(noise, frames), min_size=1, max_size=5),
       st.lists(st.integers(0, 2000), max_size=6))
def test_frames_among_noise_are_all_found(parts, cuts):
    """Valid frames with sync-free noise between them: every frame comes out intact, in
    order (noise ahead of a frame may be taken for the start of one: the parser must drop it
    and find the real one)."""
    data = b"".join(n + f for n, f in parts) + bytes(MAX_PAYLOAD + 8)  # flush a false start
    _, out = _feed_in_chunks(data, cuts)
    found = [item for item in out if isinstance(item, Frame)]
    expected = [Frame(f[2], f[4:-2]) for _, f in parts]
    assert found == expected
