"""Loading and validating the daemon's TOML config.

One file describes the robot: the floor map, the missions, the robot's geometry, the drivers
and the simulated world. It is validated once, completely, before anything moves: every
problem is reported as `section.key: what is wrong` (all of them, not just the first), and a
TOML syntax error names its line. Types are strict and every number has a finite range (see
config_base.py); a file that is not a regular file, too large or not UTF-8 is refused by
name (`file: ...`), and so is an `extends` loop. A mission must have a route there (and back,
if it returns).

Each section's model lives beside the code that uses it (map_config.py, rfid/config.py, ...);
this module assembles them and checks what spans sections (a mission's nodes exist in the map).
"""

from __future__ import annotations

import codecs
import contextlib
import gc
import math
import os
import re
import stat
import tomllib
import typing
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    TypeAdapter,
    ValidationError,
    field_validator,
    model_validator,
)
from pydantic.fields import FieldInfo

from alpha_n_daemon.config_base import StrictModel
from alpha_n_daemon.detection.config import DetectorConfig
from alpha_n_daemon.imu_config import ImuConfig
from alpha_n_daemon.localization.config import LocalizationConfig
from alpha_n_daemon.map_config import MAX_GRID_INDEX, MapConfig, check_map
from alpha_n_daemon.motors.config import MotorsConfig
from alpha_n_daemon.navigation.config import AvoidanceConfig, drive_limit_problems
from alpha_n_daemon.perception.camera_section import CameraSection
from alpha_n_daemon.planning.floor_map import FloorMap
from alpha_n_daemon.rfid.config import RfidConfig
from alpha_n_daemon.rfid.table1 import decode_code

Heading = Literal["N", "E", "S", "W"]

#: the longest time any setting may name (a timeout, a wait, when an obstacle appears)
DAY_S = 86_400.0
#: a simulated obstacle may stand (or walk) this many cells beyond the map's grid
OBSTACLE_MARGIN_CELLS = 1000


class RuntimeConfig(StrictModel):
    backend: Literal["sim", "robot"] = "sim"
    #: leave the daemon up after its missions? default: exit in simulation, stay on the robot
    exit_when_done: bool | None = None
    #: log when the speed loop's period overruns by more than this
    loop_lag_warn_ms: float = Field(default=20.0, gt=0, le=10_000)
    #: each shutdown stage gets this long before the stragglers are named and cancelled
    shutdown_stage_timeout_s: float = Field(default=3.0, gt=0, le=60)
    #: the executor's control period while driving
    control_period_s: float = Field(default=0.05, ge=0.001, le=0.5)
    #: an obstacle report older than this counts as "unknown" (treated as blocked)
    obstacle_report_max_age_s: float = Field(default=0.6, gt=0, le=60)
    #: a path that stays blocked this long fails the mission
    blocked_timeout_s: float = Field(default=300.0, gt=0, le=DAY_S)
    #: a mission (there and back, with its wait) that takes longer than this fails
    mission_timeout_s: float = Field(default=3600.0, gt=0, le=DAY_S)
    #: at the ends of a route, how long to wait for the node's tag before calling it missed
    tag_grace_s: float = Field(default=1.0, ge=0, le=60)
    #: drive around obstacles with the local planner (DWA + APF); false: stop and wait
    avoid_obstacles: bool = True
    #: a corridor the local planner reports blocked for this long is closed for the mission
    #: and the route re-planned without it
    replan_after_blocked_s: float = Field(default=15.0, gt=0, le=DAY_S)
    #: no route left: wait this long, look again, then fail the mission
    no_route_wait_s: float = Field(default=30.0, ge=0, le=DAY_S)
    #: `alpha-n run` keeps the mission journal (SQLite: every mission and transition, as it
    #: happens; `alpha-n report` reads it) in `state_dir`; false: none
    journal: bool = True
    #: where the journal lives (`~` expanded, a relative path from the working directory).
    #: Default: $STATE_DIRECTORY (systemd's StateDirectory=, /var/lib/alpha-n) when set,
    #: else /var/lib/alpha-n on the robot backend, else $XDG_STATE_HOME/alpha-n
    #: (~/.local/state/alpha-n)
    state_dir: str | None = Field(default=None, min_length=1, max_length=4096)
    #: the local control API (HTTP + JSON on a Unix socket: `alpha-n status`, `submit`,
    #: `cancel`, ...; docs/control-api.md). Default: on with the robot backend, off in
    #: simulation. While it is on the daemon stays up when its queue is empty
    control_api: bool | None = None
    #: the API's Unix socket (`~` expanded). Default: $RUNTIME_DIRECTORY/control.sock
    #: (systemd's RuntimeDirectory=, /run/alpha-n), else /run/alpha-n/control.sock on the
    #: robot backend, else $XDG_RUNTIME_DIR/alpha-n/control.sock, else control.sock in the
    #: state directory
    control_socket: str | None = Field(default=None, min_length=1, max_length=4096)
    #: what a start does with a mission the journal shows the last run left running (killed,
    #: crashed, power lost): "resume" (find where the robot is by a relocation scan, then
    #: carry on with the delivery or the return), "return_to_source" (find where it is, then
    #: take the item back), "abandon" (leave it; the queue is held for a command).
    #: docs/resume.md
    on_restart: Literal["resume", "return_to_source", "abandon"] = "resume"

    @field_validator("state_dir")
    @classmethod
    def _a_usable_path(cls, v: str | None) -> str | None:
        if v is not None and (not v.strip() or "\0" in v):
            raise ValueError("must name a directory (not blank, no NUL byte)")
        return v

    @field_validator("control_socket")
    @classmethod
    def _a_usable_socket_path(cls, v: str | None) -> str | None:
        if v is not None and (not v.strip() or "\0" in v):
            raise ValueError("must name a socket file (not blank, no NUL byte)")
        return v

    @property
    def control_api_on(self) -> bool:
        return self.backend == "robot" if self.control_api is None else self.control_api

    @property
    def exits_when_done(self) -> bool:
        if self.exit_when_done is None:
            return self.backend == "sim" and not self.control_api_on
        return self.exit_when_done

    @property
    def control_socket_path(self) -> Path | None:
        """The control API's socket (None: `control_api` is off)."""
        from alpha_n_daemon.api.paths import control_socket_path

        return control_socket_path(self.control_socket, self.backend) \
            if self.control_api_on else None

    @property
    def journal_file(self) -> Path | None:
        """The journal's file (None: `journal = false`)."""
        from alpha_n_daemon.runtime.journal import journal_path

        return journal_path(self.state_dir, self.backend) if self.journal else None


class RobotConfig(StrictModel):
    """Geometry and motion limits of the robot body."""

    wheel_diameter_m: float = Field(default=0.065, ge=0.01, le=1)
    track_width_m: float = Field(default=0.15, ge=0.02, le=2)
    radius_m: float = Field(default=0.15, ge=0.02, le=2)  # footprint, for collisions
    cruise_speed_mps: float = Field(default=0.3, ge=0.01, le=5)
    max_accel_mps2: float = Field(default=0.5, ge=0.01, le=20)
    turn_rate_rps: float = Field(default=1.5, ge=0.01, le=20)  # yaw rate of an in-place turn
    #: stop when an obstacle is reported closer than this ahead (front of robot to obstacle)
    stop_distance_m: float = Field(default=0.45, gt=0, le=20)
    #: camera-to-obstacle distance below which a report slows the robot
    slow_distance_m: float = Field(default=1.2, gt=0, le=50)

    @model_validator(mode="after")
    def _slow_before_stop(self) -> RobotConfig:
        if self.slow_distance_m < self.stop_distance_m:
            raise ValueError("slow_distance_m must be at least stop_distance_m")
        return self

    def wheel_rpm_for_speed(self, speed_mps: float) -> float:
        return speed_mps / (math.pi * self.wheel_diameter_m) * 60.0


class SimObstacle(StrictModel):
    """An obstacle in the simulated world, placed in grid coordinates (fractions allowed)."""

    row: float = Field(ge=-OBSTACLE_MARGIN_CELLS, le=MAX_GRID_INDEX + OBSTACLE_MARGIN_CELLS)
    col: float = Field(ge=-OBSTACLE_MARGIN_CELLS, le=MAX_GRID_INDEX + OBSTACLE_MARGIN_CELLS)
    radius_m: float = Field(default=0.2, gt=0, le=5)
    cls: str = "box"
    appear_at_s: float = Field(default=0.0, ge=0, le=DAY_S)  # sim time it appears
    #: sim time it goes away (None: stays)
    remove_at_s: float | None = Field(default=None, ge=0, le=DAY_S)
    #: a moving obstacle (a person walking) heads for this grid point once it appears ...
    to_row: float | None = Field(default=None, ge=-OBSTACLE_MARGIN_CELLS,
                                 le=MAX_GRID_INDEX + OBSTACLE_MARGIN_CELLS)
    to_col: float | None = Field(default=None, ge=-OBSTACLE_MARGIN_CELLS,
                                 le=MAX_GRID_INDEX + OBSTACLE_MARGIN_CELLS)
    speed_mps: float = Field(default=0.0, ge=0, le=3)  # ... at this speed, then stands there
    #: the rendered camera (`[camera] sim_detector = "model"`) draws it bare in this one BGR
    #: colour (no tape, labels or soles): a plain, untextured obstacle
    paint: tuple[int, int, int] | None = None

    @field_validator("paint")
    @classmethod
    def _bgr(cls, value: tuple[int, int, int] | None) -> tuple[int, int, int] | None:
        if value is not None and any(not 0 <= c <= 255 for c in value):
            raise ValueError("paint must be three BGR values 0-255")
        return value

    @model_validator(mode="after")
    def _moves_somewhere(self) -> SimObstacle:
        if (self.to_row is None) != (self.to_col is None):
            raise ValueError("give both to_row and to_col (or neither)")
        if self.to_row is not None and self.speed_mps <= 0:
            raise ValueError("a moving obstacle (to_row/to_col) needs speed_mps > 0")
        return self


class SimulationConfig(StrictModel):
    seed: int = Field(default=1, ge=0, le=2**32 - 1)
    #: "virtual": the clock jumps ahead while every task waits; "real": wall-clock time
    time: Literal["virtual", "real"] = "virtual"
    #: relative std-dev of each wheel's ground speed vs its encoder (wheel slip) ...
    wheel_slip: float = Field(default=0.001, ge=0, le=0.5)
    #: ... varying over this time scale (floor texture, bumps); longer means more drift
    slip_correlation_s: float = Field(default=0.1, gt=0, le=60)
    #: std-dev of encoder count noise per control period, in counts
    encoder_noise_counts: float = Field(default=0.3, ge=0, le=100)
    # Systematic odometry errors (Borenstein and Feng's UMBmark terms): what the robot really
    # has against what its config says. Defaults: an uncalibrated hobby-sized robot measured
    # with calipers (docs/noise-model.md says where each figure comes from).
    #: right wheel's effective diameter / left's, minus 1 (UMBmark's E_d - 1)
    wheel_diameter_ratio_error: float = Field(default=0.002, ge=-0.05, le=0.05)
    #: mean effective wheel diameter / configured wheel_diameter_m, minus 1 (E_s - 1)
    wheel_scale_error: float = Field(default=0.003, ge=-0.1, le=0.1)
    #: effective track (where the tyres grip) / configured track_width_m, minus 1 (E_b - 1)
    track_error: float = Field(default=0.01, ge=-0.2, le=0.2)
    # The simulated gyro (`[imu] driver = "sim"`): what the chip really does.
    #: bias left after the start-up calibration, degrees per second
    gyro_bias_dps: float = Field(default=0.02, ge=-10, le=10)
    #: bias random walk, degrees per second per square root of second
    gyro_bias_walk_dps: float = Field(default=0.002, ge=0, le=1)
    #: white rate noise density, degrees per second per square root of hertz
    gyro_noise_density_dps: float = Field(default=0.005, ge=0, le=1)
    #: sensitivity error, fraction (MPU-6050 datasheet tolerance: +/-3%)
    gyro_scale_error: float = Field(default=0.01, ge=-0.1, le=0.1)
    #: the robot is set on its source tag this far off the heading it believes (degrees,
    #: counter-clockwise): a robot placed by hand is never exactly square to the corridor
    start_heading_error_deg: float = Field(default=0.0, ge=-45, le=45)
    #: probability that the reader reads a tag when it passes over it
    tag_read_probability: float = Field(default=0.95, ge=0, le=1)
    #: the reader reads a tag within this distance of it
    tag_read_radius_m: float = Field(default=0.06, gt=0, le=1)
    #: tags (a node's or a corridor tag's id) that the map promises but the simulated floor
    #: lacks (lost or broken tags)
    missing_tags: list[str] = Field(default_factory=list)
    #: Table 1 codes written on some nodes' tags (node id -> "xx-yy-zz"); others carry none
    tag_codes: dict[str, str] = Field(default_factory=dict)
    obstacles: list[SimObstacle] = Field(default_factory=list)
    #: detector latency in simulation (virtual seconds)
    detector_latency_s: float = Field(default=0.08, ge=0, le=10)
    #: camera frame period in simulation
    camera_period_s: float = Field(default=0.1, ge=0.001, le=5)


class MissionConfig(StrictModel):
    source: str
    destination: str
    wait_s: float = Field(default=120.0, ge=0, le=DAY_S)  # paper: waits 120 s at the destination
    return_to_source: bool = True  # paper: then backtracks to the source
    start_heading: Heading | None = None  # default: facing the first corridor


class AlphaNConfig(StrictModel):
    map: MapConfig
    runtime: RuntimeConfig = RuntimeConfig()
    robot: RobotConfig = RobotConfig()
    simulation: SimulationConfig = SimulationConfig()
    motors: MotorsConfig = MotorsConfig()
    rfid: RfidConfig = RfidConfig()
    localization: LocalizationConfig = LocalizationConfig()
    imu: ImuConfig = ImuConfig()
    avoidance: AvoidanceConfig = AvoidanceConfig()
    camera: CameraSection = CameraSection()
    detector: DetectorConfig = DetectorConfig()
    missions: list[MissionConfig] = Field(default_factory=list)

    @model_validator(mode="before")
    @classmethod
    def _avoidance_follows_the_robot(cls, data):
        # One source for the robot's size, speed and control period: [avoidance] takes them
        # from [robot] and [runtime] unless it sets its own.
        if not isinstance(data, dict):
            return data
        avoidance = data.get("avoidance", {})
        robot, runtime = data.get("robot", {}), data.get("runtime", {})
        if not all(isinstance(x, dict) for x in (avoidance, robot, runtime)):
            return data
        tables = {"robot": robot, "runtime": runtime}
        derived = {}
        for key, (section, name) in AVOIDANCE_DEFAULTS_FROM.items():
            model = _SECTION_MODELS[section]
            value = tables[section].get(name, model.model_fields[name].default)
            # a bad [robot] value is reported there, not a second time under [avoidance]
            if _valid_value(model, name, value):
                derived[key] = value
        return {**data, "avoidance": {**derived, **avoidance}}


#: the [avoidance] keys that default to another section's key: (section, key)
AVOIDANCE_DEFAULTS_FROM: dict[str, tuple[str, str]] = {
    "robot_radius_m": ("robot", "radius_m"),
    "max_speed_mps": ("robot", "cruise_speed_mps"),
    "max_accel_mps2": ("robot", "max_accel_mps2"),
    "max_yaw_rate_rps": ("robot", "turn_rate_rps"),
    "control_period_s": ("runtime", "control_period_s"),
}
_SECTION_MODELS: dict[str, type[StrictModel]] = {"robot": RobotConfig, "runtime": RuntimeConfig}
_FIELD_ADAPTERS: dict[tuple[type, str], TypeAdapter] = {}


def _valid_value(model: type[StrictModel], name: str, value: object) -> bool:
    """Whether `value` passes the checks of the field `name` of `model` on its own."""
    adapter = _FIELD_ADAPTERS.get((model, name))
    if adapter is None:
        field = model.model_fields[name]
        # a type form built at run time: no static type to give it
        annotation: Any = Annotated[field.annotation, *field.metadata]
        adapter = TypeAdapter(annotation, config=ConfigDict(strict=True, allow_inf_nan=False))
        _FIELD_ADAPTERS[model, name] = adapter
    try:
        adapter.validate_python(value)
    except ValidationError:
        return False
    return True


def same_node_problem(source: str, destination: str) -> str | None:
    """What is wrong with a mission (or a route) from a node to itself; None if it goes
    somewhere."""
    if source != destination:
        return None
    return (f"source and destination are both {source!r}: a mission must go from one node "
            "to another")


# --------------------------------------------------------------------------- loading

#: the largest config file read: a building-sized map (50,000 nodes, 100,000 corridors) is
#: about 8 MB of TOML; anything bigger is not a config
MAX_CONFIG_BYTES = 16 * 1024 * 1024
#: how many `extends` may follow one another
MAX_EXTENDS_DEPTH = 4


@dataclass(frozen=True)
class ConfigProblem:
    where: str  # e.g. "map.edges[2].to"
    what: str

    def __str__(self) -> str:
        return f"{self.where}: {self.what}"


class ConfigError(Exception):
    """A config that cannot be used; `problems` lists everything that is wrong."""

    def __init__(self, source: str, problems: list[ConfigProblem]):
        self.source = source
        self.problems = problems
        super().__init__(f"{source}: " + "; ".join(str(p) for p in problems))


def load_config(path: str | Path) -> AlphaNConfig:
    """Load and validate a config file. A file may start from another one with a top-level
    `extends = "other.toml"` (relative to itself): its tables are merged over the other's,
    key by key; arrays and values replace. Scenario files use this to change a few keys of
    the robot's real config.

    Every way a file can be unusable is a ConfigError: not there, not a regular file (a
    directory, a FIFO, a device), larger than MAX_CONFIG_BYTES, not UTF-8 (a UTF-8 byte-order
    mark is accepted), not TOML, an `extends` chain that loops or runs deeper than
    MAX_EXTENDS_DEPTH, or a document that does not validate."""
    path = Path(path)
    with gc_paused():
        return validate_config(_read_with_extends(path, chain=()), source=str(path))


@contextlib.contextmanager
def gc_paused() -> Iterator[None]:
    """No cyclic garbage collection inside: a building-sized map is hundreds of thousands of
    small objects, all kept, and each collection pass would walk them all again (a third of
    the time of checking a 50,000-node map). Nothing built here forms cycles to collect."""
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.enable()


def _read_with_extends(path: Path, chain: tuple[Path, ...]) -> dict:
    raw = _parse_toml(read_config_text(path), str(path))
    base_name = raw.pop("extends", None)
    if base_name is None:
        return raw
    if not isinstance(base_name, str) or not base_name.strip():
        raise ConfigError(str(path), [ConfigProblem(
            "extends", f"must name one other TOML file, relative to this one "
                       f"(got {_shown(base_name)})")])
    chain = (*chain, path)
    base = path.parent / base_name
    loop = _extends_loop(chain, base)
    if loop is not None:
        raise ConfigError(str(path), [ConfigProblem("extends", loop)])
    if len(chain) > MAX_EXTENDS_DEPTH:
        names = " -> ".join(str(p) for p in (*chain, base))
        raise ConfigError(str(path), [ConfigProblem(
            "extends", f"more than {MAX_EXTENDS_DEPTH} levels of extends: {names}")])
    return _merged(_read_with_extends(base, chain), raw)


def _extends_loop(chain: tuple[Path, ...], base: Path) -> str | None:
    """The loop `base` would close in the extends chain, in words; None if none."""
    def same(a: Path, b: Path) -> bool:
        try:
            return os.path.samefile(a, b)
        except OSError:
            return os.path.abspath(a) == os.path.abspath(b)

    for k, earlier in enumerate(chain):
        if same(earlier, base):
            if k == len(chain) - 1:
                return f"{chain[-1]} extends itself"
            names = " -> ".join(str(p) for p in (*chain[k:], base))
            return f"a loop: {names}"
    return None


def read_config_text(path: str | Path) -> str:
    """The text of a config file, or a ConfigError saying why it cannot be one."""
    path = Path(path)
    source = str(path)

    def fail(what: str) -> ConfigError:
        return ConfigError(source, [ConfigProblem("file", what)])

    try:
        # Non-blocking: opening a FIFO must not wait for a writer (it is refused below).
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0)
                     | getattr(os, "O_NOCTTY", 0) | getattr(os, "O_CLOEXEC", 0))
    except OSError as exc:
        raise fail(exc.strerror or str(exc)) from None
    except ValueError as exc:  # a NUL byte in the path
        raise fail(str(exc)) from None
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise fail(f"not a regular file ({_file_kind(info.st_mode)}): a config is a "
                       "TOML file")
        if info.st_size > MAX_CONFIG_BYTES:
            raise fail(f"{info.st_size} bytes: larger than a config may be "
                       f"({MAX_CONFIG_BYTES} bytes)")
        chunks = []
        size = 0
        while size <= MAX_CONFIG_BYTES:
            chunk = os.read(fd, min(1 << 20, MAX_CONFIG_BYTES + 1 - size))
            if not chunk:
                break
            chunks.append(chunk)
            size += len(chunk)
        if size > MAX_CONFIG_BYTES:
            raise fail(f"larger than a config may be ({MAX_CONFIG_BYTES} bytes)")
    except OSError as exc:
        raise fail(exc.strerror or str(exc)) from None
    finally:
        os.close(fd)
    return decode_config_bytes(b"".join(chunks), source)


def _file_kind(mode: int) -> str:
    for test, kind in ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO"),
                       (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
                       (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return kind
    return "not a plain file"


def decode_config_bytes(data: bytes, source: str = "<config>") -> str:
    """UTF-8 text (a leading UTF-8 byte-order mark is dropped); a ConfigError naming the
    first byte that is not UTF-8 by its offset, line and column."""
    skipped = 0
    if data.startswith(codecs.BOM_UTF8):
        data, skipped = data[len(codecs.BOM_UTF8):], len(codecs.BOM_UTF8)
    elif data.startswith((codecs.BOM_UTF16_LE, codecs.BOM_UTF16_BE)):
        raise ConfigError(source, [ConfigProblem(
            "file", "UTF-16 text (it starts with a UTF-16 byte-order mark): save it as UTF-8")])
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        column = exc.start - (data.rfind(b"\n", 0, exc.start) + 1) + 1
        raise ConfigError(source, [ConfigProblem("file", (
            f"not UTF-8 text: byte 0x{data[exc.start]:02X} at offset {exc.start + skipped} "
            f"(line {line}, column {column}) {exc.reason}; a config is UTF-8 TOML"))]) from None


def _parse_toml(text: str, source: str) -> dict:
    try:
        return tomllib.loads(text.removeprefix("\ufeff"))  # a byte-order mark: not content
    except tomllib.TOMLDecodeError as exc:
        # tomllib's message ends with "(at line L, column C)": that is the line to name.
        raise ConfigError(source, [ConfigProblem("toml", f"syntax error: {exc}")]) from None
    except RecursionError:
        raise ConfigError(source, [ConfigProblem(
            "toml", "arrays or inline tables nested too deeply")]) from None
    except ValueError as exc:  # e.g. an integer with more digits than Python converts
        why = str(exc).split(";")[0]
        raise ConfigError(source, [ConfigProblem("toml", f"unreadable value: {why}")]) from None


def _merged(base: dict, override: dict) -> dict:
    out = dict(base)
    for key, value in override.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merged(out[key], value)
        else:
            out[key] = value
    return out


def parse_config(text: str, source: str = "<config>") -> AlphaNConfig:
    with gc_paused():
        return validate_config(_parse_toml(text, source), source)


def validate_config(raw: dict, source: str = "<config>") -> AlphaNConfig:
    """Validate an already-parsed TOML document (a dict of tables)."""
    if not isinstance(raw, dict):
        raise ConfigError(source, [ConfigProblem("config", "must be a TOML document (a table)")])
    derived = _derived_avoidance_keys(raw)
    try:
        cfg = AlphaNConfig.model_validate(raw)
    except ValidationError as exc:
        raise ConfigError(source, [_noting_derived(p, derived)
                                   for p in _problems_from_pydantic(exc)]) from None
    except RecursionError:
        raise ConfigError(source, [ConfigProblem("config", "nested too deeply")]) from None
    problems = [ConfigProblem(w, m) for w, m in _cross_checks(cfg, derived)]
    if problems:
        raise ConfigError(source, problems)
    return cfg


def _derived_avoidance_keys(raw: dict) -> dict[str, str]:
    """[avoidance] key -> "section.key" it takes its value from (those it does not set)."""
    avoidance = raw.get("avoidance", {})
    if not isinstance(avoidance, dict):
        return {}
    return {key: f"{section}.{name}" for key, (section, name) in AVOIDANCE_DEFAULTS_FROM.items()
            if key not in avoidance}


def _noting_derived(problem: ConfigProblem, derived: dict[str, str]) -> ConfigProblem:
    """An [avoidance] problem about a value it took from [robot] or [runtime] says so."""
    if not problem.where.startswith("avoidance"):
        return problem
    notes = [f"{key} is {source} here" for key, source in derived.items()
             if re.search(rf"\b{key}\b", problem.what) or problem.where.endswith(f".{key}")]
    if not notes:
        return problem
    return ConfigProblem(problem.where, f"{problem.what} ({'; '.join(notes)})")


# ------------------------------------------------------------------------ pydantic errors

#: what a wrong type means in TOML terms
_TYPE_MESSAGES = {
    "bool_type": "must be true or false",
    "int_type": "must be a whole number",
    "float_type": "must be a number",
    "string_type": "must be a string",
    "finite_number": "must be a finite number",
    "model_type": "must be a table",
    "dict_type": "must be a table",
    "model_attributes_type": "must be a table",
    "list_type": "must be an array",
    "tuple_type": "must be an array",
}
_BOUND_ERRORS = {"greater_than", "greater_than_equal", "less_than", "less_than_equal"}


def _problems_from_pydantic(exc: ValidationError, root: type[BaseModel] | None = None
                            ) -> Iterator[ConfigProblem]:
    """`root`: the model validated (default: the whole config), for the fields' ranges."""
    for err in exc.errors(include_url=False):
        where = ""
        for part in err["loc"]:
            if isinstance(part, int):
                where += f"[{part}]"
            else:
                part = "from" if part == "from_" else part
                where += f".{part}" if where else str(part)
        kind = err["type"]
        message = err["msg"]
        if kind == "extra_forbidden":
            message = "unknown key (typo?)"
        elif kind == "missing":
            message = "required key is missing"
        elif kind in _TYPE_MESSAGES or kind in _BOUND_ERRORS:
            message = _TYPE_MESSAGES.get(kind, "must be")
            bounds = _bounds_text(_field_at(err["loc"], root or AlphaNConfig))
            if bounds:
                message += f" {bounds}"
            elif kind in _BOUND_ERRORS:
                message = err["msg"].replace("Input should be", "must be", 1)
        elif message.startswith("Value error, "):
            message = message.removeprefix("Value error, ")
            # section validators may name their section themselves: say it once
            if where and message.startswith(f"{where}: "):
                message = message.removeprefix(f"{where}: ")
        else:
            message = message.replace("Input should be", "must be", 1)
        if "input" in err and kind not in ("missing", "extra_forbidden"):
            if not isinstance(err["input"], (dict, list, tuple)):
                message += f" (got {_shown(err['input'])})"
        yield ConfigProblem(where or "config", message)


def _field_at(loc: tuple, root: type[BaseModel]) -> FieldInfo | None:
    """The model field an error location names (None where it names no field)."""
    model: type[BaseModel] | None = root
    field = None
    for part in loc:
        if isinstance(part, int):
            continue
        if model is None:
            return None
        field = model.model_fields.get(part)
        if field is None:
            field = next((f for f in model.model_fields.values() if f.alias == part), None)
        if field is None:
            return None
        model = _model_inside(field.annotation)
    return field


def _model_inside(annotation: object) -> type[BaseModel] | None:
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    for arg in typing.get_args(annotation):
        found = _model_inside(arg)
        if found is not None:
            return found
    return None


def _bounds_text(field: FieldInfo | None) -> str:
    """A field's numeric range in words, e.g. "> 0 and <= 5"; "" if it has none."""
    if field is None:
        return ""
    parts = []
    for item in field.metadata:
        for attr, op in (("gt", ">"), ("ge", ">="), ("lt", "<"), ("le", "<=")):
            value = getattr(item, attr, None)
            if value is not None and isinstance(value, (int, float)):
                parts.append((op, value))
    parts.sort(key=lambda p: p[0] not in (">", ">="))  # the lower bound first
    return " and ".join(f"{op} {value if isinstance(value, int) else format(value, 'g')}"
                        for op, value in parts)


def _number(value: int | float) -> str:
    """A number in a message: whole numbers in full (up to 15 digits), a float so that it
    reads as one (1000.0, not 1000), anything else in :g form (1e+300, not 300 digits)."""
    if isinstance(value, int):
        if abs(value) < 10**15:
            return str(value)
        return f"an integer of about {int(value.bit_length() * 0.30103) + 1} digits"
    if value.is_integer() and abs(value) < 1e15:
        return f"{value:.1f}"
    return f"{value:g}"


def _shown(value: object) -> str:
    """A value as a message shows it: short, and in TOML's words where it can."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return _number(value)
    if isinstance(value, str):
        text = value if len(value) <= 40 else value[:37] + "..."
        return repr(text)
    if isinstance(value, dict):
        return "a table"
    if isinstance(value, (list, tuple)):
        return "an array"
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


# --------------------------------------------------------------------------- cross checks


def _cross_checks(cfg: AlphaNConfig,
                  derived: dict[str, str] | None = None) -> Iterator[tuple[str, str]]:
    derived = {} if derived is None else derived
    map_problems = list(check_map(cfg.map))
    yield from map_problems
    robot, motors = cfg.robot, cfg.motors
    cruise_rpm = robot.wheel_rpm_for_speed(robot.cruise_speed_mps)
    cruise_too_fast = cruise_rpm > motors.max_rpm
    if cruise_too_fast:
        yield "robot.cruise_speed_mps", (
            f"{robot.cruise_speed_mps:g} m/s needs {cruise_rpm:.4g} RPM at the wheels, "
            f"above motors.max_rpm = {motors.max_rpm:g}")
    for key, value, problem in drive_limit_problems(cfg.avoidance, robot.wheel_diameter_m,
                                                    robot.track_width_m, motors.max_rpm):
        source = derived.get(key)
        if source is None:
            yield f"avoidance.{key}", f"{value:g} {problem}"
        elif not (key == "max_speed_mps" and cruise_too_fast):  # said just above
            yield source, f"{value:g} {problem} (it is also [avoidance] {key})"
    runtime = cfg.runtime
    if runtime.exit_when_done and runtime.control_api_on:
        why = "control_api = true" if runtime.control_api else \
            "the control API (on by default with the robot backend)"
        yield "runtime.exit_when_done", (
            f"true does not go with {why}: with the API on the daemon stays up for "
            "submitted missions (set control_api = false, or leave exit_when_done out)")
    if cfg.rfid.relocation_rpm > motors.max_rpm:
        yield "rfid.relocation_rpm", (
            f"{cfg.rfid.relocation_rpm:g} RPM is above motors.max_rpm = {motors.max_rpm:g}")
    node_ids = {n.id for n in cfg.map.nodes}
    routable: list[tuple[str, MissionConfig]] = []
    yield from _mission_node_problems(
        node_ids, [(f"missions[{i}].", m) for i, m in enumerate(cfg.missions)], routable)
    for node, code in cfg.simulation.tag_codes.items():
        if node not in node_ids:
            yield f"simulation.tag_codes.{node}", f"unknown node {_shown(node)}"
        try:
            decode_code(code)
        except ValueError as exc:
            yield f"simulation.tag_codes.{node}", str(exc)
    if map_problems:  # only a consistent map can be built (and planned on)
        return
    yield from _route_problems(cfg.map, routable)
    if cfg.simulation.missing_tags:
        tag_ids = node_ids | {t.id for t in FloorMap.from_config(cfg.map).corridor_tags}
        for i, node in enumerate(cfg.simulation.missing_tags):
            if node not in tag_ids:
                yield f"simulation.missing_tags[{i}]", f"unknown node or tag {_shown(node)}"


def check_mission(raw: object, map_cfg: MapConfig) -> MissionConfig:
    """One mission validated as a `[[missions]]` table is (its keys, types and ranges; its
    nodes on the map and a route there, and back if it returns): the control API's
    submissions. `map_cfg` is a valid map. Raises ConfigError whose problems name the
    mission's keys alone (`source`, `wait_s`, ...)."""
    try:
        mission = MissionConfig.model_validate(raw)
    except ValidationError as exc:
        raise ConfigError("mission", list(_problems_from_pydantic(exc, MissionConfig))) \
            from None
    routable: list[tuple[str, MissionConfig]] = []
    problems = [ConfigProblem(w, m) for w, m in _mission_node_problems(
        {n.id for n in map_cfg.nodes}, [("", mission)], routable)]
    problems += [ConfigProblem(w, m) for w, m in _route_problems(map_cfg, routable)]
    if problems:
        raise ConfigError("mission", problems)
    return mission


def _mission_node_problems(node_ids: set[str], missions: list[tuple[str, MissionConfig]],
                           routable: list[tuple[str, MissionConfig]]
                           ) -> Iterator[tuple[str, str]]:
    """Each mission's nodes are on the map and differ; `routable` receives those whose
    routes can be checked. Each mission comes with the prefix its keys are named by."""
    for prefix, mission in missions:
        known = True
        for key in ("source", "destination"):
            node = getattr(mission, key)
            if node not in node_ids:
                yield f"{prefix}{key}", f"unknown node {_shown(node)}"
                known = False
        same = same_node_problem(mission.source, mission.destination)
        if same is not None:
            yield f"{prefix}destination", same
        elif known:
            routable.append((prefix, mission))


def _route_problems(map_cfg: MapConfig,
                    missions: list[tuple[str, MissionConfig]]) -> Iterator[tuple[str, str]]:
    """Every leg of every mission must have a route (what start-up and the executor plan):
    a search of the corridors from each leg's start (only reachability counts here, so no
    floor map is built: a building-sized map stays quick to check)."""
    if not missions:
        return
    arcs: dict[str, list[str]] = {}
    for edge in map_cfg.edges:
        arcs.setdefault(edge.from_, []).append(edge.to)
        if edge.bidirectional:
            arcs.setdefault(edge.to, []).append(edge.from_)
    reached_from: dict[str, set[str]] = {}

    def reachable(a: str, b: str) -> bool:
        reached = reached_from.get(a)
        if reached is None:
            reached, frontier = {a}, [a]
            while frontier:
                node = frontier.pop()
                for nxt in arcs.get(node, ()):
                    if nxt not in reached:
                        reached.add(nxt)
                        frontier.append(nxt)
            reached_from[a] = reached
        return b in reached

    for prefix, mission in missions:
        legs = [("destination", "", mission.source, mission.destination)]
        if mission.return_to_source:
            legs.append(("return_to_source", " back", mission.destination, mission.source))
        for key, back, a, b in legs:
            if not reachable(a, b):
                yield f"{prefix}{key}", (
                    f"no route{back} from {a!r} to {b!r}: no chain of corridors leads there "
                    "(a one-way corridor leads only from its `from` to its `to`)")
