"""The mission report `alpha-n run --report FILE` writes (JSON)."""

from __future__ import annotations

import json
import os
import re
import tempfile
import uuid
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from alpha_n_daemon.map_config import MapConfig


@dataclass
class MissionResult:
    mission_id: str
    source: str
    destination: str
    route: list[str] = field(default_factory=list)
    return_route: list[str] = field(default_factory=list)
    visited: list[str] = field(default_factory=list)  # nodes in the order their tags were read
    status: str = "failed"  # "completed" | "failed"
    failure: str | None = None
    sim_time_s: float = 0.0  # loop-clock duration (virtual seconds in simulation)
    distance_m: float = 0.0  # odometry
    collisions: int | None = None  # known only in simulation (obstacles and walls)
    min_clearance_m: float | None = None  # simulation: closest footprint-to-obstacle gap
    tags_missed: list[str] = field(default_factory=list)  # nodes' tags (each one relocates)
    corridor_tags_missed: list[str] = field(default_factory=list)  # passed unread: driving on
    tags_expected: int = 0  # tags (nodes' and corridors') the robot drove over expecting them
    tags_first_pass: int = 0  # ... and read as it passed (before counting it missed)
    #: each relocation scan: {"missed", "found" (None: lost), "scan_s", "searched_m"
    #: (radius of the region covered around where the tag should be), "sigma_m"}
    relocation_scans: list[dict] = field(default_factory=list)
    blocked_s: float = 0.0  # time spent stopped for obstacles
    relocations: int = 0  # relocation scans run (a tag was missed)
    side_probes: int = 0  # backed over a tag to learn which side of it the robot passed
    replans: list[list[str]] = field(default_factory=list)  # routes planned after the first
    blocked_edges: list[list[str]] = field(default_factory=list)  # corridors closed (detours)
    code_mismatches: list[str] = field(default_factory=list)  # tags whose Table 1 code is off
    #: simulation only: the estimate against the truth (max_position_error_m, ...)
    truth: dict | None = None
    # What `alpha-n plot-run` draws (mission_track.py); times are seconds since the
    # mission's start, positions metres in the map's frame (x east, y north).
    #: the estimate's path, decimated: {"every_s", "every_m", "t", "x", "y", "sigma_m"
    #: (its position's standard deviation, largest direction)}, columns of equal length;
    #: in simulation also "true_x", "true_y" (the true position at the same instants)
    trajectory: dict | None = None
    #: each tag read: {"tag", "t", "x", "y" (the estimate when the read arrived)}
    tag_reads: list[dict] = field(default_factory=list)
    #: each tag counted missed: {"tag", "kind" ("node" | "corridor"), "t", "x", "y", "sigma_m"}
    tag_misses: list[dict] = field(default_factory=list)
    #: where each relocation ran: {"missed", "t", "start" ([x, y]: where the miss was
    #: noticed), "centre", "axis_deg", "region_m" ([along, across] half-extents: the region
    #: swept; None when a tag was read on the way there), "sweep_start", "found" (None:
    #: lost or stopped), "end_t", "end"}
    relocation_areas: list[dict] = field(default_factory=list)
    #: simulation only: the obstacles {"cls", "x", "y" (where it stands or starts), "radius_m",
    #: "appear_at_s", "remove_at_s", "to" ([x, y] a walker heads for, or None), "speed_mps"}
    obstacles: list[dict] | None = None
    #: simulation only: the smallest footprint-to-obstacle gap, where and when: {"gap_m",
    #: "t", "robot" [x, y], "obstacle" [x, y], "cls"}; None when no obstacle was present
    closest_approach: dict | None = None


class ReportPathError(ValueError):
    """The report cannot be written where asked (the message names the path and why)."""


def check_report_path(path: str | Path, option: str = "--report") -> Path:
    """The report's path, checked before anything moves: a file name in an existing,
    writable directory, not a directory itself. Raises ReportPathError (one line, naming
    `option`: the pictures' `-o` is checked the same way)."""
    text = os.fspath(path)
    if not text.strip():
        raise ReportPathError(f"{option}: the path is empty")
    target = Path(text)
    shown = repr(text)
    if target.is_dir() or text.endswith(os.sep):
        raise ReportPathError(f"{option} {shown}: is a directory, not a file")
    parent = target.parent
    if not parent.exists():
        raise ReportPathError(f"{option} {shown}: directory {str(parent)!r} does not exist")
    if not parent.is_dir():
        raise ReportPathError(f"{option} {shown}: {str(parent)!r} is not a directory")
    if target.exists() and not target.is_file():
        raise ReportPathError(f"{option} {shown}: exists and is not a regular file")
    try:  # the real test: can a file be created next to it (permissions, read-only mounts)?
        with tempfile.NamedTemporaryFile(dir=parent, prefix=f".{target.name}.", suffix=".check"):
            pass
    except OSError as exc:
        reason = exc.strerror or str(exc)
        raise ReportPathError(
            f"{option} {shown}: cannot write in {str(parent)!r}: {reason}") from None
    return target


def _umask() -> int:
    """The process's umask: read from /proc where it can be (setting it to read it back
    would change it for every thread for a moment)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


#: the map embedded in the report (for `alpha-n plot-run`) up to this many entries (nodes,
#: edges and tags): a building-sized map stays in its config
MAX_EMBEDDED_MAP_ENTRIES = 2000
#: lists of small records written one record per line
_RECORD_LISTS = ("tag_reads", "tag_misses", "relocation_areas", "obstacles")


def embedded_map(cfg: MapConfig) -> dict[str, Any] | None:
    """The `[map]` section as the report carries it (None: too big to carry)."""
    if len(cfg.nodes) + len(cfg.edges) + len(cfg.tags) > MAX_EMBEDDED_MAP_ENTRIES:
        return None
    return cfg.model_dump(mode="json", by_alias=True, exclude_defaults=True)


def report_json(doc: dict[str, Any]) -> str:
    """The report's text: indented JSON, except that the trajectory's columns are one line
    each and the new lists of records (and the embedded map's entries) one record per line:
    with every number on a line of its own a long mission's trajectory would be several
    times larger. `doc` is not changed."""
    token = uuid.uuid4().hex
    inline: list[str] = []

    def one_line(value: Any) -> str:
        inline.append(json.dumps(value))
        return f"\x00{token}:{len(inline) - 1}"

    missions = []
    for mission in doc.get("missions", []):
        mission = dict(mission)
        trajectory = mission.get("trajectory")
        if isinstance(trajectory, dict):
            mission["trajectory"] = {k: one_line(v) if isinstance(v, list) else v
                                     for k, v in trajectory.items()}
        for name in _RECORD_LISTS:
            if isinstance(mission.get(name), list):
                mission[name] = [one_line(r) for r in mission[name]]
        missions.append(mission)
    out = {**doc, "missions": missions} if "missions" in doc else dict(doc)
    if isinstance(out.get("map"), dict):
        out["map"] = {k: [one_line(e) for e in v] if isinstance(v, list) else v
                      for k, v in out["map"].items()}
    text = json.dumps(out, indent=2)
    # json.dumps writes the placeholder's NUL as \u0000: no other string can look like it
    pattern = re.compile(r'"\\u0000' + token + r':(\d+)"')
    return pattern.sub(lambda m: inline[int(m.group(1))], text) + "\n"


def write_report(path: str | Path, results: list[MissionResult], extra: dict | None = None) -> None:
    """Write the report atomically: a temporary file beside it, then a rename, so a reader
    never sees half a report. On any failure the temporary file is removed and the OSError
    raised (the previous report, if any, is left as it was)."""
    doc = {"missions": [asdict(r) for r in results], **(extra or {})}
    text = report_json(doc)
    name = os.fspath(path)
    if not name:
        raise FileNotFoundError(2, "empty path", name)
    target = Path(name)
    if target.is_dir():
        raise IsADirectoryError(21, "Is a directory", name)
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as out:
            os.fchmod(out.fileno(), 0o666 & ~_umask())  # mkstemp's 0600 -> as open() would
            out.write(text)
        os.replace(tmp, target)  # never leave a half-written report behind
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
