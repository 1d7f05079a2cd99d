"""`alpha-n tag read|write|list`: provision and check the floor's RFID tags with the robot's
reader.

`list` needs no reader: it prints every tag the config's map expects (the nodes with
`tag = true` and the corridor tags), with its kind and position, for whoever provisions the
floor. `read` and `write` open the MFRC522 named by `[rfid]` (driver = "mfrc522"), wait up to
`--timeout` seconds for a tag, and leave with one of the codes in alpha_n_daemon/exit_codes.py:

    0  done                          3  no (single) tag within the timeout
    2  config or argument error      4  a tag answered but holds no Alpha-N payload
    1  the reader failed otherwise   5  no reader answers on the SPI bus

`write --node ID` writes a node's tag, `write --tag ID` a corridor tag's (the id must be one of
the map's corridor tags, and the payload gets the corridor flag). It encodes the payload (id,
optional Table 1 code, kind) before it touches the radio, so an argument error never costs a
wait; it then writes the data block and reads it back through `poll()`, the same path the
robot's RFID task reads tags with, so a tag that passes here is one the robot can read.
Transient radio errors (a tag sliding in, two tags, CRC, NAK) are retried until the timeout;
the exit-3 message then names the last one (as "earlier" when the field went quiet after it).
`write` refuses only a tag whose data block our key cannot read; any readable block (blank,
foreign data, an older payload) is overwritten. A corridor tag's code is 01-10-11 or none.

Where the hardware comes from is the module-level `hardware` (`ReaderHardware`): the real
spidev / RPi.GPIO modules and wall-clock time by default; tests replace it with the
emulator's fake modules and virtual clock so the whole command path runs against them.
"""

from __future__ import annotations

import argparse
import contextlib
import difflib
import json
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any, TypeVar

from alpha_n_daemon import exit_codes
from alpha_n_daemon.commands import CommandError, add_config_argument, load_config_or_exit
from alpha_n_daemon.config import AlphaNConfig
from alpha_n_daemon.drivers.base import (
    DeviceMissingError,
    DriverError,
    TagRead,
    TransientDriverError,
)
from alpha_n_daemon.drivers.mfrc522 import Mfrc522Reader, RfidCollisionError
from alpha_n_daemon.planning.floor_map import CorridorTag, FloorMap
from alpha_n_daemon.rfid.payload import (
    NotAlphaNTagError,
    TagPayload,
    decode_payload,
    encode_payload,
)
from alpha_n_daemon.rfid.table1 import CORRIDOR_TAG_CODE, decode_code

__all__ = ["DEFAULT_TIMEOUT_S", "ExpectedTag", "ReaderHardware", "TagReport", "expected_tags",
           "hardware", "register"]

DEFAULT_TIMEOUT_S = 30.0

T = TypeVar("T")


@dataclass(frozen=True)
class ReaderHardware:
    """What the reader is built from. `spi_module` / `gpio_module` stand in for `spidev` and
    `RPi.GPIO` (None: import the real ones, on the Pi); `clock` and `sleep` pace the wait for
    a tag and the driver's own waits (one clock, so virtual time stays consistent)."""

    spi_module: Any = None
    gpio_module: Any = None
    clock: Callable[[], float] = time.monotonic
    sleep: Callable[[float], None] = time.sleep


#: Replaced by tests (monkeypatch) with the emulator's modules and virtual clock.
hardware = ReaderHardware()


@dataclass(frozen=True)
class TagReport:
    """What a command found on a tag: its payload, or why there is none (`error`)."""

    uid: bytes
    payload: TagPayload | None
    error: str | None = None

    def as_dict(self, floor: FloorMap) -> dict[str, Any]:
        """`id` is the id on the tag, `node` the same for a node's tag (None for a corridor
        tag); `between` is the corridor of a corridor tag this map knows."""
        payload = self.payload
        corridor_tag = _known_corridor_tag(payload, floor)
        result: dict[str, Any] = {
            "uid": self.uid.hex().upper(),
            "kind": payload.kind if payload else None,
            "id": payload.node_id if payload else None,
            "node": payload.node_id if payload and not payload.corridor else None,
            "code": payload.code if payload else None,
            "role": _role_name(payload),
            "in_map": _in_map(payload, floor) if payload else None,
            "between": [corridor_tag.a, corridor_tag.b] if corridor_tag else None,
        }
        if self.error is not None:
            result["error"] = self.error
        return result


class _ReadBackError(TransientDriverError):
    """The block written is not what a fresh read returns (tag left, or a bad block)."""


# ----------------------------------------------------------------------------- parser


def register(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser("tag", help="read or provision an RFID tag with the MFRC522 reader")
    actions = parser.add_subparsers(dest="tag_action", required=True, metavar="ACTION")

    read = actions.add_parser("read", help="read the Alpha-N payload of the tag in the field")
    _add_common(read)
    read.set_defaults(handler=run_read)

    write = actions.add_parser("write", help="write a node's or a corridor tag's id (and a "
                                             "Table 1 code) to a tag")
    _add_common(write)
    target = write.add_mutually_exclusive_group(required=True)
    target.add_argument("--node", metavar="ID",
                        help="the map node the tag marks (1..8 of [A-Za-z0-9_-])")
    target.add_argument("--tag", metavar="ID",
                        help="a corridor tag of the map (see `alpha-n tag list`)")
    write.add_argument("--code", default=None, metavar="XX-YY-ZZ",
                       help="the Table 1 code, e.g. 00-01-11 (default: none, a tag that "
                            f"works for any mission; a corridor tag takes {CORRIDOR_TAG_CODE})")
    write.set_defaults(handler=run_write)

    listing = actions.add_parser("list", help="list every tag the map expects (no reader "
                                              "needed)")
    add_config_argument(listing)
    listing.add_argument("--json", action="store_true", help="print one JSON object")
    listing.set_defaults(handler=run_list)


def _add_common(parser: argparse.ArgumentParser) -> None:
    add_config_argument(parser)
    parser.add_argument("--timeout", type=_positive_seconds, default=DEFAULT_TIMEOUT_S,
                        metavar="S",
                        help=f"how long to wait for a tag (default {DEFAULT_TIMEOUT_S:g} s)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def _positive_seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds") from None
    if not 0 < value <= 3600:
        raise argparse.ArgumentTypeError(f"{text} s is outside 0 < S <= 3600")
    return value


# ----------------------------------------------------------------------------- handlers


def run_read(args: argparse.Namespace) -> int:
    cfg = _mfrc522_config(args.config)
    floor = FloorMap.from_config(cfg.map)
    with _open_reader(cfg) as reader:
        seen = _wait(reader.poll, cfg, args.timeout, doing="read")
    return _finish(_report(seen, cfg.rfid.data_block), cfg, floor, args, verb="read")


def run_write(args: argparse.Namespace) -> int:
    cfg = _mfrc522_config(args.config)
    floor = FloorMap.from_config(cfg.map)
    corridor = args.tag is not None
    if corridor:
        _check_corridor_tag(args.tag, floor, args.config)
    else:
        _check_node(args.node, floor, args.config)
    try:
        block = encode_payload(args.tag if corridor else args.node, args.code, corridor=corridor)
    except ValueError as exc:
        raise CommandError(str(exc)) from None
    expected = decode_payload(block)  # the canonical form the read-back must decode to
    if corridor and expected.code not in (None, CORRIDOR_TAG_CODE):
        # Table 1's other codes name a node's place on a route; a corridor tag is never one.
        raise CommandError(
            f"a corridor tag is always in the path: its code is {CORRIDOR_TAG_CODE} "
            f"(middle) or none, not {expected.code} ({_role_name(expected)})"
        )
    data_block = cfg.rfid.data_block

    def write_once(reader: Mfrc522Reader) -> TagRead | None:
        seen = reader.poll()
        if seen is None or seen.block is None:
            return seen  # nothing there yet, or a foreign tag: do not write it
        uid = reader.write_block(data_block, block, verify=False)
        back = reader.poll()  # a fresh session on the robot's own read path
        if back is None or back.uid != uid:
            raise _ReadBackError(
                f"tag {uid.hex().upper()} was written but did not answer its read-back"
            )
        if back.block != block:
            got = back.block.hex() if back.block is not None else "nothing (not readable)"
            raise _ReadBackError(
                f"tag {uid.hex().upper()} block {data_block} reads back {got} after "
                f"writing {block.hex()}"
            )
        return back

    with _open_reader(cfg) as reader:
        seen = _wait(lambda: write_once(reader), cfg, args.timeout, doing="write")
    report = _report(seen, data_block)
    if report.payload is not None and report.payload != expected:
        raise CommandError(  # cannot happen unless the codec is not its own inverse
            f"tag {seen.uid.hex().upper()} decodes to {report.payload} after writing "
            f"{expected}", exit_codes.FAULT,
        )
    return _finish(report, cfg, floor, args, verb="wrote")


def run_list(args: argparse.Namespace) -> int:
    cfg = load_config_or_exit(args.config)
    tags = expected_tags(FloorMap.from_config(cfg.map))
    if args.json:
        print(json.dumps({"tags": [t.as_dict() for t in tags]}))
        return exit_codes.OK
    corridor_count = sum(t.kind == "corridor" for t in tags)
    print(f"{args.config}: {len(tags)} tags ({len(tags) - corridor_count} node, "
          f"{corridor_count} corridor); x east, y north, in metres")
    for t in tags:
        where = f"  {t.id:<8}  {t.kind:<8}  x {t.x_m:8.2f}  y {t.y_m:8.2f}"
        if t.between is not None:
            where += f"  between {t.between[0]} and {t.between[1]}, {t.along_m:.2f} m from " \
                     f"{t.between[0]}"
        print(where)
    return exit_codes.OK


@dataclass(frozen=True)
class ExpectedTag:
    """A tag the map expects on the floor; `along_m` is a corridor tag's distance from
    `between[0]` along its corridor (what an installer measures with a tape)."""

    id: str
    kind: str  # "node" | "corridor"
    x_m: float
    y_m: float
    between: tuple[str, str] | None = None
    along_m: float | None = None

    def as_dict(self) -> dict[str, Any]:
        return {"id": self.id, "kind": self.kind, "x_m": self.x_m, "y_m": self.y_m,
                "between": list(self.between) if self.between else None,
                "along_m": self.along_m}


def expected_tags(floor: FloorMap) -> list[ExpectedTag]:
    """Every tag of the map: the tagged nodes in map order, then the corridor tags."""
    tags: list[ExpectedTag] = []
    for n in floor.nodes:
        if n.tagged:
            x, y = floor.tag_position_m(n.id)
            tags.append(ExpectedTag(n.id, "node", _metres(x), _metres(y)))
    for t in floor.corridor_tags:
        xa, ya = floor.position_m(t.a)
        x, y = floor.tag_position_m(t.id)
        tags.append(ExpectedTag(t.id, "corridor", _metres(x), _metres(y), (t.a, t.b),
                                _metres(abs(x - xa) + abs(y - ya))))
    return tags


def _metres(value: float) -> float:
    # Millimetres are finer than a tag is laid; `+ 0.0` turns row 0's -0.0 into 0.0.
    return round(value, 3) + 0.0


# ----------------------------------------------------------------------------- pieces


def _mfrc522_config(path: str) -> AlphaNConfig:
    cfg = load_config_or_exit(path)
    if cfg.rfid.driver != "mfrc522":
        raise CommandError(
            f"{path}: [rfid] driver is {cfg.rfid.driver!r}; `alpha-n tag` talks to the real "
            'reader and needs driver = "mfrc522" (with spi_bus, spi_device, reset_pin)'
        )
    return cfg


def _check_node(node_id: str, floor: FloorMap, path: str) -> None:
    if node_id in floor:
        return
    hint = ""
    if floor.corridor_tag(node_id) is not None:
        hint = f"; {node_id!r} is a corridor tag: write it with --tag {node_id}"
    nodes = ", ".join(sorted(n.id for n in floor.nodes))
    raise CommandError(f"node {node_id!r} is not in the map of {path} (its nodes: {nodes}){hint}")


def _check_corridor_tag(tag_id: str, floor: FloorMap, path: str) -> None:
    known = [t.id for t in floor.corridor_tags]
    if tag_id in known:
        return
    if tag_id in floor:
        hint = f"; {tag_id!r} is a node: write it with --node {tag_id}"
    elif not known:
        hint = " (it has none: add [[map.tags]] or tag_spacing_m to [map])"
    else:
        close = difflib.get_close_matches(tag_id, known, n=4)
        hint = (f" (did you mean {', '.join(close)}?)" if close
                else f" (it has {len(known)}: see `alpha-n tag list -c {path}`)")
    raise CommandError(f"{tag_id!r} is not a corridor tag of the map of {path}{hint}")


def _known_corridor_tag(payload: TagPayload | None, floor: FloorMap) -> CorridorTag | None:
    if payload is None or not payload.corridor:
        return None
    return floor.corridor_tag(payload.node_id)


def _in_map(payload: TagPayload, floor: FloorMap) -> bool:
    """The map has the id as the kind the tag says it is."""
    if payload.corridor:
        return floor.corridor_tag(payload.node_id) is not None
    return payload.node_id in floor


@contextlib.contextmanager
def _open_reader(cfg: AlphaNConfig) -> Iterator[Mfrc522Reader]:
    """The configured reader, closed (antenna off, SPI released) however the command ends.
    DeviceMissingError anywhere inside -> exit 5; other driver faults -> exit 1."""
    rfid = cfg.rfid
    where = f"/dev/spidev{rfid.spi_bus}.{rfid.spi_device}"
    try:
        reader = Mfrc522Reader.from_config(
            rfid, hardware.spi_module, hardware.gpio_module, sleep=hardware.sleep
        )
    except DeviceMissingError as exc:
        raise CommandError(str(exc), exit_codes.NO_READER) from None
    except DriverError as exc:  # it answers but misbehaves (e.g. a bad MOSI wire)
        raise CommandError(f"the MFRC522 on {where} is not usable: {exc}",
                           exit_codes.NO_READER) from None
    try:
        yield reader
    except DeviceMissingError as exc:
        raise CommandError(str(exc), exit_codes.NO_READER) from None
    except DriverError as exc:
        raise CommandError(f"the MFRC522 on {where} failed: {exc}", exit_codes.FAULT) from None
    finally:
        reader.close()


def _wait(attempt: Callable[[], T | None], cfg: AlphaNConfig, timeout_s: float, *,
          doing: str) -> T:
    """Call `attempt` every poll period until it returns something; transient radio errors
    count as "not yet". At the deadline: exit 3, naming the last error (as still happening
    when the last attempt hit it, as "earlier" when the field went quiet after it)."""
    clock, sleep = hardware.clock, hardware.sleep
    period = cfg.rfid.poll_period_s
    deadline = clock() + timeout_s
    last_error: TransientDriverError | None = None
    still_failing = False
    try:
        while True:
            try:
                result = attempt()
            except TransientDriverError as exc:
                last_error, still_failing, result = exc, True, None
            else:
                still_failing = False
            if result is not None:
                return result
            left = deadline - clock()
            if left <= 0:
                raise CommandError(
                    _timeout_message(doing, timeout_s, last_error, still_failing),
                    exit_codes.NO_TAG,
                )
            sleep(min(period, left))
    except KeyboardInterrupt:
        # cli.main maps a bare KeyboardInterrupt to 0; an interrupted command vouches for
        # no tag, so it must not look like success to a provisioning script.
        raise CommandError(f"interrupted before a tag was {_past(doing)}",
                           exit_codes.NO_TAG) from None


def _timeout_message(doing: str, timeout_s: float, error: TransientDriverError | None,
                     still_failing: bool) -> str:
    within = f"within {timeout_s:g} s"
    if error is None:
        return f"no tag answered the reader {within}"
    collision = isinstance(error, RfidCollisionError)
    if still_failing and collision:
        return (f"no single tag to {doing} {within}: two tags in the field ({error}); hold "
                "one tag at a time")
    if still_failing:
        return f"no tag could be {_past(doing)} {within}: {error}"
    earlier = f"two tags in the field ({error})" if collision else str(error)
    return f"no tag answered the reader {within} (earlier: {earlier})"


def _past(doing: str) -> str:
    return "written" if doing == "write" else "read"


def _report(seen: TagRead, data_block: int) -> TagReport:
    """Decode a read; a foreign or blank tag gets the reason it is not an Alpha-N tag."""
    if seen.block is None:
        return TagReport(seen.uid, None, (
            f"data block {data_block} is not readable with the configured key A (a foreign "
            f"tag: another key on sector {data_block // 4}, or not a MIFARE Classic 1K)"
        ))
    if not any(seen.block):
        return TagReport(seen.uid, None, f"data block {data_block} is blank (all zeros): "
                                         "provision it with `alpha-n tag write`")
    try:
        return TagReport(seen.uid, decode_payload(seen.block))
    except NotAlphaNTagError as exc:
        return TagReport(seen.uid, None, f"data block {data_block} holds no Alpha-N "
                                         f"payload: {exc}")


def _finish(report: TagReport, cfg: AlphaNConfig, floor: FloorMap, args: argparse.Namespace, *,
            verb: str) -> int:
    """Print the outcome: the JSON object on stdout with --json, otherwise one line; the
    reason a tag is not an Alpha-N tag always goes to stderr as `error: ...` too."""
    uid = report.uid.hex().upper()
    if args.json:
        print(json.dumps(report.as_dict(floor)))
    if report.payload is None:
        untouched = "; nothing was written" if verb == "wrote" else ""
        print(f"error: tag {uid}: {report.error}{untouched}", file=sys.stderr)
        return exit_codes.NOT_ALPHA_N_TAG
    if not args.json:
        payload = report.payload
        code = f"code {payload.code} ({_role_name(payload)})" if payload.code else "no code"
        what = _describe(payload, floor)
        if verb == "wrote":
            text = f"wrote {what}, {code} to block {cfg.rfid.data_block}; read back OK"
        else:
            text = f"{what}, {code}"
        warning = _map_warning(payload, floor)
        if warning is not None:
            text += f" (warning: {warning})"
        print(f"tag {uid}: {text}")
    return exit_codes.OK


def _describe(payload: TagPayload, floor: FloorMap) -> str:
    """E.g. `node A`, or `corridor tag c0-1 between A and B` (when the map knows its corridor)."""
    if not payload.corridor:
        return f"node {payload.node_id}"
    corridor_tag = _known_corridor_tag(payload, floor)
    between = f" between {corridor_tag.a} and {corridor_tag.b}" if corridor_tag else ""
    return f"corridor tag {payload.node_id}{between}"


def _map_warning(payload: TagPayload, floor: FloorMap) -> str | None:
    """Why the tag does not fit this config's map, naming the fix when the id is the other
    kind (e.g. a corridor tag written before the corridor flag existed)."""
    if _in_map(payload, floor):
        return None
    tag_id = payload.node_id
    if not payload.corridor and floor.corridor_tag(tag_id) is not None:
        return (f"{tag_id!r} is a corridor tag of this config's map but the tag says node: "
                f"rewrite it with --tag {tag_id}")
    if payload.corridor and tag_id in floor:
        return (f"{tag_id!r} is a node of this config's map but the tag says corridor tag: "
                f"rewrite it with --node {tag_id}")
    kind = "corridor tag" if payload.corridor else "node"
    return f"{kind} {tag_id!r} is not in this config's map"


def _role_name(payload: TagPayload | None) -> str | None:
    """The Table 1 role of the payload's code (e.g. "source"); None without a code."""
    if payload is None or payload.code is None:
        return None
    return decode_code(payload.code).value
