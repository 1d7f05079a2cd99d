"""Where a mission went, recorded as it runs, for the report and `alpha-n plot-run`.

The executor feeds a `MissionTrack` once per control period (the estimated pose, the tag
reads, the mission machine's events) and, in simulation, the true position at the instants
it keeps. What it keeps is small:

- the estimated position and its standard deviation, decimated: a sample once the robot
  has driven `TRACK_EVERY_M` *and* `TRACK_EVERY_S` has passed since the last one (the
  sparser of the two; nothing while it stands still), plus the first and the last pose.
  At cruise speed that is one sample per 0.5 s: a 10-minute mission of driving, about
  1,200 samples, some 50 kB in the report;
- each tag read (id, when, where the estimate was), each tag counted missed;
- each relocation scan: where the miss was noticed, the region searched (centre, axis,
  half-extents), where the robot was when it found a tag or gave up.

Times are seconds since the mission started; positions are in the map's world frame
(x east, y north, metres).
"""

from __future__ import annotations

from typing import Any

from alpha_n_daemon.messages import NodeObservation, Pose
from alpha_n_daemon.mission_report import MissionResult

#: a trajectory sample at most this often ...
TRACK_EVERY_S = 0.5
#: ... and only after the robot has driven this far (odometry) since the last one
TRACK_EVERY_M = 0.05
#: the same tag read again within this much driving is the same pass (resting on it)
SAME_PASS_M = 0.3


def _r(value: float, digits: int = 3) -> float:
    return round(float(value), digits)


def _xy(pose: Pose) -> list[float]:
    return [_r(pose.x), _r(pose.y)]


class MissionTrack:
    def __init__(self, start_t: float):
        self.start_t = start_t
        self._t: list[float] = []
        self._x: list[float] = []
        self._y: list[float] = []
        self._sigma: list[float] = []
        self._true: list[tuple[float, float] | None] = []
        self._last: tuple[float, float] | None = None  # (time, odometry distance) kept last
        self._last_read: tuple[str, float] | None = None  # (tag, odometry distance)
        self.tag_reads: list[dict[str, Any]] = []
        self.tag_misses: list[dict[str, Any]] = []
        self.relocation_areas: list[dict[str, Any]] = []
        self._scan: dict[str, Any] | None = None  # the relocation under way

    # ------------------------------------------------------------------ trajectory

    def due(self, now: float, pose: Pose) -> bool:
        """Whether the pose of this period is kept (ask the truth only then)."""
        if self._last is None:
            return True
        t, travelled = self._last
        return now - t >= TRACK_EVERY_S and abs(pose.travelled_m - travelled) >= TRACK_EVERY_M

    def add(self, now: float, pose: Pose, truth: tuple[float, float] | None) -> None:
        self._last = (now, pose.travelled_m)
        self._t.append(_r(now - self.start_t, 2))
        self._x.append(_r(pose.x))
        self._y.append(_r(pose.y))
        self._sigma.append(_r(pose.sigma_max(), 4))
        self._true.append(truth)

    def trajectory(self) -> dict[str, Any]:
        out: dict[str, Any] = {"every_s": TRACK_EVERY_S, "every_m": TRACK_EVERY_M,
                               "t": self._t, "x": self._x, "y": self._y,
                               "sigma_m": self._sigma}
        if self._true and all(p is not None for p in self._true):  # simulation
            out["true_x"] = [_r(p[0]) for p in self._true if p is not None]
            out["true_y"] = [_r(p[1]) for p in self._true if p is not None]
        return out

    # ------------------------------------------------------------------ tags and scans

    def observed(self, obs: NodeObservation, pose: Pose) -> None:
        """A tag read reached the executor (`pose`: the estimate it steps on)."""
        tag = obs.tag.node_id
        last = self._last_read
        if last is not None and last[0] == tag and pose.travelled_m - last[1] < SAME_PASS_M:
            return  # resting on it: the reader publishes it again and again
        self._last_read = (tag, pose.travelled_m)
        self.tag_reads.append({"tag": tag, "t": _r(obs.tag.t - self.start_t, 2),
                               "x": _r(pose.x), "y": _r(pose.y)})

    def event(self, name: str, fields: dict[str, Any], now: float, pose: Pose) -> None:
        """One of the mission machine's events (the ones about tags and relocation count)."""
        t = _r(now - self.start_t, 2)
        if name in ("tag_missed", "corridor_tag_missed"):
            node = name == "tag_missed"
            tag = fields.get("node" if node else "tag")
            self.tag_misses.append({"tag": tag, "kind": "node" if node else "corridor",
                                    "t": t, "x": _r(pose.x), "y": _r(pose.y),
                                    "sigma_m": fields.get("sigma_m")})
            if node or fields.get("searching"):  # a relocation starts (a node's always)
                self._close_scan(None, t, pose)
                self._scan = {"missed": tag, "t": t, "start": _xy(pose), "centre": None,
                              "axis_deg": None, "region_m": None, "sweep_start": None}
        elif name == "resume_search":  # after a restart: where is it? (runtime/resume.py)
            self._close_scan(None, t, pose)
            self._scan = {"missed": fields.get("around"), "t": t, "start": _xy(pose),
                          "centre": None, "axis_deg": None, "region_m": None,
                          "sweep_start": None, "resume": True}
        elif name == "relocation_started" and self._scan is not None:
            self._scan.update(centre=fields.get("centre"), region_m=fields.get("region_m"),
                              axis_deg=fields.get("axis_deg"), sweep_start=_xy(pose))
        elif name == "relocated":
            self._close_scan(fields.get("node"), t, pose)
        elif name == "relocation_failed":
            self._close_scan(None, t, pose)

    def _close_scan(self, found: str | None, t: float, pose: Pose) -> None:
        scan, self._scan = self._scan, None
        if scan is not None:
            scan.update(found=found, end_t=t, end=_xy(pose))
            self.relocation_areas.append(scan)

    # ------------------------------------------------------------------ the report

    def finish(self, result: MissionResult, now: float, pose: Pose | None,
               truth: tuple[float, float] | None) -> None:
        """The mission is over (or stopped): the last pose, then everything into `result`."""
        if pose is not None:
            if self._last is None or self._last[0] < now:
                self.add(now, pose, truth)
            self._close_scan(None, _r(now - self.start_t, 2), pose)  # stopped mid-scan
        result.trajectory = self.trajectory()
        result.tag_reads = self.tag_reads
        result.tag_misses = self.tag_misses
        result.relocation_areas = self.relocation_areas
