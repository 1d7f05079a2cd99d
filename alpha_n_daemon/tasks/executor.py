"""The path executor: performs the configured delivery missions (paper sections 3, 4, 6).

For each mission: plan the route (Dijkstra), turn it into grid moves (Grid Count Method),
drive each move (turn in place, follow the corridor on the odometry pose), verify each node
by its tag as it is read, wait at the destination (the delivery), then drive the backtrack
route. A blocked or unknown path ahead stops the robot and waits. Commands go to the speed
loop as wheel RPM, every control period, so the speed loop's watchdog sees a live executor.
"""

from __future__ import annotations

import asyncio
import math
import uuid
from collections.abc import Callable
from typing import Protocol
from dataclasses import dataclass

import structlog

from alpha_n_daemon.config import AlphaNConfig, MissionConfig
from alpha_n_daemon.driving.avoidance import ObstacleAvoider
from alpha_n_daemon.driving.follower import (ARRIVAL_TOLERANCE_M, Segment, follow_command,
                                             turn_command, wrap)
from alpha_n_daemon.driving.relocation import SpiralScan
from alpha_n_daemon.messages import ObstacleReport, PathState, Pose, WheelCommand
from alpha_n_daemon.mission_report import MissionResult
from alpha_n_daemon.navigation import PlannerStatus
from alpha_n_daemon.navigation.kinematics import twist_from_wheel_rpm, wheel_rpm_from_twist
from alpha_n_daemon.perception.path_assessment import forward_and_lateral
from alpha_n_daemon.planning import FloorMap, GridMove, RoutePlanner, Turn, grid_moves
from alpha_n_daemon.planning.grid_count import HEADING_RAD, HEADINGS
from alpha_n_daemon.planning.planner import NoRouteError, PlanningError
from alpha_n_daemon.rfid.table1 import code_for_route_position
from alpha_n_daemon.runtime.bus import Bus, NodeObservation

log = structlog.get_logger("executor")

#: once stopped for an obstacle, it must be this much farther than the stop distance to go on
CLEAR_HYSTERESIS_M = 0.15


class MissionFailed(Exception):
    pass


class SimTruth(Protocol):
    """What the simulated world can tell about a mission that the robot cannot."""

    collisions: int

    def take_min_obstacle_gap(self) -> float: ...


class TagMissed(Exception):
    """The expected tag of `node` was not read: the robot no longer knows where it is."""

    def __init__(self, node: str):
        super().__init__(node)
        self.node = node


class CorridorBlocked(Exception):
    """The local planner found no way past an obstacle in this corridor for too long."""

    def __init__(self, from_node: str, to_node: str):
        super().__init__(f"{from_node}-{to_node}")
        self.from_node, self.to_node = from_node, to_node


def nearest_heading(theta: float) -> str:
    return min(HEADINGS, key=lambda h: abs(wrap(HEADING_RAD[h] - theta)))


@dataclass
class MissionContext:
    """What the log processor stamps on every line while a mission runs."""

    mission_id: str | None = None


class PathExecutor:
    def __init__(self, cfg: AlphaNConfig, floor_map: FloorMap, bus: Bus,
                 distance_m: Callable[[], float], world: SimTruth | None,
                 context: MissionContext, relocate_to: Callable[[str], None]):
        self.cfg = cfg
        self.relocate_to = relocate_to  # re-seats the pose on a node found by a scan
        self.map = floor_map
        self.planner = RoutePlanner(floor_map)
        self.bus = bus
        self.distance_m = distance_m
        self.world = world  # the simulated world's ground truth (None on the robot)
        self.context = context
        self.period = cfg.runtime.control_period_s
        self.results: list[MissionResult] = []
        self._result: MissionResult | None = None
        self._pending: dict[str, float] = {}  # node -> odometry distance at which it is missed
        self._deadline = math.inf
        self._blocked_since: float | None = None
        self._mission_route: tuple[str, ...] = ()  # the forward route: Table 1 positions
        self._closed: set[frozenset[str]] = set()  # corridors found blocked this mission
        self._way_blocked_since: float | None = None
        self.avoider = ObstacleAvoider(cfg, floor_map) if cfg.runtime.avoid_obstacles else None

    # ------------------------------------------------------------------ missions

    async def run(self) -> list[MissionResult]:
        for index, mission in enumerate(self.cfg.missions):
            await self.run_mission(index, mission)
        return self.results

    async def run_mission(self, index: int, mission: MissionConfig) -> MissionResult:
        loop = asyncio.get_running_loop()
        mission_id = f"{index + 1}-{uuid.uuid4().hex[:8]}"
        self.context.mission_id = mission_id
        result = MissionResult(mission_id, mission.source, mission.destination)
        self.results.append(result)  # listed from the start: a stopped daemon still reports it
        self._result = result
        start_t, start_distance = loop.time(), self.distance_m()
        start_collisions = self.world.collisions if self.world else None
        if self.world:
            self.world.take_min_obstacle_gap()
        self._deadline = start_t + self.cfg.runtime.mission_timeout_s
        log.info("mission_started", source=mission.source, destination=mission.destination,
                 wait_s=mission.wait_s)
        try:
            await self._start_on(mission.source)
            heading = await self._go(mission.source, mission.destination,
                                     mission.start_heading, result.route)
            log.info("delivered", node=mission.destination, waiting_s=mission.wait_s)
            await self._hold(mission.wait_s)
            if mission.return_to_source:
                await self._go(mission.destination, mission.source, heading, result.return_route)
            result.status = "completed"
        except MissionFailed as exc:
            result.status, result.failure = "failed", str(exc)
            log.error("mission_failed", reason=str(exc))
        except asyncio.CancelledError:
            result.status, result.failure = "failed", "interrupted: the daemon was stopped"
            raise
        finally:
            self._command(0.0, 0.0)
            if self._blocked_since is not None:
                result.blocked_s = round(result.blocked_s + loop.time() - self._blocked_since, 3)
                self._blocked_since = None
            result.sim_time_s = round(loop.time() - start_t, 3)
            result.distance_m = round(self.distance_m() - start_distance, 3)
            if self.world is not None and start_collisions is not None:
                result.collisions = self.world.collisions - start_collisions
                gap = self.world.take_min_obstacle_gap()
                result.min_clearance_m = None if math.isinf(gap) else round(gap, 3)
            self._pending.clear()
            self._mission_route = ()
            self._closed.clear()
        if result.status == "completed":
            log.info("mission_completed", visited=result.visited, sim_time_s=result.sim_time_s,
                     distance_m=result.distance_m, tags_missed=result.tags_missed)
        self.context.mission_id = None
        return result

    def _plan(self, source: str, destination: str) -> tuple[str, ...]:
        closed = [tuple(c) for c in self._closed]
        try:
            route = self.planner.shortest_route(source, destination, blocked=closed)
        except NoRouteError:
            if closed:
                raise  # _go decides: wait, look again, or fail
            raise MissionFailed(f"no route from {source!r} to {destination!r}") from None
        except PlanningError as exc:
            raise MissionFailed(str(exc)) from None
        log.info("route_planned", route=list(route.nodes), cost_m=route.cost_m)
        return route.nodes

    # ------------------------------------------------------------------ driving

    async def _start_on(self, source: str) -> None:
        """The robot starts on the source's tag: verify it (relocate if it cannot be read)."""
        if not self.map.node(source).tagged:
            return
        self._pending[source] = math.inf
        try:
            await self._await_tag(source)
        except TagMissed as miss:
            found = await self._relocate(miss.node)
            if found != source:
                raise MissionFailed(
                    f"not at the source: the relocation scan found node {found!r}, "
                    f"not {source!r}") from None

    async def _go(self, start: str, goal: str, heading: str | None,
                  planned: list[str]) -> str | None:
        """Drive from `start` to `goal`; a missed tag means relocate, then re-plan from the
        node found. `planned` receives the first plan (the report's route)."""
        current = start
        waited_for_route = False
        while True:
            try:
                route = self._plan(current, goal)
            except NoRouteError:
                if waited_for_route:
                    closed = ", ".join(sorted("-".join(sorted(c)) for c in self._closed))
                    raise MissionFailed(f"no route from {current!r} to {goal!r}: corridor(s) "
                                        f"{closed} blocked") from None
                # Wait, then look again: the way may have cleared meanwhile.
                log.warning("no_route", source=current, destination=goal,
                            waiting_s=self.cfg.runtime.no_route_wait_s)
                await self._hold(self.cfg.runtime.no_route_wait_s)
                self._closed.clear()
                waited_for_route = True
                continue
            if not planned:
                planned.extend(route)
                if not self._mission_route:
                    self._mission_route = route
            else:
                assert self._result is not None
                self._result.replans.append(list(route))
            try:
                return await self._drive_route(route, heading)
            except TagMissed as miss:
                current = await self._relocate(miss.node)
                heading = nearest_heading(self._pose().theta)
                if current == goal:
                    return heading
            except CorridorBlocked as blocked:
                self._closed.add(frozenset((blocked.from_node, blocked.to_node)))
                assert self._result is not None
                self._result.blocked_edges.append([blocked.from_node, blocked.to_node])
                log.warning("corridor_closed", corridor=[blocked.from_node, blocked.to_node],
                            detail="re-planning from the last node")
                self._pending.clear()
                await self._back_to(blocked.from_node)
                current = blocked.from_node
                heading = nearest_heading(self._pose().theta)

    async def _drive_route(self, route: tuple[str, ...], heading: str | None) -> str | None:
        moves = grid_moves(self.map, route, heading)
        for i, move in enumerate(moves):
            nxt = moves[i + 1] if i + 1 < len(moves) else None
            target = HEADING_RAD[move.heading]
            if abs(wrap(target - self._pose().theta)) > math.radians(5) or move.turn != Turn.STRAIGHT:
                await self._turn_to(target)
            tagged = self.map.node(move.to_node).tagged
            if tagged:
                # expected from the start of the move: the reader may reach the tag a
                # little before the axle reaches the node
                self._pending[move.to_node] = math.inf
            await self._follow(move, stop_at_end=nxt is None or nxt.turn != Turn.STRAIGHT)
            if move.to_node in self._pending:  # not read yet: missed once we are well past it
                self._pending[move.to_node] = self.distance_m() + self.cfg.rfid.miss_distance_m
            heading = move.heading
        if self.map.node(route[-1]).tagged:
            await self._await_tag(route[-1])
        return heading

    async def _relocate(self, missed: str) -> str:
        """The paper's relocation: scan at >= 200 RPM until any known tag is read, for at
        most `relocation_timeout_s`; the pose is then re-seated on that node."""
        loop = asyncio.get_running_loop()
        rfid, robot = self.cfg.rfid, self.cfg.robot
        self._pending.clear()
        self._command(0.0, 0.0)
        if self._result is not None:
            self._result.relocations += 1
        scan = SpiralScan(rfid.relocation_rpm, robot.wheel_diameter_m, robot.track_width_m,
                          spacing_m=max(0.02, 1.5 * rfid.read_range_m),
                          max_radius_m=max(0.1, self._free_half_width()))
        log.warning("relocation_started", missed=missed, scan_rpm=rfid.relocation_rpm,
                    timeout_s=rfid.relocation_timeout_s)
        started = loop.time()
        await self._back_to(missed)  # the tag is most likely where odometry put the node
        centre = self.map.position_m(missed)
        self.bus.node_observations.drain()  # only what the scan itself reads counts
        while loop.time() - started < rfid.relocation_timeout_s:
            await asyncio.sleep(self.period)
            found = next((o.tag.node_id for o in self.bus.node_observations.drain()
                          if o.tag.node_id in self.map), None)
            if found is not None:
                self._command(0.0, 0.0)
                self.relocate_to(found)
                if self._result is not None and (not self._result.visited
                                                 or self._result.visited[-1] != found):
                    self._result.visited.append(found)
                log.info("relocated", node=found, scan_s=round(loop.time() - started, 2))
                return found
            pose = self._pose()
            self._command(*scan.wheel_rpm((pose.x, pose.y, pose.theta), centre,
                                          loop.time() - started))
        self._command(0.0, 0.0)
        raise MissionFailed(f"lost: no tag read in a {rfid.relocation_timeout_s:g} s relocation "
                            f"scan after missing the tag of {missed!r}")

    async def _back_to(self, node_id: str) -> None:
        pose = self._pose()
        x, y = self.map.position_m(node_id)
        if pose.distance_to(x, y) < 0.05:
            return
        segment = Segment(pose.x, pose.y, x, y)
        await self._turn_to(segment.heading)
        await self._follow_segment(segment, stop_at_end=True)

    def _free_half_width(self) -> float:
        # keep clear of the walls by the avoidance margin plus a little odometry slack
        widths = [c.width_m for c in self.map.corridors()]
        clearance = self.cfg.robot.radius_m + self.cfg.avoidance.safety_margin_m + 0.05
        return min(widths) / 2 - clearance if widths else 0.3

    async def _turn_to(self, theta: float) -> None:
        while True:
            pose = await self._tick()
            omega, done = turn_command(pose, theta, self.cfg.robot.turn_rate_rps)
            if done:
                self._command(0.0, 0.0)
                return
            self._drive(0.0, omega)

    async def _follow(self, move: GridMove, stop_at_end: bool) -> None:
        x0, y0 = self.map.position_m(move.from_node)
        x1, y1 = self.map.position_m(move.to_node)
        await self._follow_segment(Segment(x0, y0, x1, y1), stop_at_end,
                                   corridor=(move.from_node, move.to_node))

    async def _follow_segment(self, segment: Segment, stop_at_end: bool,
                              corridor: tuple[str, str] | None = None) -> None:
        robot = self.cfg.robot
        if self.avoider is not None:
            self.avoider.reset()
        self._way_blocked_since = None
        while True:
            pose = await self._tick()
            cap = self._obstacle_speed_cap(pose.t)
            if cap == 0.0:
                self._command(0.0, 0.0)
                continue
            if self.avoider is not None:
                out = self.avoider.step(pose, self._velocity(), segment, stop_at_end, pose.t)
                if out is not None:
                    if segment.progress(pose)[0] >= segment.length - ARRIVAL_TOLERANCE_M:
                        return
                    self._steer_around(out, pose.t, corridor)
                    continue
            v, omega, arrived = follow_command(pose, segment, robot.cruise_speed_mps,
                                               robot.max_accel_mps2, robot.turn_rate_rps,
                                               stop_at_end, cap)
            if arrived:
                if stop_at_end:
                    self._command(0.0, 0.0)
                return
            self._drive(v, omega)

    def _steer_around(self, out, now: float, corridor: tuple[str, str] | None) -> None:
        """Drive the local planner's command; a way blocked for too long closes the corridor."""
        if out.status is PlannerStatus.BLOCKED:
            self._command(0.0, 0.0)
            if self._way_blocked_since is None:
                self._way_blocked_since = now
                log.warning("way_blocked", corridor=corridor and list(corridor),
                            reason=out.reason)
            if now - self._way_blocked_since >= self.cfg.runtime.replan_after_blocked_s:
                if self._result is not None:
                    self._result.blocked_s = round(
                        self._result.blocked_s + now - self._way_blocked_since, 3)
                if corridor is None:  # driving back to a node, and that way is shut too
                    raise MissionFailed("trapped: the way back to the last node is blocked")
                raise CorridorBlocked(*corridor)
            return
        if self._way_blocked_since is not None:
            if self._result is not None:
                self._result.blocked_s = round(
                    self._result.blocked_s + now - self._way_blocked_since, 3)
            self._way_blocked_since = None
        self._drive(out.v, out.omega)

    def _velocity(self) -> tuple[float, float]:
        state = self.bus.wheel_states.value
        if state is None:
            return 0.0, 0.0
        robot = self.cfg.robot
        return twist_from_wheel_rpm(state.left_rpm, state.right_rpm, robot.wheel_diameter_m,
                                    robot.track_width_m)

    def _obstacle_speed_cap(self, now: float) -> float | None:
        """0 when the robot must stop; a speed limit near an obstacle; None when clear."""
        report = self.bus.obstacles.value
        stale = report is None or report.age(now) > self.cfg.runtime.obstacle_report_max_age_s
        state = PathState.UNKNOWN if stale else report.state
        if self.avoider is not None and not stale:
            # the local planner decides how to get past what the camera sees
            self.avoider.observe(report, self._pose())
            if state is PathState.BLOCKED:
                state = PathState.CLEAR
        if (state is PathState.CLEAR and self._blocked_since is not None
                and report.nearest is not None
                and forward_and_lateral(report.nearest)[0]
                <= self.cfg.robot.stop_distance_m + CLEAR_HYSTERESIS_M):
            state = PathState.BLOCKED  # not clear until clearly clear: no creeping stop-go
        if state is not PathState.CLEAR:
            self._note_blocked(now, state, report)
            return 0.0
        self._note_clear(now)
        if report.nearest is None or self.avoider is not None:
            return None
        robot = self.cfg.robot
        ahead = forward_and_lateral(report.nearest)[0]
        fraction = (ahead - robot.stop_distance_m) / (robot.slow_distance_m - robot.stop_distance_m)
        return robot.cruise_speed_mps * max(0.15, min(1.0, fraction))

    def _note_blocked(self, now: float, state: PathState, report: ObstacleReport | None) -> None:
        if self._blocked_since is None:
            self._blocked_since = now
            nearest = report.nearest if report is not None else None
            log.warning("path_blocked", state=state.value,
                        obstacle=None if nearest is None else nearest.cls,
                        distance_m=None if nearest is None else round(nearest.distance_m, 2))
        if now - self._blocked_since > self.cfg.runtime.blocked_timeout_s:
            raise MissionFailed(
                f"path blocked for more than {self.cfg.runtime.blocked_timeout_s:g} s")

    def _note_clear(self, now: float) -> None:
        if self._blocked_since is not None:
            waited = now - self._blocked_since
            if self._result is not None:
                self._result.blocked_s = round(self._result.blocked_s + waited, 3)
            log.info("path_clear", waited_s=round(waited, 2))
            self._blocked_since = None

    async def _hold(self, seconds: float) -> None:
        loop = asyncio.get_running_loop()
        until = loop.time() + seconds
        while loop.time() < until:
            await self._tick()
            self._command(0.0, 0.0)

    # ------------------------------------------------------------------ tags

    async def _await_tag(self, node_id: str) -> None:
        """Stopped on a node whose tag is still expected: give it a moment to be read, then
        settle the verdict (verified by _observe, or missed)."""
        loop = asyncio.get_running_loop()
        until = loop.time() + self.cfg.runtime.tag_grace_s
        while node_id in self._pending and loop.time() < until:
            await self._tick()
            self._command(0.0, 0.0)
        if self._pending.pop(node_id, None) is not None:
            self._missed(node_id)
            raise TagMissed(node_id)

    def _observe(self, obs: NodeObservation) -> None:
        result = self._result
        node = obs.tag.node_id
        if result is None:
            return
        if result.visited and result.visited[-1] == node:
            return  # the same tag again (resting on it)
        if node in self._pending:
            del self._pending[node]
            result.visited.append(node)
            self._check_code(obs)
            log.info("node_verified", node=node, recalibrated=obs.recalibrated,
                     correction_m=None if math.isnan(obs.correction_m) else round(obs.correction_m, 3))
        else:
            log.warning("unexpected_tag", node=node, expected=sorted(self._pending))

    def _check_code(self, obs: NodeObservation) -> None:
        """A tag that carries a Table 1 code must carry the one its node has on this mission."""
        route = self._mission_route
        if obs.tag.code is None or obs.tag.node_id not in route:
            return
        expected = code_for_route_position(route.index(obs.tag.node_id), len(route))
        if obs.tag.code != expected:
            assert self._result is not None
            self._result.code_mismatches.append(obs.tag.node_id)
            log.warning("tag_code_mismatch", node=obs.tag.node_id, code=obs.tag.code,
                        expected=expected, detail="the node id is trusted; re-provision the tag")

    def _missed(self, node_id: str) -> None:
        if self._result is not None:
            self._result.tags_missed.append(node_id)
        log.warning("tag_missed", node=node_id, detail="its tag was not read: relocating")

    # ------------------------------------------------------------------ plumbing

    async def _tick(self) -> Pose:
        await asyncio.sleep(self.period)
        for obs in self.bus.node_observations.drain():
            self._observe(obs)
        travelled = self.distance_m()
        for node, limit in list(self._pending.items()):
            if travelled > limit:
                del self._pending[node]
                self._missed(node)
                raise TagMissed(node)
        now = asyncio.get_running_loop().time()
        if now > self._deadline:
            raise MissionFailed(
                f"mission took longer than {self.cfg.runtime.mission_timeout_s:g} s")
        return self._pose()

    def _pose(self) -> Pose:
        pose = self.bus.pose.value
        assert pose is not None, "the localization task publishes a pose before we start"
        return pose

    def _drive(self, v: float, omega: float) -> None:
        robot = self.cfg.robot
        left, right = wheel_rpm_from_twist(v, omega, robot.wheel_diameter_m, robot.track_width_m)
        self._command(left, right)

    def _command(self, left_rpm: float, right_rpm: float) -> None:
        now = asyncio.get_running_loop().time()
        self.bus.wheel_commands.publish(WheelCommand(left_rpm, right_rpm, now))
