"""The JSON the control API reads and writes (docs/control-api.md has every shape).

A submitted mission is validated exactly as a `[[missions]]` table of the config is
(config.check_mission: the same pydantic model, strict types and ranges, unknown keys
refused, its nodes on the map, a route there and back); each problem names its field.
Replies are plain JSON objects built here from the daemon's state; times are Unix wall
seconds (`*_wall`) or seconds on the daemon's clock (virtual seconds in simulation).
"""

from __future__ import annotations

import json
import math
from typing import Any

from alpha_n_daemon.config import ConfigError, MissionConfig, check_mission
from alpha_n_daemon.map_config import MapConfig
from alpha_n_daemon.messages import Pose
from alpha_n_daemon.tasks.executor import PathExecutor, Pause, QueuedMission

#: the largest request body read (a mission is a few hundred bytes)
MAX_BODY_BYTES = 16 * 1024
#: finished missions listed by GET /missions (the newest)
FINISHED_LISTED = 20
API_VERSION = 1


class BadRequest(Exception):
    """A request the API refuses: the HTTP status, a one-line error, and per-field
    problems ({"field", "message"}) where there are any."""

    def __init__(self, status: int, error: str, problems: list[dict[str, str]] | None = None):
        super().__init__(error)
        self.status = status
        self.error = error
        self.problems = problems or []

    def body(self) -> dict[str, Any]:
        doc: dict[str, Any] = {"error": self.error}
        if self.problems:
            doc["problems"] = self.problems
        return doc


def parse_json_object(data: bytes) -> dict[str, Any]:
    """The body as a JSON object, or BadRequest 400 (not UTF-8, not JSON, not an object)."""
    try:
        doc = json.loads(data.decode("utf-8"))
    except UnicodeDecodeError:
        raise BadRequest(400, "the body is not UTF-8 text (JSON expected)") from None
    except json.JSONDecodeError as exc:
        raise BadRequest(400, f"the body is not valid JSON: {exc}") from None
    except RecursionError:
        raise BadRequest(400, "the body's JSON is nested too deeply") from None
    if not isinstance(doc, dict):
        raise BadRequest(400, f"the body must be a JSON object (a mission), not "
                              f"{_json_kind(doc)}")
    return doc


def mission_from_json(doc: dict[str, Any], map_cfg: MapConfig) -> MissionConfig:
    """A submitted mission, validated as `[[missions]]` is; BadRequest 422 naming each
    field that is wrong."""
    try:
        return check_mission(doc, map_cfg)
    except ConfigError as exc:
        problems = [{"field": p.where, "message": p.what} for p in exc.problems]
        summary = "; ".join(f"{p['field']}: {p['message']}" for p in problems)
        raise BadRequest(422, f"invalid mission: {summary}", problems) from None


def _json_kind(value: object) -> str:
    if isinstance(value, list):
        return "an array"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, bool) or value is None:
        return json.dumps(value)
    return "a number"


# ------------------------------------------------------------------------- replies


def number(value: float | None, digits: int = 3) -> float | None:
    """A number for JSON: rounded, and null where it is not finite (JSON has no NaN)."""
    if value is None or not math.isfinite(value):
        return None
    return round(float(value), digits)


def mission_view(entry: QueuedMission, executor: PathExecutor, now: float,
                 pose: Pose | None) -> dict[str, Any]:
    """One mission of the queue; the running one with its progress."""
    m = entry.mission
    result = entry.result
    view: dict[str, Any] = {
        "id": entry.id, "number": entry.position + 1, "origin": entry.origin,
        "state": entry.state, "source": m.source, "destination": m.destination,
        "wait_s": m.wait_s, "return_to_source": m.return_to_source,
        "start_heading": m.start_heading, "queued_wall": number(entry.queued_wall),
        "started_wall": number(entry.started_wall), "finished_wall": number(entry.finished_wall),
        "status": None if result is None or entry.state in ("queued", "running")
        else result.status,
        "failure": None if result is None else result.failure,
    }
    if entry.state == "running":
        machine = executor.machine
        progress: dict[str, Any] = {
            "phase": machine.phase if machine is not None else None,
            "paused": executor.paused is not None,
            "cancelling": entry.cancel_reason is not None,
            "elapsed_s": number(now - entry.started_t) if entry.started_t is not None else None,
            "distance_m": number(pose.travelled_m - entry.start_distance_m)
            if pose is not None else None,
        }
        if result is not None:
            progress.update(route=list(result.route), return_route=list(result.return_route),
                            visited=list(result.visited),
                            tags_missed=list(result.tags_missed),
                            relocations=len(result.relocation_scans))
        view["progress"] = progress
    elif entry.finished and result is not None:
        view["sim_time_s"] = result.sim_time_s
        view["distance_m"] = result.distance_m
        view["visited"] = list(result.visited)
    return view


def pause_view(paused: Pause | None) -> dict[str, Any] | None:
    if paused is None:
        return None
    return {"by": paused.by, "reason": paused.reason, "since_wall": number(paused.since_wall)}


def queue_state(executor: PathExecutor) -> str:
    """`paused` (the queue is held), `running` (a mission is driven) or `idle`."""
    if executor.paused is not None:
        return "paused"
    return "running" if executor.current is not None else "idle"


def missions_view(executor: PathExecutor, now: float, pose: Pose | None) -> dict[str, Any]:
    finished = [e for e in executor.missions if e.finished]
    return {
        "state": queue_state(executor),
        "paused": pause_view(executor.paused),
        "running": None if executor.current is None
        else mission_view(executor.current, executor, now, pose),
        "queued": [mission_view(e, executor, now, pose) for e in executor.queue],
        "finished": [mission_view(e, executor, now, pose)
                     for e in finished[-FINISHED_LISTED:]],
        "finished_total": len(finished),
    }


def pose_view(pose: Pose | None) -> dict[str, Any] | None:
    if pose is None:
        return None
    return {"x_m": number(pose.x), "y_m": number(pose.y),
            "heading_deg": number(math.degrees(pose.theta), 2),
            "sigma_m": number(pose.sigma_max(), 4),
            "sigma_heading_deg": number(math.degrees(pose.sigma_theta), 3),
            "ambiguous": pose.rival is not None, "t": number(pose.t),
            "travelled_m": number(pose.travelled_m)}
