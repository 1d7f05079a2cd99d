"""The control API's HTTP server: aiohttp on the daemon's own event loop, on the Unix socket
(api/listener.py), never on TCP.

Routes (docs/control-api.md for the JSON):

    GET  /                      the endpoints
    GET  /status                state, current mission and progress, pose, wheels, loop lag,
                                detector rate, recent faults
    GET  /missions              the queue: running, queued, recently finished
    GET  /missions/{ref}        one mission (its id, or its number in the run)
    POST /missions              submit a mission (a `[[missions]]` table as JSON) -> 201
    POST /missions/{ref}/cancel cancel a queued or the running mission
    POST /pause | /resume       hold / release the queue and the running mission
    POST /stop                  soft stop: motors off, the running mission cancelled, held

Every reply is JSON, errors too: `{"error": "...", "problems": [{"field", "message"}]}`;
400 a body that is not a JSON object, 404 an unknown mission or path, 405 a wrong method,
409 a conflict (cancelling a finished mission, a full queue), 413 a body over
MAX_BODY_BYTES, 422 a mission that does not validate (the field named). A refused request
changes nothing. Handlers only read and call the executor's queue methods: nothing here
blocks the loop, and the speed loop keeps its period while the API is used.

Who asked is logged for each command: the peer's uid and pid (SO_PEERCRED).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import os
import socket
import struct
import time
from collections import deque
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import structlog
from aiohttp import web

from alpha_n_daemon.api.listener import ControlSocket
from alpha_n_daemon.api.schemas import (
    API_VERSION,
    MAX_BODY_BYTES,
    BadRequest,
    mission_from_json,
    mission_view,
    missions_view,
    number,
    parse_json_object,
    pause_view,
    pose_view,
    queue_state,
)
from alpha_n_daemon.config import AlphaNConfig
from alpha_n_daemon.runtime.bus import Bus
from alpha_n_daemon.tasks.executor import PathExecutor, QueuedMission, QueueError

if TYPE_CHECKING:
    from alpha_n_daemon.tasks.camera import CameraTask
    from alpha_n_daemon.tasks.motor import SpeedLoop

log = structlog.get_logger("api")

#: how long a cancel or a stop waits for the running mission to end before it answers
#: (it ends at the executor's next control period)
SETTLE_WAIT_S = 5.0
#: how often the loop's lag and the detector's frame count are sampled
SAMPLE_PERIOD_S = 1.0
#: samples kept: the detector's rate over the last few seconds, the lag's recent maximum
SAMPLES_KEPT = 60
FPS_WINDOW = 5
#: the status's speed-loop period error is of this many recent periods
SPEED_LOOP_PERIODS = 1000
#: in-flight requests get this long when the daemon stops
SHUTDOWN_TIMEOUT_S = 1.0

ENDPOINTS = [
    "GET /status", "GET /missions", "GET /missions/{id}", "POST /missions",
    "POST /missions/{id}/cancel", "POST /pause", "POST /resume", "POST /stop",
]


@dataclass
class DaemonParts:
    """What the API reads and commands: handed over by the supervisor once its tasks are
    built."""

    cfg: AlphaNConfig
    bus: Bus
    executor: PathExecutor
    #: motors to zero at once (the supervisor's emergency_stop): the soft stop
    stop_motors: Callable[[str], bool]
    speed_loop: SpeedLoop | None = None
    camera: CameraTask | None = None
    virtual_time: bool = False


class Telemetry:
    """What the status shows as rates, sampled every SAMPLE_PERIOD_S on the loop: how late
    the sample's own sleep woke (the event loop's lag; 0 while the virtual clock jumps)
    and the detector's frames per second (of the loop's clock)."""

    def __init__(self, camera: CameraTask | None):
        self.camera = camera
        self.lag_s: deque[float] = deque(maxlen=SAMPLES_KEPT)
        self.frames: deque[tuple[float, int]] = deque(maxlen=FPS_WINDOW + 1)

    async def run(self) -> None:
        loop = asyncio.get_running_loop()
        while True:
            due = loop.time() + SAMPLE_PERIOD_S
            await asyncio.sleep(SAMPLE_PERIOD_S)
            now = loop.time()
            self.lag_s.append(max(0.0, now - due))
            if self.camera is not None:
                self.frames.append((now, self.camera.stats.frames))

    def detector_fps(self) -> float | None:
        if len(self.frames) < 2:
            return None
        (t0, f0), (t1, f1) = self.frames[0], self.frames[-1]
        return (f1 - f0) / (t1 - t0) if t1 > t0 else None


class ControlServer:
    """The API on `control`'s socket; `run` is the daemon's `control_api` task."""

    def __init__(self, control: ControlSocket, parts: DaemonParts):
        self.control = control
        self.parts = parts
        self.telemetry = Telemetry(parts.camera)
        self.started_wall = time.time()

    # ------------------------------------------------------------------ serving

    def app(self) -> web.Application:
        app = web.Application(client_max_size=MAX_BODY_BYTES, middlewares=[_json_errors])
        app.router.add_get("/", self._index)
        app.router.add_get("/status", self._status)
        app.router.add_get("/missions", self._missions)
        app.router.add_post("/missions", self._submit)
        app.router.add_get("/missions/{ref}", self._mission)
        app.router.add_post("/missions/{ref}/cancel", self._cancel)
        app.router.add_post("/pause", self._pause)
        app.router.add_post("/resume", self._resume)
        app.router.add_post("/stop", self._stop)
        return app

    async def run(self) -> None:
        runner = web.AppRunner(self.app(), handle_signals=False, access_log=None,
                               shutdown_timeout=SHUTDOWN_TIMEOUT_S, tcp_keepalive=False,
                               logger=_HTTP_LOG)
        await runner.setup()
        try:
            site = web.SockSite(runner, self.control.sock)
            await site.start()
            log.info("control_api_listening", path=str(self.control.path))
            await self.telemetry.run()
        finally:
            self.control.unlink()  # first: a new client hears "not running" at once
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(runner.cleanup(), 2 * SHUTDOWN_TIMEOUT_S)
            self.control.close()

    # ------------------------------------------------------------------ reading

    def _now(self) -> float:
        return asyncio.get_running_loop().time()

    async def _index(self, request: web.Request) -> web.Response:
        return _reply({"service": "alpha-n", "api_version": API_VERSION,
                       "endpoints": ENDPOINTS})

    async def _status(self, request: web.Request) -> web.Response:
        return _reply(self.status())

    def status(self) -> dict[str, Any]:
        p = self.parts
        executor, bus = p.executor, p.bus
        now = self._now()
        pose = bus.pose.value
        wheels = bus.wheel_states.value
        command = bus.wheel_commands.value
        camera = p.camera
        lag = self.telemetry.lag_s
        return {
            "api_version": API_VERSION, "pid": os.getpid(), "backend": p.cfg.runtime.backend,
            "virtual_time": p.virtual_time, "uptime_s": number(time.time() - self.started_wall),
            "clock_s": number(now),
            "state": queue_state(executor), "paused": pause_view(executor.paused),
            "mission": None if executor.current is None
            else mission_view(executor.current, executor, now, pose),
            "queue": {"queued": len(executor.queue),
                      "next": executor.queue[0].id if executor.queue else None},
            "pose": pose_view(pose), "last_node": executor.last_node,
            "wheels": None if wheels is None else {
                "left_rpm": number(wheels.left_rpm, 1), "right_rpm": number(wheels.right_rpm, 1),
                "left_duty": number(wheels.left_duty), "right_duty": number(wheels.right_duty),
                "target_left_rpm": None if command is None else number(command.left_rpm, 1),
                "target_right_rpm": None if command is None else number(command.right_rpm, 1),
                "age_s": number(now - wheels.t)},
            "loop_lag_ms": {"last": number(lag[-1] * 1e3) if lag else None,
                            "max_recent": number(max(lag) * 1e3) if lag else None,
                            "speed_loop": None if p.speed_loop is None
                            else _rounded(p.speed_loop.stats.summary_ms(
                                last=SPEED_LOOP_PERIODS))},
            "detector": None if camera is None else {
                "fps": number(self.telemetry.detector_fps(), 2),
                "latency_ms": number(camera.stats.last_latency_s * 1e3, 1),
                "frames": camera.stats.frames, "camera_failures": camera.stats.failures},
            "faults": [_clean(f) for f in executor.faults],
        }

    async def _missions(self, request: web.Request) -> web.Response:
        return _reply(missions_view(self.parts.executor, self._now(), self.parts.bus.pose.value))

    async def _mission(self, request: web.Request) -> web.Response:
        entry = self.parts.executor.find(request.match_info["ref"])
        return _reply({"mission": self._view(entry)})

    def _view(self, entry: QueuedMission) -> dict[str, Any]:
        return mission_view(entry, self.parts.executor, self._now(), self.parts.bus.pose.value)

    # ------------------------------------------------------------------ commands

    async def _submit(self, request: web.Request) -> web.Response:
        body = await _read_body(request)
        mission = mission_from_json(parse_json_object(body), self.parts.cfg.map)
        executor = self.parts.executor
        ahead = len(executor.queue) + (executor.current is not None)
        entry = executor.submit(mission)
        _audit(request, "submit", mission=entry.id, source=mission.source,
               destination=mission.destination)
        return _reply({"mission": self._view(entry), "ahead": ahead,
                       "queue_held": executor.paused is not None}, status=201,
                      headers={"Location": f"/missions/{entry.id}"})

    async def _cancel(self, request: web.Request) -> web.Response:
        executor = self.parts.executor
        entry = executor.find(request.match_info["ref"])
        was = entry.state
        executor.cancel(entry.id)
        _audit(request, "cancel", mission=entry.id, was=was)
        await _settled(entry)
        return _reply({"mission": self._view(entry), "was": was,
                       "queue_held": executor.paused is not None,
                       "paused": pause_view(executor.paused)})

    async def _pause(self, request: web.Request) -> web.Response:
        executor = self.parts.executor
        changed = executor.pause()
        _audit(request, "pause", changed=changed)
        return self._queue_reply(changed)

    async def _resume(self, request: web.Request) -> web.Response:
        changed = self.parts.executor.resume()
        _audit(request, "resume", changed=changed)
        return self._queue_reply(changed)

    async def _stop(self, request: web.Request) -> web.Response:
        self.parts.stop_motors("soft stop (control API)")
        entry = self.parts.executor.stop()
        _audit(request, "stop", mission=None if entry is None else entry.id)
        if entry is not None:
            await _settled(entry)
        reply = self._queue_doc(True)
        reply["stopped"] = None if entry is None else self._view(entry)
        return _reply(reply)

    def _queue_doc(self, changed: bool) -> dict[str, Any]:
        executor = self.parts.executor
        current = executor.current
        return {"state": queue_state(executor), "changed": changed,
                "paused": pause_view(executor.paused),
                "mission": None if current is None else current.id,
                "queued": len(executor.queue)}

    def _queue_reply(self, changed: bool) -> web.Response:
        return _reply(self._queue_doc(changed))


# ---------------------------------------------------------------------- plumbing


class _OneLine(logging.Handler):
    """aiohttp's own complaints (a malformed request: a traceback and the bytes received)
    as one line of the daemon's log."""

    def emit(self, record: logging.LogRecord) -> None:
        error = record.exc_info[1] if record.exc_info else None
        text = " ".join((str(error) if error is not None else record.getMessage()).split())
        kind = f"{type(error).__name__}: " if error is not None else ""
        log.warning("api_bad_http", error=(kind + text)[:200])


_HTTP_LOG = logging.getLogger("alpha_n_daemon.api.http")
_HTTP_LOG.propagate = False
_HTTP_LOG.addHandler(_OneLine())


async def _settled(entry: QueuedMission) -> None:
    """Wait (a little) for a cancelled mission to end: the reply then says `cancelled`."""
    with contextlib.suppress(TimeoutError):
        await asyncio.wait_for(entry.done.wait(), SETTLE_WAIT_S)


async def _read_body(request: web.Request) -> bytes:
    if request.content_length is not None and request.content_length > MAX_BODY_BYTES:
        raise _too_large()
    try:
        return await request.read()
    except web.HTTPRequestEntityTooLarge:  # a chunked body: counted as it came
        raise _too_large() from None


def _too_large() -> BadRequest:
    return BadRequest(413, f"the body is larger than {MAX_BODY_BYTES} bytes (a mission is "
                           "a small JSON object)")


Handler = Callable[[web.Request], Awaitable[web.StreamResponse]]


@web.middleware
async def _json_errors(request: web.Request, handler: Handler) -> web.StreamResponse:
    """Every error a JSON object with one line in `error`; nothing half done."""
    try:
        return await handler(request)
    except BadRequest as exc:
        return _reply(exc.body(), status=exc.status)
    except QueueError as exc:
        return _reply({"error": str(exc)}, status=404 if exc.kind == "not_found" else 409)
    except web.HTTPException as exc:  # aiohttp's own: no such route, wrong method, ...
        if exc.status < 400:
            raise
        headers = {}
        if isinstance(exc, web.HTTPMethodNotAllowed):
            headers["Allow"] = ", ".join(sorted(exc.allowed_methods))
            error = (f"{request.method} is not allowed on {request.path} (allowed: "
                     f"{headers['Allow']})")
        elif isinstance(exc, web.HTTPNotFound):
            error = f"no such endpoint: {request.method} {request.path}"
        else:
            error = exc.reason
        return _reply({"error": error}, status=exc.status, headers=headers)
    except Exception as exc:  # noqa: BLE001 - a bug here must not end the daemon
        log.error("api_error", method=request.method, path=request.path,
                  error=f"{type(exc).__name__}: {exc}")
        return _reply({"error": f"internal error: {type(exc).__name__}"}, status=500)


def _reply(doc: dict[str, Any], status: int = 200,
           headers: dict[str, str] | None = None) -> web.Response:
    return web.Response(text=json.dumps(doc, allow_nan=False) + "\n", status=status,
                        content_type="application/json", headers=headers)


def _audit(request: web.Request, command: str, **fields: Any) -> None:
    """Log a command with who sent it (the peer's uid and pid, from the kernel)."""
    log.info("api_command", command=command, **_peer(request), **fields)


def _peer(request: web.Request) -> dict[str, int]:
    sock = request.transport.get_extra_info("socket") if request.transport else None
    if sock is None or not hasattr(socket, "SO_PEERCRED"):
        return {}
    try:
        pid, uid, gid = struct.unpack("3i", sock.getsockopt(
            socket.SOL_SOCKET, socket.SO_PEERCRED, struct.calcsize("3i")))
    except OSError:
        return {}
    return {"peer_uid": uid, "peer_pid": pid}


def _rounded(summary: dict[str, float]) -> dict[str, float | None]:
    return {k: v if isinstance(v, int) else number(v) for k, v in summary.items()}


def _clean(value: Any) -> Any:
    """A fault's fields as JSON can carry them: NaN and infinities as null, tuples and sets
    as lists, numpy scalars as numbers, anything else as its text."""
    if isinstance(value, dict):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, set, frozenset)):
        return [_clean(v) for v in value]
    if isinstance(value, bool) or value is None or isinstance(value, (int, str)):
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    item = getattr(value, "item", None)
    if callable(item):
        return _clean(item())
    return str(value)
