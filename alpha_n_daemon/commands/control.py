"""The operator's commands, clients of the running daemon's control API (api/client.py):
`alpha-n status [--watch] [--json]`, `submit --from A --to F [--wait S] [--no-return]`,
`missions`, `cancel ID`, `pause`, `resume`, `stop`.

The socket: `--socket PATH`, else the `[runtime] control_socket` of `--config FILE`, else
the service's (/run/alpha-n/control.sock) when it is there, else this user's default
(api/paths.py). A daemon that is not running, or a socket this user may not use, is one
line on stderr and its own exit code (exit_codes.NOT_RUNNING, NO_ACCESS); a request the
daemon refuses (an unknown node, an unknown mission) is its one-line error, exit 2.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from datetime import datetime
from pathlib import Path
from typing import Any

from alpha_n_daemon import exit_codes
from alpha_n_daemon.api.client import ClientError, ControlClient
from alpha_n_daemon.api.paths import client_socket_path, control_socket_path
from alpha_n_daemon.commands import CommandError, load_config_or_exit

#: `status --watch`: seconds between two looks; `submit --follow`: between two polls
WATCH_INTERVAL_S = 1.0
FOLLOW_POLL_S = 0.25


def register(sub: argparse._SubParsersAction) -> None:
    status = _client_parser(sub, "status", "the running daemon's state: mission, pose, "
                            "wheels, loop lag, detector, recent faults")
    status.add_argument("--json", action="store_true", help="the API's JSON (one object a "
                        "line with --watch)")
    status.add_argument("--watch", action="store_true", help="look again every --interval "
                        "seconds until Ctrl-C")
    status.add_argument("--interval", type=_positive, default=WATCH_INTERVAL_S, metavar="S",
                        help=f"--watch: seconds between looks (default {WATCH_INTERVAL_S:g})")
    status.set_defaults(handler=status_command)

    submit = _client_parser(sub, "submit", "give the daemon a delivery: queued behind the "
                            "missions it has")
    submit.add_argument("--from", dest="source", required=True, metavar="NODE",
                        help="the source (where the robot takes the item)")
    submit.add_argument("--to", dest="destination", required=True, metavar="NODE",
                        help="the destination")
    submit.add_argument("--wait", dest="wait_s", type=float, default=None, metavar="S",
                        help="seconds to wait at the destination (default: 120, as in "
                             "[[missions]])")
    submit.add_argument("--no-return", action="store_true",
                        help="stay at the destination (no backtrack to the source)")
    submit.add_argument("--heading", choices=["N", "E", "S", "W"], default=None,
                        help="the robot's heading at the start (default: facing the first "
                             "corridor)")
    submit.add_argument("--follow", action="store_true",
                        help="wait for the mission to end: exit 0 if it completed, "
                             f"{exit_codes.MISSION_FAILED} if it failed or was cancelled")
    submit.add_argument("--timeout", type=_positive, default=None, metavar="S",
                        help=f"--follow: give up after S seconds (exit "
                             f"{exit_codes.WAIT_TIMEOUT})")
    submit.add_argument("--json", action="store_true", help="the API's JSON reply (with "
                        "--follow: the mission as it ended)")
    submit.set_defaults(handler=submit_command)

    missions = _client_parser(sub, "missions", "the mission queue: running, queued, "
                              "recently finished")
    missions.add_argument("--json", action="store_true", help="the API's JSON")
    missions.set_defaults(handler=missions_command)

    cancel = _client_parser(sub, "cancel", "cancel a queued mission, or the running one "
                            "(the robot stops where it stands; the queue is held)")
    cancel.add_argument("mission", metavar="ID", help="the mission's id, or its number in "
                        "the run (the id's first part)")
    cancel.add_argument("--json", action="store_true", help="the API's JSON reply")
    cancel.set_defaults(handler=cancel_command)

    for name, what in (("pause", "hold the queue; the running mission stops where it stands "
                                 "until resume"),
                       ("resume", "go on after a pause, a cancel of the running mission or "
                                  "a stop"),
                       ("stop", "soft stop: motors off, the running mission cancelled, the "
                                "queue held until resume")):
        parser = _client_parser(sub, name, what)
        parser.add_argument("--json", action="store_true", help="the API's JSON reply")
        parser.set_defaults(handler=queue_command, action=name)


def _client_parser(sub: argparse._SubParsersAction, name: str, what: str
                   ) -> argparse.ArgumentParser:
    parser = sub.add_parser(name, help=what, description=f"{what[0].upper()}{what[1:]} "
                            "(a client of the daemon's control API, docs/control-api.md).")
    parser.add_argument("--socket", metavar="PATH", default=None,
                        help="the daemon's control socket (default: the config's, else "
                             "/run/alpha-n/control.sock when there, else this user's)")
    parser.add_argument("--config", "-c", metavar="FILE", default=None,
                        help="the daemon's config: its [runtime] control_socket")
    return parser


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a positive number of seconds: {text!r}")
    return value


def _client(args: argparse.Namespace) -> ControlClient:
    if args.socket is not None:
        if not args.socket.strip():
            raise CommandError("--socket: the path is empty")
        return ControlClient(Path(args.socket).expanduser())
    if args.config is not None:
        runtime = load_config_or_exit(args.config).runtime
        return ControlClient(control_socket_path(runtime.control_socket, runtime.backend))
    return ControlClient(client_socket_path())


def _ask(call: Any, *args: Any) -> dict[str, Any]:
    """One API call; its failure as a CommandError (one line, the client's exit code)."""
    try:
        return call(*args)
    except ClientError as exc:
        raise CommandError(str(exc), exc.code) from None


def _print_json(doc: Any) -> None:
    print(json.dumps(doc, indent=2))


# ---------------------------------------------------------------------- the commands


def status_command(args: argparse.Namespace) -> int:
    client = _client(args)
    while True:
        doc = _ask(client.status)
        if args.json:
            print(json.dumps(doc) if args.watch else json.dumps(doc, indent=2), flush=True)
        else:
            if args.watch and sys.stdout.isatty():
                print("\033[H\033[J", end="")  # clear the terminal: one screen per look
            print(format_status(doc), flush=True)
        if not args.watch:
            return exit_codes.OK
        time.sleep(args.interval)
        if not sys.stdout.isatty() and not args.json:
            print()


def submit_command(args: argparse.Namespace) -> int:
    client = _client(args)
    mission: dict[str, Any] = {"source": args.source, "destination": args.destination,
                               "return_to_source": not args.no_return}
    if args.wait_s is not None:
        mission["wait_s"] = args.wait_s
    if args.heading is not None:
        mission["start_heading"] = args.heading
    reply = _ask(client.submit, mission)
    entry = reply["mission"]
    if args.json:
        if not args.follow:  # (following: the mission as it ended, one document)
            _print_json(reply)
    else:
        line = (f"queued {entry['id']}: {_route(entry)}; "
                f"{reply['ahead']} ahead of it")
        if reply.get("queue_held"):
            line += "; the queue is held: `alpha-n resume` starts it"
        print(line, flush=True)
    if not args.follow:
        return exit_codes.OK
    return _follow(client, entry["id"], args.timeout, quiet=args.json)


def _follow(client: ControlClient, mission_id: str, timeout: float | None, quiet: bool) -> int:
    deadline = None if timeout is None else time.monotonic() + timeout
    seen = None
    while True:
        entry = _ask(client.mission, mission_id)
        state = (entry["state"], (entry.get("progress") or {}).get("phase"))
        if state != seen and not quiet:
            print(f"{mission_id}: {state[0]}" + (f" ({state[1]})" if state[1] else ""),
                  flush=True)
        seen = state
        if entry["state"] in ("completed", "failed", "cancelled"):
            if quiet:
                _print_json({"mission": entry})
            elif entry.get("failure"):
                print(f"{mission_id}: {entry['failure']}")
            return exit_codes.OK if entry["state"] == "completed" else exit_codes.MISSION_FAILED
        if deadline is not None and time.monotonic() >= deadline:
            print(f"error: {mission_id} is still {entry['state']} after {timeout:g} s",
                  file=sys.stderr)
            return exit_codes.WAIT_TIMEOUT
        time.sleep(FOLLOW_POLL_S)


def missions_command(args: argparse.Namespace) -> int:
    doc = _ask(_client(args).missions)
    if args.json:
        _print_json(doc)
    else:
        print(format_missions(doc))
    return exit_codes.OK


def cancel_command(args: argparse.Namespace) -> int:
    reply = _ask(_client(args).cancel, args.mission)
    if args.json:
        _print_json(reply)
        return exit_codes.OK
    entry = reply["mission"]
    line = f"cancelled {entry['id']}: {_route(entry)}"
    if reply["was"] == "running":
        line += (" (was running: the robot stopped where it stands"
                 if entry["state"] == "cancelled" else
                 " (was running: it stops at its next control period")
        line += "; the queue is held: `alpha-n resume` goes on)"
    else:
        line += " (it had not started)"
    print(line)
    return exit_codes.OK


def queue_command(args: argparse.Namespace) -> int:
    client = _client(args)
    reply = _ask(getattr(client, args.action))
    if args.json:
        _print_json(reply)
        return exit_codes.OK
    paused = reply.get("paused") or {}
    if args.action == "pause":
        print("paused: the robot holds where it stands; `alpha-n resume` goes on"
              if reply["changed"] else f"already held (by {paused.get('by')}): "
              f"{paused.get('reason')}")
    elif args.action == "resume":
        print(f"resumed ({reply['state']}, {reply['queued']} queued)" if reply["changed"]
              else "not held: nothing to resume")
    else:
        stopped = reply.get("stopped")
        print("soft stop: motors off"
              + (f", mission {stopped['id']} cancelled where it stood" if stopped else "")
              + "; the queue is held: `alpha-n resume` goes on")
    return exit_codes.OK


# ---------------------------------------------------------------------- text


def _route(entry: dict[str, Any]) -> str:
    way = f"{entry['source']} -> {entry['destination']}"
    extras = [f"wait {entry['wait_s']:g} s"]
    extras.append(f"back to {entry['source']}" if entry["return_to_source"] else "no return")
    if entry.get("start_heading"):
        extras.append(f"heading {entry['start_heading']}")
    return f"{way} ({', '.join(extras)})"


def _clock(wall: float | None) -> str:
    return "-" if wall is None else datetime.fromtimestamp(wall).strftime("%H:%M:%S")


def _f(value: Any, unit: str = "", digits: int = 2) -> str:
    return "?" if value is None else f"{value:.{digits}f}{unit}"


def format_status(doc: dict[str, Any]) -> str:
    mission = doc.get("mission")
    paused = doc.get("paused")
    head = f"alpha-n ({doc['backend']}{', virtual time' if doc.get('virtual_time') else ''}" \
           f", pid {doc['pid']}): {doc['state']}"
    if paused:
        head += f" (by {paused['by']}: {paused['reason']})"
    lines = [head]
    if mission is not None:
        progress = mission.get("progress") or {}
        lines.append(f"  mission  {mission['id']}: {_route(mission)}, "
                     f"{progress.get('phase')}, {_f(progress.get('distance_m'), ' m', 1)} in "
                     f"{_f(progress.get('elapsed_s'), ' s', 0)}, visited "
                     f"{' '.join(progress.get('visited') or []) or '-'}")
    queue = doc["queue"]
    lines.append(f"  queue    {queue['queued']} queued"
                 + (f", next {queue['next']}" if queue["next"] else ""))
    pose = doc.get("pose")
    if pose is not None:
        lines.append(f"  pose     x {_f(pose['x_m'], ' m')}, y {_f(pose['y_m'], ' m')}, "
                     f"heading {_f(pose['heading_deg'], ' deg', 1)}; sigma "
                     f"{_f(pose['sigma_m'], ' m', 3)}, {_f(pose['sigma_heading_deg'], ' deg', 1)}"
                     f"{' (ambiguous)' if pose.get('ambiguous') else ''}; last node "
                     f"{doc.get('last_node') or '-'}")
    wheels = doc.get("wheels")
    if wheels is not None:
        lines.append(f"  wheels   left {_f(wheels['left_rpm'], '', 1)} RPM, right "
                     f"{_f(wheels['right_rpm'], '', 1)} RPM (target "
                     f"{_f(wheels['target_left_rpm'], '', 0)} / "
                     f"{_f(wheels['target_right_rpm'], '', 0)})")
    lag = doc.get("loop_lag_ms") or {}
    speed = lag.get("speed_loop") or {}
    lines.append(f"  loop     lag {_f(lag.get('last'), ' ms', 1)} (recent max "
                 f"{_f(lag.get('max_recent'), ' ms', 1)}); speed loop period error p99 "
                 f"{_f(speed.get('p99_ms'), ' ms', 2)}, {speed.get('overruns', 0)} overruns")
    detector = doc.get("detector")
    if detector is not None:
        lines.append(f"  detector {_f(detector['fps'], ' fps', 1)}, "
                     f"{_f(detector['latency_ms'], ' ms', 0)} per frame, "
                     f"{detector['camera_failures']} camera failures")
    faults = doc.get("faults") or []
    lines.append(f"  faults   {len(faults)} recent" + (":" if faults else ""))
    for fault in faults[-5:]:
        what = fault.get("message") or fault.get("event")
        fields = fault.get("fields") or {}
        detail = ", ".join(f"{k}={v}" for k, v in list(fields.items())[:3])
        lines.append(f"    {_clock(fault.get('wall'))} {fault['level']:<7} {what}"
                     + (f" ({detail})" if detail else ""))
    return "\n".join(lines)


def format_missions(doc: dict[str, Any]) -> str:
    paused = doc.get("paused")
    lines = [f"queue: {doc['state']}" + (f" (by {paused['by']}: {paused['reason']})"
                                         if paused else "")]
    rows: list[tuple[str, dict[str, Any]]] = []
    rows += [("finished", e) for e in doc["finished"]]
    if doc.get("running"):
        rows.append(("running", doc["running"]))
    rows += [("queued", e) for e in doc["queued"]]
    if not rows:
        lines.append("  no missions yet")
    for kind, entry in rows:
        state = entry["state"]
        if kind == "running":
            progress = entry.get("progress") or {}
            state += f", {progress.get('phase')}"
            if progress.get("cancelling"):
                state += ", cancelling"
        elif kind == "finished" and entry.get("failure"):
            state += f": {entry['failure']}"
        lines.append(f"  {entry['id']:<15} {entry['origin']:<9} {_route(entry)}  {state}")
    hidden = doc.get("finished_total", 0) - len(doc["finished"])
    if hidden > 0:
        lines.insert(1, f"  ({hidden} older finished missions not shown)")
    return "\n".join(lines)
