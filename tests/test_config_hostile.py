"""A corpus of bad inputs for the config loader and the commands that read a config.

Each one must end in exit 2 with its problem named (`section.key`, or `file` / `toml` /
`extends` with the path in the header), never a traceback, and leave nothing behind. Driven
through `alpha_n_daemon.cli.main([...])` in this process, and a few through a subprocess.
"""

from __future__ import annotations

import copy
import math
import os
import re
import subprocess
import sys
import tomllib
import types
import typing
from pathlib import Path

import pytest
from pydantic import BaseModel

from alpha_n_daemon.cli import main
from alpha_n_daemon.config import (
    MAX_CONFIG_BYTES,
    AlphaNConfig,
    ConfigError,
    load_config,
    parse_config,
    validate_config,
)

REPO = Path(__file__).resolve().parents[1]
SHIPPED = (REPO / "config.toml").read_text()


def run_cli(args: list[str]) -> int:
    """main()'s exit code, whether it returns it or leaves with SystemExit."""
    try:
        return main(args)
    except SystemExit as exc:
        return exc.code if isinstance(exc.code, int) else 1


def listing(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


def check_fails(tmp_path: Path, capsys, args: list[str], *named: str, code: int = 2) -> str:
    """Run the command; assert its exit code, that stderr names each of `named`, that no
    traceback is printed and that the folder is as it was. Returns stderr."""
    before = listing(tmp_path)
    assert run_cli(args) == code
    captured = capsys.readouterr()
    err = captured.err
    for text in named:
        assert text in err, (text, err)
    assert "Traceback" not in err + captured.out
    assert listing(tmp_path) == before, "something was left behind"
    return err


def over_shipped(tmp_path: Path, extra: str, name: str = "c.toml") -> Path:
    """A config that extends the shipped one with `extra`."""
    base = tmp_path / "base.toml"
    if not base.exists():
        base.write_text(SHIPPED)
    path = tmp_path / name
    path.write_text('extends = "base.toml"\n' + extra)
    return path


# ---------------------------------------------------------------------------- loose types

@pytest.mark.parametrize(("extra", "where"), [
    ('[runtime]\navoid_obstacles = "yes"\n', "runtime.avoid_obstacles: must be true or false"),
    ("[runtime]\navoid_obstacles = 1\n", "runtime.avoid_obstacles: must be true or false"),
    ('[[map.edges]]\nfrom = "A"\nto = "B"\nbidirectional = "yes"\n',
     "map.edges[0].bidirectional: must be true or false (got 'yes')"),
    ('[[map.edges]]\nfrom = "A"\nto = "B"\nbidirectional = 1\n',
     "map.edges[0].bidirectional: must be true or false (got 1)"),
    ('[simulation]\nseed = "7"\n', "simulation.seed: must be a whole number"),
    ('[[missions]]\nsource = "A"\ndestination = "F"\nwait_s = "120"\n',
     "missions[0].wait_s: must be a number"),
    ("[motors]\npwm_hz = 1000.0\n", "motors.pwm_hz: must be a whole number >= 1 and <= 20000 "
                                     "(got 1000.0)"),
    ("[motors]\nmax_rpm = true\n", "motors.max_rpm: must be a number"),
    ("[rfid]\nkey_a = 123456789012\n", "rfid.key_a: must be a string"),
    ("[detector]\nclasses = 'box'\n", "detector.classes: must be an array"),
    ("robot = 5\n", "robot: must be a table"),
    ("[camera]\nsource = 1.5\n", "camera.source: must be a device index"),
    ("[simulation]\ntime = 1979-05-27\n", "simulation.time: must be 'virtual' or 'real'"),
])
def test_a_wrong_type_is_named_not_guessed(tmp_path, capsys, extra, where):
    check_fails(tmp_path, capsys, ["check-config", str(over_shipped(tmp_path, extra))], where)


def test_an_integer_is_still_a_number_where_a_float_is_expected(tmp_path, capsys):
    path = over_shipped(tmp_path, '[[missions]]\nsource = "A"\ndestination = "F"\nwait_s = 120\n'
                                  "[robot]\ncruise_speed_mps = 0.25\nradius_m = 0.15\n")
    assert run_cli(["check-config", str(path)]) == 0
    cfg = load_config(path)
    assert cfg.missions[0].wait_s == 120.0 and isinstance(cfg.missions[0].wait_s, float)
    assert isinstance(cfg.detector.classes, tuple)  # a TOML array kept as the tuple it is


# ---------------------------------------------------------------------- non-finite, absurd

@pytest.mark.parametrize(("extra", "where"), [
    ("[robot]\ncruise_speed_mps = inf\n", "robot.cruise_speed_mps: must be a finite number"),
    ("[robot]\ncruise_speed_mps = nan\n", "robot.cruise_speed_mps: must be a finite number"),
    ("[robot]\ncruise_speed_mps = 1e308\n", "robot.cruise_speed_mps: must be >= 0.01 and <= 5"),
    ("[simulation]\nseed = -1\n", "simulation.seed: must be >= 0"),
    ("[motors.speed_loop]\ncommand_timeout_s = inf\n", "motors.speed_loop.command_timeout_s"),
    ("[motors.speed_loop]\nstall_timeout_s = inf\n", "motors.speed_loop.stall_timeout_s"),
    ("[motors.speed_loop]\nstall_timeout_s = 1e6\n", "motors.speed_loop.stall_timeout_s: "
                                                     "must be > 0 and <= 10 (got 1000000.0)"),
    ("[motors.left]\ncounts_per_rev = inf\n", "motors.left.counts_per_rev"),
    ("[map]\ncell_size_m = inf\n", "map.cell_size_m: must be a finite number >= 0.05 and <= 100"),
    ("[map]\ncell_size_m = 1e-300\n", "map.cell_size_m: must be >= 0.05"),
    ("[simulation]\nencoder_noise_counts = inf\n", "simulation.encoder_noise_counts"),
    ("[[simulation.obstacles]]\nrow = nan\ncol = 1\n", "simulation.obstacles[0].row"),
    ("[[simulation.obstacles]]\nrow = 1\ncol = 1e308\n", "simulation.obstacles[0].col"),
    ("[map]\ntag_spacing_m = 1e-300\n", "map.tag_spacing_m: must be >= 0.2"),
    ("[runtime]\ncontrol_period_s = 1e-300\n", "runtime.control_period_s: must be >= 0.001"),
    ("[simulation]\nseed = 0xffffffffffffffffffffffffffffffffffffffffffffffffffffffff\n",
     "simulation.seed: must be >= 0 and <= 4294967295 (got an integer of about 68 digits)"),
    ("[detector]\nanchor_scales = [80.0, inf]\n", "detector.anchor_scales"),
])
def test_non_finite_and_absurd_numbers_are_refused_with_their_range(tmp_path, capsys, extra,
                                                                     where):
    err = check_fails(tmp_path, capsys, ["check-config", str(over_shipped(tmp_path, extra))],
                      where)
    assert not re.search(r"\d{30}", err), "a number printed in full"


def _numeric_fields(model: type[BaseModel], path: tuple) -> list[tuple[tuple, type]]:
    """(path, int or float) of every number in the config, lists of tables at index 0."""
    out = []
    for name, field in model.model_fields.items():
        key = field.alias or name
        ann = field.annotation
        args = typing.get_args(ann)
        if typing.get_origin(ann) in (typing.Union, types.UnionType):
            kinds = [a for a in args if a in (int, float)]
        else:
            kinds = [ann] if ann in (int, float) else []
        if not kinds and typing.get_origin(typing.get_args(ann)[0] if args else None) is \
                typing.Annotated:
            kinds = [typing.get_args(args[0])[0]]  # Optional[Annotated[int, ...]]
        if kinds:
            out.append(((*path, key), kinds[0]))
        inner = [ann, *args]
        for item in inner:
            if typing.get_origin(item) is list:
                item, index = typing.get_args(item)[0], (0,)
            else:
                index = ()
            if isinstance(item, type) and issubclass(item, BaseModel):
                out += _numeric_fields(item, (*path, key, *index))
                break
    return out


NUMERIC_FIELDS = _numeric_fields(AlphaNConfig, ())


def _rich_raw() -> dict:
    """The shipped config with one of every list entry that has numbers."""
    raw = tomllib.loads(SHIPPED)
    raw["simulation"]["obstacles"] = [{"row": 0.0, "col": 2.0}]
    raw["map"]["tags"] = [{"id": "T1", "row": 0, "col": 2}]
    return raw


def _set(raw: dict, path: tuple, value: object) -> None:
    node: object = raw
    for part in path[:-1]:
        if isinstance(part, int):
            node = node[part]  # type: ignore[index]
        else:
            node = node.setdefault(part, {})  # type: ignore[union-attr]
    node[path[-1]] = value  # type: ignore[index]


def _where(path: tuple) -> str:
    text = ""
    for part in path:
        text += f"[{part}]" if isinstance(part, int) else (f".{part}" if text else part)
    return text


def test_every_number_in_the_config_was_found():
    found = {_where(p) for p, _ in NUMERIC_FIELDS}
    assert len(found) > 200
    for where in ("map.cell_size_m", "map.nodes[0].row", "map.edges[0].weight_m",
                  "simulation.obstacles[0].row", "missions[0].wait_s", "simulation.seed",
                  "motors.left.counts_per_rev", "motors.left.encoder_b_pin",
                  "motors.speed_loop.command_timeout_s", "avoidance.recovery.wait_max_retries",
                  "detector.max_input_size", "camera.height_m", "localization.gate_chi2"):
        assert where in found, where


@pytest.mark.parametrize("path,kind", NUMERIC_FIELDS, ids=[_where(p) for p, _ in NUMERIC_FIELDS])
def test_every_number_has_a_finite_range(path, kind):
    """Too big, too small, infinite, NaN: each refused, at the key itself, for every number
    the config has (a new key without a range fails here)."""
    probes: list[object] = [10**18, -10**18]
    if kind is float:
        probes += [math.inf, -math.inf, math.nan, 1e308]
    base = _rich_raw()
    for value in probes:
        raw = copy.deepcopy(base)
        _set(raw, path, value)
        with pytest.raises(ConfigError) as info:
            validate_config(raw, "t.toml")
        wheres = [p.where for p in info.value.problems]
        assert _where(path) in wheres, (value, [str(p) for p in info.value.problems])
        assert all(len(str(p)) < 400 for p in info.value.problems)


# ----------------------------------------------------------------------------- the file

def test_not_utf8_names_the_byte_offset(tmp_path, capsys):
    bad = tmp_path / "latin1.toml"
    bad.write_bytes(SHIPPED.encode() + "\n# café\n".encode("latin-1"))
    offset = len(SHIPPED.encode()) + len("\n# caf")
    err = check_fails(tmp_path, capsys, ["check-config", str(bad)],
                      f"file: not UTF-8 text: byte 0xE9 at offset {offset}")
    assert "line" in err and str(bad) in err


def test_random_bytes(tmp_path, capsys):
    bad = tmp_path / "noise.toml"
    bad.write_bytes(bytes(range(128, 256)) * 4)
    check_fails(tmp_path, capsys, ["check-config", str(bad)], "file: not UTF-8 text: byte 0x80 "
                                                              "at offset 0")


def test_a_utf8_byte_order_mark_is_accepted(tmp_path, capsys):
    path = tmp_path / "bom.toml"
    path.write_bytes(b"\xef\xbb\xbf" + SHIPPED.encode())
    assert run_cli(["check-config", str(path)]) == 0
    assert "OK" in capsys.readouterr().out
    assert parse_config("\ufeff" + SHIPPED).map.cell_size_m == 1.0


def test_utf16_is_named(tmp_path, capsys):
    path = tmp_path / "utf16.toml"
    path.write_bytes(SHIPPED.encode("utf-16"))
    check_fails(tmp_path, capsys, ["check-config", str(path)], "file: UTF-16 text")


@pytest.mark.parametrize("device", ["/dev/zero", "/dev/null", "/dev/urandom"])
def test_a_device_is_not_a_config(tmp_path, capsys, device):
    if not os.path.exists(device):
        pytest.skip(f"no {device}")
    check_fails(tmp_path, capsys, ["check-config", device],
                "file: not a regular file (a character device)")


def test_a_fifo_does_not_block(tmp_path, capsys):
    fifo = tmp_path / "fifo.toml"
    os.mkfifo(fifo)
    check_fails(tmp_path, capsys, ["check-config", str(fifo)], "file: not a regular file (a FIFO)")


def test_a_directory_is_not_a_config(tmp_path, capsys):
    check_fails(tmp_path, capsys, ["check-config", str(tmp_path)],
                "file: not a regular file (a directory)")


def test_a_file_too_large_is_refused_unread(tmp_path, capsys):
    big = tmp_path / "big.toml"
    with big.open("wb") as f:
        f.truncate(MAX_CONFIG_BYTES + 1)  # sparse: nothing is written
    check_fails(tmp_path, capsys, ["check-config", str(big)], "larger than a config may be")


def test_toml_that_python_cannot_read(tmp_path, capsys):
    deep = tmp_path / "deep.toml"
    deep.write_text("a = " + "[" * 5000 + "]" * 5000 + "\n")
    check_fails(tmp_path, capsys, ["check-config", str(deep)], "toml: ", "nested too deeply")
    digits = tmp_path / "digits.toml"
    digits.write_text("[simulation]\nseed = 1" + "0" * 5000 + "\n")
    check_fails(tmp_path, capsys, ["check-config", str(digits)], "toml: unreadable value")


def test_missing_file(tmp_path, capsys):
    check_fails(tmp_path, capsys, ["check-config", str(tmp_path / "nope.toml")],
                "file: No such file")


# ------------------------------------------------------------------------------- extends

def test_an_extends_loop_is_named(tmp_path, capsys):
    (tmp_path / "a.toml").write_text('extends = "b.toml"\n')
    (tmp_path / "b.toml").write_text('extends = "a.toml"\n')
    err = check_fails(tmp_path, capsys, ["check-config", str(tmp_path / "a.toml")],
                      "extends: a loop: ")
    assert re.search(r"a\.toml -> .*b\.toml -> .*a\.toml", err), err


def test_a_file_that_extends_itself(tmp_path, capsys):
    (tmp_path / "self.toml").write_text('extends = "self.toml"\n')
    check_fails(tmp_path, capsys, ["check-config", str(tmp_path / "self.toml")],
                "extends itself")


@pytest.mark.parametrize("value", ['""', '"  "', "5", "[]", '"."'])
def test_extends_must_name_a_file(tmp_path, capsys, value):
    (tmp_path / "e.toml").write_text(f"extends = {value}\n")
    err = check_fails(tmp_path, capsys, ["check-config", str(tmp_path / "e.toml")])
    assert "extends: must name one other TOML file" in err or (
        value == '"."' and "file: not a regular file (a directory)" in err), err


def test_extends_at_most_four_deep(tmp_path, capsys):
    (tmp_path / "c0.toml").write_text(SHIPPED)
    for k in range(1, 6):
        (tmp_path / f"c{k}.toml").write_text(f'extends = "c{k - 1}.toml"\n')
    assert run_cli(["check-config", str(tmp_path / "c4.toml")]) == 0
    capsys.readouterr()
    check_fails(tmp_path, capsys, ["check-config", str(tmp_path / "c5.toml")],
                "extends: more than 4 levels of extends")


# ------------------------------------------------------- what run refuses, check-config too

UNREACHABLE = """
[map]
cell_size_m = 1.0
[[map.nodes]]
id = "A"
row = 0
col = 0
[[map.nodes]]
id = "B"
row = 0
col = 3
[[map.nodes]]
id = "C"
row = 4
col = 4
[[map.nodes]]
id = "D"
row = 4
col = 8
[[map.edges]]
from = "A"
to = "B"
bidirectional = false
[[map.edges]]
from = "C"
to = "D"
"""


@pytest.mark.parametrize(("mission", "where"), [
    ('source = "A"\ndestination = "C"\n', "missions[0].destination: no route from 'A' to 'C'"),
    ('source = "A"\ndestination = "B"\n',
     "missions[0].return_to_source: no route back from 'B' to 'A'"),
])
def test_an_unreachable_destination_is_a_config_error(tmp_path, capsys, mission, where):
    path = tmp_path / "u.toml"
    path.write_text(UNREACHABLE + "[[missions]]\n" + mission)
    check_fails(tmp_path, capsys, ["check-config", str(path)], where)
    check_fails(tmp_path, capsys, ["run", "--config", str(path)], where)  # not a traceback


def test_one_way_there_without_return_is_fine(tmp_path, capsys):
    path = tmp_path / "u.toml"
    path.write_text(UNREACHABLE + '[[missions]]\nsource = "A"\ndestination = "B"\n'
                                  "return_to_source = false\n")
    assert run_cli(["check-config", str(path)]) == 0


def test_a_mission_to_itself_and_plan_to_itself_say_the_same(tmp_path, capsys):
    path = over_shipped(tmp_path, '[[missions]]\nsource = "A"\ndestination = "A"\n')
    err = check_fails(tmp_path, capsys, ["check-config", str(path)], "missions[0].destination: ")
    message = err.split("missions[0].destination: ")[1].strip()
    assert "source and destination are both 'A'" in message
    err = check_fails(tmp_path, capsys, ["plan", "--config", str(REPO / "config.toml"),
                                         "--from", "A", "--to", "A"])
    assert err.strip() == f"error: {message}"


def test_robot_backend_with_simulated_drivers(tmp_path, capsys):
    path = over_shipped(tmp_path, '[runtime]\nbackend = "robot"\n')
    check_fails(tmp_path, capsys, ["check-config", str(path)],
                'motors.driver: must name a hardware driver ("gpio" or "serial")',
                'rfid.driver: must be "mfrc522"')


def test_robot_backend_without_weights(tmp_path, capsys):
    path = over_shipped(tmp_path, '[runtime]\nbackend = "robot"\n[motors]\ndriver = "gpio"\n'
                                  '[rfid]\ndriver = "mfrc522"\n[detector]\nweights = false\n')
    # TOML has no null: `weights = false` is a wrong type, not "no weights"
    check_fails(tmp_path, capsys, ["check-config", str(path)], "detector.weights: must be a string")


def _weights(tmp_path: Path, name: str, data: bytes | None) -> Path:
    path = tmp_path / "w" / name
    path.parent.mkdir(exist_ok=True)
    if data is not None:
        path.write_bytes(data)
    return path


def _shipped_weights() -> bytes:
    from alpha_n_daemon.commands.check_config import _weights_path

    return _weights_path("builtin").read_bytes()


def _corrupted(data: bytes) -> bytes:
    damaged = bytearray(data)
    damaged[len(data) // 2: len(data) // 2 + 64] = bytes(64)
    return bytes(damaged)


@pytest.mark.parametrize(("name", "make", "why"), [
    ("missing.pt", lambda: None, "No such file or directory"),
    ("text.pt", lambda: b"not a checkpoint\n", "not a torch.save checkpoint"),
    ("truncated.pt", lambda: _shipped_weights()[:50_000], "not a torch.save checkpoint"),
    ("damaged.pt", lambda: _corrupted(_shipped_weights()), "fails its CRC check"),
])
def test_bad_detector_weights(tmp_path, capsys, name, make, why):
    weights = _weights(tmp_path, name, make())
    path = over_shipped(tmp_path, f'[detector]\nweights = "{weights}"\n')
    check_fails(tmp_path, capsys, ["check-config", str(path)], f"detector.weights: {weights}: ",
                why)


def test_weights_that_are_a_directory_or_do_not_fit(tmp_path, capsys):
    path = over_shipped(tmp_path, f'[detector]\nweights = "{tmp_path}"\n')
    check_fails(tmp_path, capsys, ["check-config", str(path)], "detector.weights: ",
                "not a regular file")
    path = over_shipped(tmp_path, "[detector]\nwidth_multiplier = 0.5\n", "fit.toml")
    check_fails(tmp_path, capsys, ["check-config", str(path)], "detector.weights: ",
                "does not fit the config (width_multiplier: config 0.5 vs checkpoint 0.25)")


def test_weights_check_agrees_with_the_detector_module(tmp_path):
    from alpha_n_daemon.commands import check_config
    from alpha_n_daemon.detection import model

    assert check_config.CHECKPOINT_FORMAT == model.CHECKPOINT_FORMAT
    assert check_config.BUILTIN_WEIGHTS == model.BUILTIN_WEIGHTS
    assert check_config._weights_path("builtin") == model.builtin_weights_path()
    # a checkpoint of another format that torch.save wrote: read, and refused by its format
    import torch

    other = tmp_path / "other.pt"
    torch.save({"format": "something/else", "state_dict": {}}, other)
    assert check_config.read_checkpoint_header(other) == {"format": "something/else",
                                                          "state_dict": {}}
    # a pickle that names code is refused without running it
    import pickle
    import zipfile

    evil = tmp_path / "evil.pt"
    with zipfile.ZipFile(evil, "w") as archive:
        archive.writestr("evil/data.pkl", pickle.dumps(os.system))
    assert "cannot be read" in str(check_config.read_checkpoint_header(evil))


# ----------------------------------------------------------------------------- messages

def test_a_speed_too_high_is_reported_where_it_was_set(tmp_path, capsys):
    path = over_shipped(tmp_path, "[robot]\ncruise_speed_mps = 1e300\n")
    err = check_fails(tmp_path, capsys, ["check-config", str(path)],
                      "robot.cruise_speed_mps: must be >= 0.01 and <= 5 (got 1e+300)")
    assert "avoidance" not in err and not re.search(r"\d{20}", err)
    path = over_shipped(tmp_path, "[robot]\ncruise_speed_mps = 1.1\n", "fast.toml")
    err = check_fails(tmp_path, capsys, ["check-config", str(path)],
                      "robot.cruise_speed_mps: 1.1 m/s needs 323.2 RPM at the wheels")
    assert err.count("cruise_speed_mps") == 1  # not again as [avoidance] max_speed_mps
    # a value [avoidance] takes from [robot] is named as such where [avoidance] refuses it
    path = over_shipped(tmp_path, "[robot]\ncruise_speed_mps = 2.5\n", "faster.toml")
    check_fails(tmp_path, capsys, ["check-config", str(path)], "avoidance: ",
                "max_speed_mps is robot.cruise_speed_mps here")


def test_rfid_sector_trailer_names_the_usable_blocks(tmp_path, capsys):
    path = over_shipped(tmp_path, "[rfid]\ndata_block = 3\n")
    check_fails(tmp_path, capsys, ["check-config", str(path)], "rfid.data_block: ", "use 1..2")
    path = over_shipped(tmp_path, "[rfid]\ndata_block = 7\n", "b7.toml")
    check_fails(tmp_path, capsys, ["check-config", str(path)], "use 4..6")


# ------------------------------------------------------------------------- other commands

def test_run_and_plan_refuse_the_same_without_a_report(tmp_path, capsys):
    path = over_shipped(tmp_path, "[motors.speed_loop]\ncommand_timeout_s = inf\n")
    report = tmp_path / "out" / "r.json"
    (tmp_path / "out").mkdir()
    check_fails(tmp_path, capsys, ["run", "--config", str(path), "--report", str(report)],
                "motors.speed_loop.command_timeout_s")
    assert not report.exists()
    check_fails(tmp_path, capsys, ["plan", "--config", str(path), "--from", "A", "--to", "F"],
                "motors.speed_loop.command_timeout_s")


@pytest.mark.parametrize(("content", "named"), [
    (b"\xff\xfe\x00garbage", "file: "),
    (b'extends = "loop.toml"\n', "extends itself"),
    (b"[simulation]\nseed = -1\n[map]\ncell_size_m = inf\n", "map.cell_size_m"),
])
def test_in_a_subprocess(tmp_path, content, named):
    path = tmp_path / "loop.toml"
    path.write_bytes(content)
    for command in (["check-config", str(path)], ["run", "--config", str(path)]):
        proc = subprocess.run([sys.executable, "-m", "alpha_n_daemon", *command],
                              capture_output=True, text=True, timeout=120, cwd=tmp_path)
        assert proc.returncode == 2, proc.stderr
        assert named in proc.stderr and "Traceback" not in proc.stderr
        assert listing(tmp_path) == ["loop.toml"]


def test_a_fifo_in_a_subprocess_returns_at_once(tmp_path):
    fifo = tmp_path / "fifo.toml"
    os.mkfifo(fifo)
    proc = subprocess.run([sys.executable, "-m", "alpha_n_daemon", "check-config", str(fifo)],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "not a regular file (a FIFO)" in proc.stderr
