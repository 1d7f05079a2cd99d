"""Obstacle avoidance while driving a corridor: the glue between obstacle reports, the local
obstacle memory and the DWA + APF local planner (navigation/), kept out of the executor.

Each camera report's sightings (bearing and ground distance from the camera) are projected
into the map frame with the pose, remembered for a while (and forgotten when the camera
looks at the place and sees it free), and while any remembered obstacle stands in the
corridor ahead the local planner drives: toward a waypoint on the corridor's centre line
beyond the last obstacle in the way. When nothing is in the way any more the executor goes
back to plain grid driving, which steers the robot back onto the centre line.

Before that, a person walking towards the robot along the corridor is given way to
(`head_on.py`, on the velocity tracks of `obstacle_tracks.py`): the robot pulls over, or
backs off, waits, and rejoins the centre line; its commands then come from there, with
status RECOVERING and a reason starting "yield". A person predicted to have walked past,
out of the camera's view, is set aside (not fed to the planner) until seen again: the
memory would otherwise leave them frozen beside the robot.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from alpha_n_daemon.config import AlphaNConfig
from alpha_n_daemon.driving.follower import Segment
from alpha_n_daemon.driving.head_on import HeadOnYield, YieldParams
from alpha_n_daemon.driving.obstacle_tracks import ObstacleTracker, in_corridor
from alpha_n_daemon.messages import ObstacleReport, Pose
from alpha_n_daemon.navigation import (
    FreeSpace,
    LocalPlanner,
    ObstacleMemory,
    PlannerOutput,
    PlannerStatus,
)
from alpha_n_daemon.navigation.geometry import free_space_from_floor_map
from alpha_n_daemon.planning import FloorMap

#: how far past the last obstacle in the way the planner's waypoint lies
WAYPOINT_BEYOND_M = 1.0
#: extra lateral reach when deciding what is in the way (odometry and sighting noise)
IN_THE_WAY_SLACK_M = 0.05
#: remembered obstacles this close to the robot (surface) are held while out of view
HOLD_WITHIN_M = 0.8
#: the planner output's reason while giving way to an oncoming person
YIELD_REASON = "yield"


class ObstacleAvoider:
    def __init__(self, cfg: AlphaNConfig, floor_map: FloorMap):
        self.cfg = cfg
        self.planner = LocalPlanner(cfg.avoidance)
        self.memory = ObstacleMemory(cfg.avoidance.memory)
        self.free_space: FreeSpace = free_space_from_floor_map(floor_map)
        self.fov = math.radians(cfg.camera.hfov_deg)
        #: how far the camera reports obstacles: `[camera] max_range_m`, the range both
        #: detectors (ground truth and model) cut their sightings at. A remembered obstacle
        #: beyond it is out of view, not "seen free".
        self.sensor_range_m = cfg.camera.max_range_m
        self.camera_forward = cfg.camera.forward_offset_m
        self.lookahead = cfg.avoidance.commit_lookahead_m
        self._last_report_t: float | None = None
        self._waypoint_along: float | None = None  # sticky while avoiding
        self.min_clearance_m = math.inf  # to any remembered obstacle, while avoiding
        self.tracker = ObstacleTracker()
        robot = cfg.robot
        self.give_way = HeadOnYield(YieldParams(robot.radius_m, robot.cruise_speed_mps,
                                                robot.max_accel_mps2, robot.turn_rate_rps))
        self._events: list[tuple[str, dict[str, Any]]] = []
        self._yield_since: float | None = None

    @property
    def active(self) -> bool:
        return self._waypoint_along is not None

    def observe(self, report: ObstacleReport, pose: Pose) -> None:
        """Fold a new camera report into the obstacle memory (each report once)."""
        if report.t == self._last_report_t:
            return
        self._last_report_t = report.t
        cx = pose.x + self.camera_forward * math.cos(pose.theta)
        cy = pose.y + self.camera_forward * math.sin(pose.theta)
        seen = []
        for s in report.sightings:
            radius = max(0.05, 0.5 * s.width_m)
            heading = pose.theta + s.bearing_rad
            reach = s.distance_m + radius  # the sighting's distance is to its near edge
            x, y = cx + reach * math.cos(heading), cy + reach * math.sin(heading)
            self.memory.add((x, y), radius, report.frame_captured_at, source=s.cls)
            seen.append((x, y, radius))
        self.memory.clear_in_view((cx, cy, pose.theta), self.fov, self.sensor_range_m,
                                  report.frame_captured_at,
                                  np.array(seen) if seen else None)
        self._hold_what_is_beside(pose, cx, cy, report.frame_captured_at)
        self.tracker.update(self.memory.items)

    def _hold_what_is_beside(self, pose: Pose, cx: float, cy: float, t: float) -> None:
        """An obstacle right beside the robot, outside the camera's view, cannot be seen
        free, so it must not be forgotten either: refresh it until the camera can look."""
        for item in self.memory.items:
            if math.hypot(item.x - pose.x, item.y - pose.y) - item.radius > HOLD_WITHIN_M:
                continue
            bearing = math.atan2(item.y - cy, item.x - cx) - pose.theta
            bearing = math.atan2(math.sin(bearing), math.cos(bearing))
            still = math.hypot(item.vx, item.vy) < self.memory.cfg.velocity_deadband_mps
            if abs(bearing) > self.fov / 2 and still:
                self.memory.add((item.x, item.y), item.radius, t, source="held")

    def in_the_way(self, pose: Pose, segment: Segment, t: float) -> np.ndarray:
        """Remembered obstacles on the corridor ahead of the robot (rows of the memory)."""
        obstacles = self.obstacles(t)
        if not len(obstacles):
            return obstacles
        along_robot, offset = segment.progress(pose)
        ux, uy = math.cos(segment.heading), math.sin(segment.heading)
        dx, dy = obstacles[:, 0] - segment.x0, obstacles[:, 1] - segment.y0
        along = dx * ux + dy * uy
        across = -dx * uy + dy * ux
        reach = self.cfg.avoidance.keep_out_m + obstacles[:, 2] + IN_THE_WAY_SLACK_M
        # The robot sweeps from where it is now back to the centre line: anything within
        # reach of that band is in the way (not just what touches the centre line).
        low, high = min(0.0, offset) - reach, max(0.0, offset) + reach
        mask = ((along > along_robot - reach) & (along < along_robot + self.lookahead)
                & (along < segment.length + reach) & (across > low) & (across < high))
        return obstacles[mask]

    def step(self, pose: Pose, velocity: tuple[float, float], segment: Segment,
             stop_at_end: bool, t: float) -> PlannerOutput | None:
        """The planner's command while something is in the way; None: drive plainly."""
        out = self._give_way(pose, velocity, segment, stop_at_end, t)
        if out is not None:
            return out
        in_way = self.in_the_way(pose, segment, t)
        if not len(in_way):
            if self.active:
                self.planner.reset()
                self._waypoint_along = None
            return None
        ux, uy = math.cos(segment.heading), math.sin(segment.heading)
        last = float(np.max((in_way[:, 0] - segment.x0) * ux + (in_way[:, 1] - segment.y0) * uy
                            + in_way[:, 2]))
        target = min(segment.length, last + WAYPOINT_BEYOND_M)
        if self._waypoint_along is None or target > self._waypoint_along:
            self._waypoint_along = target  # a waypoint only moves on, never back
        waypoint = (segment.x0 + self._waypoint_along * ux, segment.y0 + self._waypoint_along * uy)
        at_end = self._waypoint_along >= segment.length - 1e-9
        obstacles = self.obstacles(t)
        gaps = np.hypot(obstacles[:, 0] - pose.x, obstacles[:, 1] - pose.y) - obstacles[:, 2]
        self.min_clearance_m = min(self.min_clearance_m,
                                   float(gaps.min()) - self.cfg.robot.radius_m)
        return self.planner.step((pose.x, pose.y, pose.theta), velocity, waypoint, obstacles,
                                 self.free_space, t, stop_at_waypoint=at_end and stop_at_end)

    def obstacles(self, t: float) -> np.ndarray:
        """The memory's obstacles at t, less those set aside as walked past."""
        rows = self.memory.obstacles(t)
        ignored = self.tracker.ignored_items()
        if not ignored or not len(rows):
            return rows
        keep = np.array([all(item is not i for i in ignored) for item in self.memory.items])
        return rows[keep]

    def _give_way(self, pose: Pose, velocity: tuple[float, float], segment: Segment,
                  stop_at_end: bool, t: float) -> PlannerOutput | None:
        """The give-way behaviour's command while it runs (see head_on.py), else None."""
        tracks = [in_corridor(tr, segment, t) for tr in self.tracker.tracks()]
        was = self.give_way.phase
        cmd = self.give_way.step(pose, velocity, segment, stop_at_end, tracks,
                                 self.free_space, t)
        for key in self.give_way.take_passed():
            self.tracker.ignore(key)
        self._note_yield(was, t)
        if cmd is None:
            return None
        if self.active:
            self.planner.reset()
            self._waypoint_along = None
        return PlannerOutput(cmd.v, cmd.omega, PlannerStatus.RECOVERING,
                             f"{YIELD_REASON}: {cmd.phase}")

    def _note_yield(self, was: str, t: float) -> None:
        now, refuge = self.give_way.phase, self.give_way.refuge
        if was == "idle" and now != "idle" and refuge is not None:
            self._yield_since = t
            self._events.append(("giving_way", {
                "manoeuvre": refuge.manoeuvre,
                "side": {1: "left", -1: "right"}.get(refuge.side, "none"),
                "offset_m": round(refuge.lateral, 3),
                "slack_s": round(refuge.slack_s, 2) if math.isfinite(refuge.slack_s) else None}))
        elif was != "idle" and now == "idle" and self._yield_since is not None:
            self._events.append(("gave_way", {"took_s": round(t - self._yield_since, 2)}))
            self._yield_since = None

    def take_events(self) -> list[tuple[str, dict[str, Any]]]:
        """What happened since the last call, as (event name, fields) for the mission log."""
        out, self._events = self._events, []
        return out

    def reset(self) -> None:
        self.planner.reset()
        self._waypoint_along = None
        self.give_way.reset()
        self._yield_since = None
