"""One delivery mission as a pure state machine (paper sections 3, 4, 6): no asyncio, no
clock but the one it is given, no hardware.

    machine = MissionMachine(cfg, floor_map, mission, mission_id)
    step = machine.step(inputs)       # once per control period
    step.wheel_rpm, step.events, step.pose_reset, step.finished

The mission: verify the source by its tag, plan the route (Dijkstra), turn it into grid
moves (Grid Count Method), drive each move (turn in place, follow the corridor on the
estimated pose, around obstacles with the local planner), verify each node by its tag and
expect the corridor tags on the way, wait at the destination (the delivery), then drive the
backtrack route. A missed node tag starts a relocation scan over where the tag can be; the
route is re-planned from the tag it finds. A corridor the local planner finds blocked is
closed and the route re-planned without it.

The flow is written as a generator (`_mission`): each `yield` hands out the wheel command
of one control period and takes in the next period's inputs, so the sequence reads top to
bottom while the machine stays a plain object stepped from outside. `phase` names where it
is; every transition is an event in `step.events`.
"""

from __future__ import annotations

import math
from collections.abc import Generator
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from alpha_n_daemon.config import AlphaNConfig, MissionConfig
from alpha_n_daemon.driving.avoidance import ObstacleAvoider
from alpha_n_daemon.driving.follower import (
    ARRIVAL_TOLERANCE_M,
    K_HEADING,
    Segment,
    follow_command,
    planned_turn,
    turn_rate,
    wrap,
)
from alpha_n_daemon.driving.relocation import ShuttleSearch
from alpha_n_daemon.driving.side_probe import ProbePlan, plan_probe
from alpha_n_daemon.messages import NodeObservation, ObstacleReport, PathState, Pose, PoseReset
from alpha_n_daemon.mission.tag_watch import CorridorTagWatch, NodeTagWatch, miss_margin_m
from alpha_n_daemon.mission_report import MissionResult
from alpha_n_daemon.navigation import PlannerStatus
from alpha_n_daemon.navigation.geometry import free_space_from_floor_map
from alpha_n_daemon.navigation.kinematics import wheel_rpm_from_twist
from alpha_n_daemon.perception.path_assessment import forward_and_lateral
from alpha_n_daemon.planning import FloorMap, RoutePlanner, Turn, grid_moves
from alpha_n_daemon.planning.grid_count import HEADING_RAD, HEADINGS, Heading
from alpha_n_daemon.planning.planner import NoRouteError, PlanningError
from alpha_n_daemon.rfid.table1 import code_for_route_position

if TYPE_CHECKING:
    from alpha_n_daemon.runtime.resume import ResumePlan

#: once stopped for an obstacle, it must be this much farther than the stop distance to go on
CLEAR_HYSTERESIS_M = 0.15
#: the relocation search keeps the footprint this far inside the walls as the estimate
#: places them (plus its radius, one standard deviation of the position up to
#: SCAN_SIGMA_CAP_M, and more at the lanes' ends). Not more: where the estimate is off, the
#: lanes that find the tag are the ones that look close to a wall
SCAN_WALL_MARGIN_M = 0.04
SCAN_SIGMA_CAP_M = 0.1
#: in a mission carried on after a restart, a corridor tag missed while the heading is this
#: uncertain is searched for, not driven past: the restart's scan found one tag, which
#: gives no heading (a turn about it leaves it where it is), so after a kill in a turn
#: the error stays until a second tag is read, and drives the next tags out of reach (5
#: deg puts the antenna 22 cm beside a tag 2.5 m on). (In an ordinary mission a heading
#: that uncertain is a robot without a gyro after a turn-around, its true error a fraction
#: of that: it drives on, as before.)
SEARCH_MISSED_CORRIDOR_TAG_RAD = math.radians(3.0)
#: such a search sweeps its region this many times at most; finding nothing (the tag may
#: be gone: a corridor tag is never required) the robot drives on to the corridor's end
CORRIDOR_SEARCH_ROUNDS = 1
#: the side probe backs over the tag this slowly (a short chord, finely polled) ...
PROBE_SPEED_MPS = 0.1
#: ... at most this many times per pass, and only while the two sides are this far apart
MAX_PROBES_PER_PASS = 2
PROBE_MIN_SEPARATION_M = 0.02
#: a probe's phases that wait for the robot (to stop, to back) give up after this long
PROBE_STEP_TIMEOUT_S = 6.0


@dataclass(frozen=True, slots=True)
class MissionInputs:
    """What the machine sees in one control period."""

    now: float
    pose: Pose
    velocity: tuple[float, float]  # measured (v m/s, omega rad/s)
    obstacles: ObstacleReport | None
    observations: tuple[NodeObservation, ...] = ()  # tag reads since the last step
    distance_m: float = 0.0  # odometry path length, cumulative


@dataclass(frozen=True, slots=True)
class MissionEvent:
    name: str
    level: str  # "info" | "warning" | "error" | "debug"
    fields: dict[str, Any]


@dataclass(frozen=True, slots=True)
class MissionStep:
    wheel_rpm: tuple[float, float]
    events: tuple[MissionEvent, ...]
    pose_reset: PoseReset | None
    finished: bool


class MissionFailed(Exception):
    pass


class TagMissed(Exception):
    """The expected tag of `node` was not read: the robot no longer knows where it is."""

    def __init__(self, node: str):
        super().__init__(node)
        self.node = node


class _TagFound(Exception):
    """A relocation search read a tag of this map."""

    def __init__(self, observation: NodeObservation):
        super().__init__(observation.tag.node_id)
        self.observation = observation


class CorridorBlocked(Exception):
    """The local planner found no way past an obstacle in this corridor for too long."""

    def __init__(self, from_node: str, to_node: str):
        super().__init__(f"{from_node}-{to_node}")
        self.from_node, self.to_node = from_node, to_node


def nearest_heading(theta: float) -> Heading:
    return min(HEADINGS, key=lambda h: abs(wrap(HEADING_RAD[h] - theta)))


@dataclass
class Stopwatch:
    """Time spent in one condition (stopped for an obstacle, say), added to a total."""

    since: float | None = None
    total: float = 0.0

    def start(self, now: float) -> bool:
        """True when this starts a new spell."""
        if self.since is None:
            self.since = now
            return True
        return False

    def stop(self, now: float) -> float | None:
        """Ends a spell; its length (None if none was running)."""
        if self.since is None:
            return None
        spell = now - self.since
        self.total += spell
        self.since = None
        return spell

    def running_for(self, now: float) -> float:
        return 0.0 if self.since is None else now - self.since


Flow = Generator[tuple[float, float], MissionInputs, Any]


@dataclass
class _Scan:
    missed: str
    search: ShuttleSearch
    sigma_m: float  # the position's standard deviation (largest direction) at the start
    region: tuple[float, float]  # (along, across) half-extents it must cover
    fatal: bool = True  # finding nothing ends the mission (lost)


class MissionMachine:
    def __init__(self, cfg: AlphaNConfig, floor_map: FloorMap, mission: MissionConfig,
                 mission_id: str, avoider: ObstacleAvoider | None = None,
                 resume: ResumePlan | None = None):
        self.cfg = cfg
        #: a mission carried on after a restart (runtime/resume.py): what is left of it
        self.resume = resume
        self.map = floor_map
        self.mission = mission
        self.planner = RoutePlanner(floor_map)
        self.result = MissionResult(mission_id, mission.source, mission.destination)
        self.avoider = avoider
        self.free_space = free_space_from_floor_map(floor_map)
        self.phase = "starting"
        self.inp: MissionInputs | None = None
        self._flow: Flow | None = None
        self._events: list[MissionEvent] = []
        self._reset: PoseReset | None = None
        self._finished = False
        self._deadline = math.inf
        self._start_t = 0.0
        self._start_distance = 0.0
        self._nodes = NodeTagWatch()
        self._corridor: CorridorTagWatch | None = None
        self._corridor_segment: Segment | None = None
        #: the width of the corridor driven last (the relocation search stays inside it)
        self._corridor_width = min((c.width_m for c in floor_map.corridors()), default=1.0)
        self._mission_route: tuple[str, ...] = ()  # the forward route: Table 1 positions
        self._closed: set[frozenset[str]] = set()  # corridors found blocked this mission
        self._path_blocked = Stopwatch()  # stopped for the camera's "blocked"
        self._way_blocked = Stopwatch()  # the local planner finds no way
        self._scan: _Scan | None = None
        self._searching = False  # relocating: any tag read is the answer
        #: the latest tag read: (tag id, odometry distance at the read: names the pass)
        self._last_read: tuple[str, float] | None = None
        self._probes: dict[tuple[str, float], int] = {}  # side probes run per pass
        #: the estimate's net rotation since the mission began (CCW positive): which way
        #: round a turn-around goes
        self._rotation_rad = 0.0
        self._last_theta: float | None = None

    # ------------------------------------------------------------------ stepping

    def step(self, inputs: MissionInputs) -> MissionStep:
        """Advance one control period."""
        if self._finished:
            return MissionStep((0.0, 0.0), (), None, True)
        self.inp = inputs
        theta = inputs.pose.theta
        if self._last_theta is not None:
            self._rotation_rad += wrap(theta - self._last_theta)
        self._last_theta = theta
        command: tuple[float, float] = (0.0, 0.0)
        try:
            if self._flow is None:
                self._begin(inputs)
                self._flow = self._run()
                command = next(self._flow)
            else:
                command = self._flow.send(inputs)
        except StopIteration:
            self._finish(inputs)
        events, self._events = tuple(self._events), []
        reset, self._reset = self._reset, None
        return MissionStep(command, events, reset, self._finished)

    def abort(self, reason: str, now: float, distance_m: float) -> None:
        """The daemon stops mid-mission: close the report as failed."""
        if self._finished:
            return
        self.result.status, self.result.failure = "failed", reason
        self._close_report(now, distance_m)
        self._finished = True

    def _emit(self, name: str, level: str = "info", **fields: Any) -> None:
        self._events.append(MissionEvent(name, level, fields))

    def _begin(self, inp: MissionInputs) -> None:
        self._start_t, self._start_distance = inp.now, inp.distance_m
        self._deadline = inp.now + self.cfg.runtime.mission_timeout_s
        self._emit("mission_started", source=self.mission.source,
                   destination=self.mission.destination, wait_s=self.mission.wait_s)

    def _finish(self, inp: MissionInputs) -> None:
        self._close_report(inp.now, inp.distance_m)
        self._finished = True
        r = self.result
        if r.status == "completed":
            self._emit("mission_completed", visited=r.visited, sim_time_s=r.sim_time_s,
                       distance_m=r.distance_m, tags_missed=r.tags_missed,
                       corridor_tags_missed=r.corridor_tags_missed)

    def _close_report(self, now: float, distance_m: float) -> None:
        r = self.result
        for watch in (self._path_blocked, self._way_blocked):
            watch.stop(now)
        r.blocked_s = round(self._path_blocked.total + self._way_blocked.total, 3)
        r.sim_time_s = round(now - self._start_t, 3)
        r.distance_m = round(distance_m - self._start_distance, 3)

    # ------------------------------------------------------------------ the mission

    def _run(self) -> Flow:
        mission, r = self.mission, self.result
        try:
            if self.resume is not None:
                yield from self._resumed(self.resume)
                self.phase = "done"
                yield (0.0, 0.0)
                return
            yield from self._start_on(mission.source)
            self.phase = "delivering"
            heading = yield from self._go(mission.source, mission.destination,
                                          mission.start_heading, r.route)
            self._emit("delivered", node=mission.destination, waiting_s=mission.wait_s)
            self.phase = "waiting"
            yield from self._hold(mission.wait_s)
            if mission.return_to_source:
                self.phase = "returning"
                self._emit("returning", node=mission.destination, to=mission.source)
                yield from self._go(mission.destination, mission.source, heading,
                                    r.return_route)
            r.status = "completed"
        except MissionFailed as exc:
            r.status, r.failure = "failed", str(exc)
            self._emit("mission_failed", "error", reason=str(exc))
        self.phase = "done"
        yield (0.0, 0.0)

    # ------------------------------------------------------------------ after a restart

    def _resumed(self, plan: ResumePlan) -> Flow:
        """A mission carried on after a restart (docs/resume.md). The pose is not trusted:
        first a relocation scan around the tag nearest the estimate (on the corridor it
        was on, or its last verified node), then re-planned from the node found. `resume`:
        the delivery, then the wait (what is left of it, if it was waiting) and the
        return; an item delivered already is never delivered again. `return_to_source`:
        straight back to the source (the mission ends cancelled if it was not
        delivered)."""
        mission, r, progress = self.mission, self.result, plan.progress
        back = plan.mode == "return_to_source" or progress.phase == "returning"
        self.phase = "resuming"
        self._emit("resuming", "warning", resumes=plan.resumes, mode=plan.mode,
                   was=progress.phase, delivered=progress.delivered,
                   last_node=progress.last_node,
                   leg=None if progress.leg is None else list(progress.leg),
                   pose_from=plan.pose_from, wait_left_s=round(plan.wait_left_s, 2))
        node = yield from self._find_where(plan, mission.source if back
                                           else mission.destination)
        heading = nearest_heading(self._pose().theta)
        if not back:
            wait_left: float | None = None
            if not progress.delivered:
                self.phase = "delivering"
                heading = yield from self._go_on(node, mission.destination, heading, r.route)
                node = mission.destination
                self._emit("delivered", node=node, waiting_s=mission.wait_s)
                wait_left = mission.wait_s
            elif node == mission.destination:  # waiting there: what is left of the wait
                wait_left = plan.wait_left_s
            # (delivered, found elsewhere: it had left already, the wait was over)
            if wait_left is not None:
                self.phase = "waiting"
                if progress.delivered:
                    self._emit("waiting", node=node, wait_s=mission.wait_s,
                               waited_s=round(mission.wait_s - wait_left, 3),
                               waiting_s=round(wait_left, 3))
                yield from self._hold(wait_left)
            if not mission.return_to_source:
                r.status = "completed"
                return
        self.phase = "returning"
        self._emit("returning", node=node, to=mission.source)
        yield from self._go_on(node, mission.source, heading, r.return_route)
        if plan.mode == "return_to_source" and not progress.delivered:
            r.status = "cancelled"
            r.failure = ("not delivered: taken back to its source after a restart "
                         "(on_restart = return_to_source)")
            self._emit("returned_to_source", "warning", node=mission.source,
                       reason=r.failure)
        else:
            r.status = "completed"

    def _find_where(self, plan: ResumePlan, goal: str) -> Flow:
        """Where is it? Standing still for `settle_s` first (the gyro's bias), any tag
        read meanwhile is the answer; else the relocation scan around the tag nearest the
        estimate. Then the node to plan from (a corridor tag's: the corridor's end)."""
        started = self._inputs().now
        centre = self._search_centre(plan)
        pose = self._pose()
        self._emit("resume_search", "warning", around=centre,
                   sigma_m=round(pose.sigma_max(), 3),
                   estimate=[round(pose.x, 3), round(pose.y, 3),
                             round(math.degrees(pose.theta), 1)])
        read: NodeObservation | None = None
        self._searching = True
        try:
            yield from self._hold(self.cfg.localization.settle_s)
        except _TagFound as found:
            read = found.observation
        self._searching = False
        if read is not None:  # standing on a tag
            self.result.relocations += 1
            self._check_code(read)
            tag = self._relocated(centre, read.tag.node_id, started)
        else:
            tag = yield from self._relocate(centre)
        while True:
            try:
                return (yield from self._node_of(tag, goal))
            except TagMissed as again:  # the corridor's end node was missed in turn
                tag = yield from self._search_for(again.node)

    def _go_on(self, node: str, goal: str, heading: Heading | None,
               planned: list[str]) -> Flow:
        """`_go` from where the scan left the robot (nothing to drive if it is there)."""
        if node == goal:
            return heading
        return (yield from self._go(node, goal, heading, planned))

    def _has_tag(self, tag_id: str) -> bool:
        if self.map.corridor_tag(tag_id) is not None:
            return True
        return tag_id in self.map and self.map.node(tag_id).tagged

    def _search_centre(self, plan: ResumePlan) -> str:
        """The tag the resumed mission's relocation scan starts from: of the corridor it
        was on (its ends and its tags) and its last verified tag, the one nearest the
        estimate (one behind it counts twice: going back costs two turn-arounds); nothing
        known: its source (or any tag, nearest first)."""
        progress = plan.progress
        candidates: list[str] = []
        if progress.leg is not None:
            ends = list(progress.leg)
            for i, end in enumerate(ends):
                tag = self.map.corridor_tag(end)
                if tag is not None:  # rejoining from a corridor tag: its corridor's ends
                    ends[i] = tag.b if tag.a == ends[1 - i] else tag.a
            candidates += [e for e in ends if e in self.map]
            if all(e in self.map for e in ends) and ends[0] != ends[1]:
                candidates += [t.id for t, _ in self.map.tags_along(ends[0], ends[1])]
        if progress.last_node is not None:
            candidates.append(progress.last_node)
        candidates = [c for c in candidates if self.map.is_tag(c) and self._has_tag(c)]
        if not candidates:
            source = self.mission.source
            candidates = [source] if self._has_tag(source) else \
                [n.id for n in self.map.nodes if n.tagged] + \
                [t.id for t in self.map.corridor_tags]
        pose = self._pose()
        c, sn = math.cos(pose.theta), math.sin(pose.theta)

        def cost(tag: str) -> float:  # one behind costs a turn-around: it counts twice
            x, y = self.map.tag_position_m(tag)
            ahead = (x - pose.x) * c + (y - pose.y) * sn
            return pose.distance_to(x, y) * (2.0 if ahead < -0.05 else 1.0)

        return min(candidates, key=cost)

    def _start_on(self, source: str) -> Flow:
        """The robot starts on the source's tag, standing still for `settle_s` (a gyro's
        bias is measured meanwhile): verify the tag (relocate if it cannot be read)."""
        self.phase = "verifying_source"
        tagged = self.map.node(source).tagged
        if tagged:
            self._nodes.expect(source)
        yield from self._hold(self.cfg.localization.settle_s)
        if not tagged:
            return
        try:
            yield from self._await_tag(source)
        except TagMissed as miss:
            found = yield from self._relocate(miss.node)
            if found != source:
                raise MissionFailed(
                    f"not at the source: the relocation scan found tag {found!r}, "
                    f"not {source!r}") from None

    def _plan(self, source: str, destination: str) -> tuple[str, ...]:
        closed = [(a, b) for a, b in (sorted(c) for c in self._closed)]  # both ways blocked
        try:
            route = self.planner.shortest_route(source, destination, blocked=closed)
        except NoRouteError:
            if closed:
                raise  # _go decides: wait, look again, or fail
            raise MissionFailed(f"no route from {source!r} to {destination!r}") from None
        except PlanningError as exc:
            raise MissionFailed(str(exc)) from None
        self._emit("route_planned", route=list(route.nodes), cost_m=route.cost_m)
        return route.nodes

    def _go(self, start: str, goal: str, heading: Heading | None, planned: list[str]) -> Flow:
        """Drive from `start` to `goal`; a missed tag means relocate, then re-plan from the
        tag found. `planned` receives the first plan (the report's route)."""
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
                self._emit("no_route", "warning", source=current, destination=goal,
                           waiting_s=self.cfg.runtime.no_route_wait_s)
                yield from self._hold(self.cfg.runtime.no_route_wait_s)
                self._closed.clear()
                waited_for_route = True
                continue
            if not planned:
                planned.extend(route)
                if not self._mission_route:
                    self._mission_route = route
            else:
                self.result.replans.append(list(route))
            try:
                return (yield from self._drive_route(route, heading))
            except TagMissed as miss:
                current = yield from self._recover(miss.node, goal)
                heading = nearest_heading(self._pose().theta)
                if current == goal:
                    return heading
            except CorridorBlocked as blocked:
                self._closed.add(frozenset((blocked.from_node, blocked.to_node)))
                self.result.blocked_edges.append([blocked.from_node, blocked.to_node])
                self._emit("corridor_closed", "warning",
                           corridor=[blocked.from_node, blocked.to_node],
                           detail="re-planning from the last node")
                self._nodes.clear()
                yield from self._back_to(blocked.from_node)
                current = blocked.from_node
                heading = nearest_heading(self._pose().theta)

    def _recover(self, missed: str, goal: str) -> Flow:
        """Relocate until the robot stands on a verified node to plan from (each search
        ends the mission if it finds nothing, but one for a corridor tag: the robot then
        drives on to that corridor's end)."""
        while True:
            found = yield from self._search_for(missed)
            try:
                return (yield from self._node_of(found, goal))
            except TagMissed as again:  # the corridor's end node was missed in turn
                missed = again.node

    def _search_for(self, missed: str) -> Flow:
        """The relocation after `missed`; for a corridor tag a search that may find
        nothing: the robot goes on from where the estimate puts that tag."""
        if self.map.corridor_tag(missed) is None:
            return (yield from self._relocate(missed))
        found = yield from self._relocate(missed, max_rounds=CORRIDOR_SEARCH_ROUNDS)
        return missed if found is None else found

    def _node_of(self, tag_id: str, goal: str) -> Flow:
        """The node to plan from after a scan found `tag_id`: the node itself, or for a
        corridor tag the corridor's end with the cheaper way on (driven to first)."""
        corridor_tag = self.map.corridor_tag(tag_id)
        if corridor_tag is None:
            return tag_id
        ends = []
        for end in (corridor_tag.a, corridor_tag.b):
            try:
                cost = self.planner.shortest_route(end, goal).cost_m if end != goal else 0.0
            except PlanningError:
                continue
            x, y = self.map.position_m(end)
            ends.append((math.hypot(x - corridor_tag.x, y - corridor_tag.y) + cost, end))
        if not ends:
            raise MissionFailed(f"no route from the corridor of tag {tag_id!r} to {goal!r}")
        end = min(ends)[1]
        self._emit("rejoining_route", tag=tag_id, node=end)
        self.phase = "rejoining"
        yield from self._tick((0.0, 0.0))  # the pose reset takes effect
        if self.map.node(end).tagged:
            self._nodes.expect(end)
        yield from self._back_to(end)
        if self.map.node(end).tagged:
            self._arrived_at(end, self._travel_heading(end))
            yield from self._await_tag(end)
        return end

    def _drive_route(self, route: tuple[str, ...], heading: Heading | None) -> Flow:
        moves = grid_moves(self.map, route, heading)
        for i, move in enumerate(moves):
            nxt = moves[i + 1] if i + 1 < len(moves) else None
            # the corridor it is about to drive (the journal's: where it is, after a restart)
            self._events.append(MissionEvent("leg_started", "debug", {
                "from": move.from_node, "to": move.to_node, "heading": move.heading}))
            target = HEADING_RAD[move.heading]
            turning = move.turn != Turn.STRAIGHT
            if abs(wrap(target - self._pose().theta)) > math.radians(5) or turning:
                # stopped anyway: a moment still first lets the gyro's bias be measured
                yield from self._hold(self.cfg.localization.turn_dwell_s)
                yield from self._turn_to(target)
            if self.map.node(move.to_node).tagged:
                # expected from the start of the move: the reader may reach the tag a
                # little before the axle reaches the node
                self._nodes.expect(move.to_node)
            x0, y0 = self.map.position_m(move.from_node)
            x1, y1 = self.map.position_m(move.to_node)
            segment = Segment(x0, y0, x1, y1)
            self._corridor = CorridorTagWatch(
                [(t.id, d) for t, d in self.map.tags_along(move.from_node, move.to_node)])
            self._corridor_segment = segment
            arc = self.map.arc(move.from_node, move.to_node)
            if arc is not None:
                self._corridor_width = arc.width_m
            self.phase = "following"
            try:
                yield from self._follow_segment(segment, nxt is None or nxt.turn != Turn.STRAIGHT,
                                                corridor=(move.from_node, move.to_node))
            finally:
                self._settle_corridor_tags()
            self._arrived_at(move.to_node, target)
            heading = move.heading
        if self.map.node(route[-1]).tagged:
            yield from self._await_tag(route[-1])
        return heading

    # ------------------------------------------------------------------ tags

    def _arrived_at(self, node_id: str, heading: float) -> None:
        """The move onto `node_id` is done: if its tag is unread, it is missed a little
        further on, by how sure the estimate is of where the robot is along the way."""
        rfid = self.cfg.rfid
        margin = max(0.0, miss_margin_m(self._pose(), heading, rfid.read_range_m,
                                        self.cfg.localization.miss_sigmas)
                     - rfid.reader_offset_m)
        self._nodes.arrived(node_id, self._inputs().distance_m, margin)

    def _travel_heading(self, node_id: str) -> float:
        x, y = self.map.position_m(node_id)
        pose = self._pose()
        return math.atan2(y - pose.y, x - pose.x)

    def _settle_corridor_tags(self) -> None:
        """The move is over: its corridor tags still ahead were not passed (re-plan) or
        were passed unread (arrived)."""
        watch, self._corridor = self._corridor, None
        if watch is not None and self._arrived_on_segment():
            self._corridor_missed(watch.passed(math.inf, 0.0))

    def _arrived_on_segment(self) -> bool:
        segment = self._corridor_segment
        if segment is None:
            return False
        along = segment.progress(self._pose())[0]
        return along >= segment.length - ARRIVAL_TOLERANCE_M - 0.05

    def _corridor_missed(self, tags: list[str], search: bool = False) -> None:
        """Count and report corridor tags passed unread; `search`: after a restart, the
        first of them is searched for (TagMissed) when the heading is too uncertain to
        drive on."""
        pose = self._pose()
        lost_heading = (search and self.resume is not None
                        and pose.sigma_theta > SEARCH_MISSED_CORRIDOR_TAG_RAD)
        for tag in tags:
            self.result.tags_expected += 1
            self.result.corridor_tags_missed.append(tag)
            detail = ("searching for it: the heading is not known well enough to drive on"
                      if lost_heading else "driving on")
            self._emit("corridor_tag_missed", "warning", tag=tag,
                       sigma_m=round(pose.sigma_max(), 3),
                       sigma_heading_deg=round(math.degrees(pose.sigma_theta), 2),
                       searching=lost_heading, detail=detail)
            if lost_heading:
                raise TagMissed(tag)

    def _watch_corridor_tags(self) -> None:
        watch, segment = self._corridor, self._corridor_segment
        if watch is None or segment is None:
            return
        pose = self._pose()
        antenna_along = segment.progress(pose)[0] + self.cfg.rfid.reader_offset_m
        margin = miss_margin_m(pose, segment.heading, self.cfg.rfid.read_range_m,
                               self.cfg.localization.miss_sigmas)
        self._corridor_missed(watch.passed(antenna_along, margin), search=True)

    def _await_tag(self, node_id: str) -> Flow:
        """Stopped on a node whose tag is still expected: give it a moment to be read, then
        settle the verdict (verified by _observe, or missed)."""
        until = self._inputs().now + self.cfg.runtime.tag_grace_s
        while node_id in self._nodes.pending and self._inputs().now < until:
            yield from self._tick((0.0, 0.0))
        if self._nodes.take(node_id):
            self._missed(node_id)
            raise TagMissed(node_id)

    def _observe(self, obs: NodeObservation) -> None:
        result = self.result
        tag = obs.tag.node_id
        again = self._last_read is not None and self._last_read[0] == tag
        if self.map.is_tag(tag) and not again:
            self._last_read = (tag, self._inputs().distance_m)
        if result.visited and result.visited[-1] == tag:
            return  # the same tag again (resting on it)
        if again and self.map.corridor_tag(tag) is not None:
            return  # a corridor tag read again (a side probe backed over it)
        if self._nodes.take(tag):
            if self.phase != "verifying_source":
                result.tags_expected += 1
                result.tags_first_pass += 1
            result.visited.append(tag)
            self._check_code(obs)
            self._emit("node_verified", node=tag, recalibrated=obs.recalibrated,
                       correction_m=None if math.isnan(obs.correction_m)
                       else round(obs.correction_m, 3), pose=self._pose_fields())
            return
        skipped = self._corridor.read(tag) if self._corridor is not None else None
        if skipped is not None:
            self._corridor_missed(skipped)
            result.tags_expected += 1
            result.tags_first_pass += 1
            self._emit("corridor_tag_read", "debug", tag=tag, recalibrated=obs.recalibrated,
                       correction_m=None if math.isnan(obs.correction_m)
                       else round(obs.correction_m, 3))
            return
        self._emit("unexpected_tag", "warning", node=tag, expected=sorted(self._nodes.pending))

    def _check_code(self, obs: NodeObservation) -> None:
        """A tag that carries a Table 1 code must carry the one its node has on this mission."""
        route = self._mission_route
        if obs.tag.code is None or obs.tag.node_id not in route:
            return
        expected = code_for_route_position(route.index(obs.tag.node_id), len(route))
        if obs.tag.code != expected:
            self.result.code_mismatches.append(obs.tag.node_id)
            self._emit("tag_code_mismatch", "warning", node=obs.tag.node_id,
                       code=obs.tag.code, expected=expected,
                       detail="the node id is trusted; re-provision the tag")

    def _missed(self, node_id: str) -> None:
        if self.phase != "verifying_source":
            self.result.tags_expected += 1
        self.result.tags_missed.append(node_id)
        self._emit("tag_missed", "warning", node=node_id,
                   sigma_m=round(self._pose().sigma_max(), 3),
                   detail="its tag was not read: relocating")

    # ------------------------------------------------------------------ relocation

    def _relocate(self, missed: str, max_rounds: int | None = None) -> Flow:
        """The paper's relocation: scan at >= 200 RPM until any known tag is read, for at
        most `relocation_timeout_s`, over the region where the tag can be; the pose is then
        re-seated on that tag. A tag read on the way back to where the missed one should
        be ends the search too. `max_rounds`: a search that may fail (a corridor tag's),
        given up after that many sweeps of its region: None is returned."""
        rfid, robot = self.cfg.rfid, self.cfg.robot
        self._nodes.clear()
        self._corridor = None
        self.result.relocations += 1
        phase, self.phase = self.phase, "relocating"
        started = self._inputs().now
        self._searching = True
        try:
            yield from self._back_to(missed)  # the tag is most likely where the estimate puts it
            pose = self._pose()
            axis = HEADING_RAD[nearest_heading(pose.theta)]
            k = self.cfg.localization.search_sigmas
            # across the corridor, no farther than the axle can be without meeting the wall
            reach = max(0.0, self._corridor_width / 2 - robot.radius_m)
            region = (k * pose.sigma_along(axis) + rfid.read_range_m,
                      min(k * pose.sigma_along(axis + math.pi / 2), reach) + rfid.read_range_m)
            centre = self.map.tag_position_m(missed)
            search = ShuttleSearch(rfid.relocation_rpm, robot.wheel_diameter_m,
                                   robot.track_width_m, centre, axis,
                                   max(0.02, 1.5 * rfid.read_range_m), region[0], region[1],
                                   self.free_space,
                                   robot.radius_m + SCAN_WALL_MARGIN_M
                                   + min(pose.sigma_max(), SCAN_SIGMA_CAP_M),
                                   turn_rate_rps=robot.turn_rate_rps)
            self._scan = _Scan(missed, search, pose.sigma_max(), region, max_rounds is None)
            self._emit("relocation_started", "warning", missed=missed,
                       scan_rpm=rfid.relocation_rpm, timeout_s=rfid.relocation_timeout_s,
                       centre=[round(c, 3) for c in centre], sigma_m=round(pose.sigma_max(), 3),
                       region_m=[round(r, 3) for r in region],
                       axis_deg=round(math.degrees(axis)),
                       sweep_s=round(search.time_to_sweep(), 1))
            while self._inputs().now - started < rfid.relocation_timeout_s:
                if max_rounds is not None and search.rounds >= max_rounds:
                    break
                yield from self._tick(self._scan_command())
            self._record_scan(missed, None, started)
            if max_rounds is not None:
                self._emit("corridor_search_gave_up", "warning", tag=missed,
                           rounds=search.rounds, detail="driving on to the corridor's end")
                return None
            raise MissionFailed(f"lost: no tag read in a {rfid.relocation_timeout_s:g} s "
                                f"relocation scan after missing the tag of {missed!r}")
        except _TagFound as found:
            self._check_code(found.observation)
            return self._relocated(missed, found.observation.tag.node_id, started)
        finally:
            self._searching = False
            self._scan = None
            self.phase = phase

    def _scan_command(self) -> tuple[float, float]:
        scan = self._scan
        assert scan is not None
        pose = self._pose()
        return scan.search.wheel_rpm((pose.x, pose.y, pose.theta))

    def _relocated(self, missed: str, found: str, started: float) -> str:
        now = self._inputs().now
        self._reset = PoseReset(found, now)
        record = self._record_scan(missed, found, started)
        if not self.result.visited or self.result.visited[-1] != found:
            self.result.visited.append(found)
        x, y = self.map.tag_position_m(found)  # where the pose reset puts the antenna
        self._emit("relocated", node=found, scan_s=record["scan_s"],
                   searched_m=record["searched_m"],
                   pose={"x": round(x, 4), "y": round(y, 4),
                         "heading_deg": round(math.degrees(self._pose().theta), 2),
                         "sigma_m": round(self.cfg.rfid.read_range_m, 4)})
        return found

    def _record_scan(self, missed: str, found: str | None, started: float) -> dict[str, Any]:
        """What the search covered: the spiral's radius reached around where the tag should
        be (0 when a tag was read on the way there), against the region it had to cover."""
        scan = self._scan
        now = self._inputs().now
        if scan is None:  # read on the way to where the tag should be
            searched, sigma, region = (0.0, 0.0), self._pose().sigma_max(), None
        else:
            searched, sigma, region = scan.search.searching, scan.sigma_m, scan.region
        record = {"missed": missed, "found": found, "scan_s": round(now - started, 2),
                  "searched_m": round(searched[0], 3),
                  "searched_across_m": round(searched[1], 3), "sigma_m": round(sigma, 3),
                  "region_m": None if region is None else [round(r, 3) for r in region],
                  "rounds": 0 if scan is None else scan.search.rounds}
        self.result.relocation_scans.append(record)
        if found is None:
            self._emit("relocation_failed", "error" if scan is None or
                       scan.fatal else "warning", **record)
        return record

    # ------------------------------------------------------------------ driving

    def _back_to(self, node_id: str) -> Flow:
        """To a node, or a tag (a resumed mission's scan may start from a corridor tag)."""
        pose = self._pose()
        x, y = self.map.tag_position_m(node_id)
        if pose.distance_to(x, y) < 0.05:
            return
        segment = Segment(pose.x, pose.y, x, y)
        yield from self._turn_to(segment.heading)
        yield from self._follow_segment(segment, stop_at_end=True)

    def _turn_to(self, theta: float) -> Flow:
        """Turn in place to heading `theta`; a turn-around goes the way that undoes the
        net rotation so far (driving/follower.py: planned_turn)."""
        last = self._pose().theta
        remaining = planned_turn(wrap(theta - last), self._rotation_rad)
        while True:
            heading = self._pose().theta
            remaining -= wrap(heading - last)
            last = heading
            omega, done = turn_rate(remaining, self.cfg.robot.turn_rate_rps)
            if done:
                yield from self._tick((0.0, 0.0))
                return
            yield from self._tick(self._twist(0.0, omega))

    def _follow_segment(self, segment: Segment, stop_at_end: bool,
                        corridor: tuple[str, str] | None = None) -> Flow:
        robot = self.cfg.robot
        if self.avoider is not None:
            self.avoider.reset()
        self._way_blocked.stop(self._inputs().now)
        while True:
            inp = self._inputs()
            pose = inp.pose
            probe = self._probe_due(pose)
            if probe is not None:
                yield from self._probe_side(*probe, segment)
                continue
            cap = self._obstacle_speed_cap(inp)
            if cap == 0.0:
                yield from self._tick((0.0, 0.0))
                continue
            if self.avoider is not None:
                out = self.avoider.step(pose, inp.velocity, segment, stop_at_end, inp.now)
                for name, fields in self.avoider.take_events():  # giving way to a person
                    self._emit(name, corridor=corridor and list(corridor), **fields)
                if out is not None:
                    if segment.progress(pose)[0] >= segment.length - ARRIVAL_TOLERANCE_M:
                        return
                    yield from self._tick(self._steer_around(out, inp.now, corridor))
                    continue
            v, omega, arrived = follow_command(pose, segment, robot.cruise_speed_mps,
                                               robot.max_accel_mps2, robot.turn_rate_rps,
                                               stop_at_end, cap)
            if arrived:
                if stop_at_end:
                    yield from self._tick((0.0, 0.0))
                return
            yield from self._tick(self._twist(v, omega))

    # ------------------------------------------------------------------ side probe

    def _probe_due(self, pose: Pose) -> tuple[str, tuple[str, float], ProbePlan] | None:
        """A probe to run now: the pose is ambiguous between the two sides of the tag
        just passed (localization/hypotheses.py publishes the runner-up as its rival)."""
        if (not self.cfg.localization.side_probe or pose.rival is None
                or self._last_read is None or self._searching):
            return None
        tag, _ = key = self._last_read
        if self._probes.get(key, 0) >= MAX_PROBES_PER_PASS:
            return None
        rival = pose.rival
        if math.hypot(pose.x - rival[0], pose.y - rival[1]) < PROBE_MIN_SEPARATION_M:
            return None
        plan = self._plan_probe(pose, tag)
        if plan is None:
            self._probes[key] = MAX_PROBES_PER_PASS  # nothing to learn from this pass
            return None
        return tag, key, plan

    def _probe_side(self, tag: str, key: tuple[str, float], plan: ProbePlan,
                    segment: Segment) -> Flow:
        """Stop, turn a few degrees, back over the tag along the slanted line, turn back
        (driving/side_probe.py); the localizer weighs the back pass against both sides."""
        self._probes[key] = self._probes.get(key, 0) + 1
        self.result.side_probes += 1
        phase, self.phase = self.phase, "probing_side"
        yield from self._come_to_rest()
        pose = self._pose()
        plan = self._plan_probe(pose, tag) or plan  # re-planned from where it stopped
        self._emit("side_probe", tag=tag, turn_deg=round(math.degrees(plan.turn_rad), 1),
                   back_m=round(plan.back_m, 3),
                   offsets_m=[round(plan.offset_best_m, 3), round(plan.offset_rival_m, 3)])
        heading = pose.theta + plan.turn_rad
        yield from self._turn_to(heading)
        x0, y0 = self._pose().x, self._pose().y
        until = self._inputs().now + PROBE_STEP_TIMEOUT_S
        while self._inputs().now < until:
            p = self._pose()
            backed = -((p.x - x0) * math.cos(heading) + (p.y - y0) * math.sin(heading))
            if backed >= plan.back_m:
                break
            omega = max(-self.cfg.robot.turn_rate_rps,
                        min(self.cfg.robot.turn_rate_rps, K_HEADING * wrap(heading - p.theta)))
            yield from self._tick(self._twist(-PROBE_SPEED_MPS, omega))
        yield from self._come_to_rest()
        yield from self._turn_to(segment.heading)
        self.phase = phase

    def _plan_probe(self, pose: Pose, tag: str) -> ProbePlan | None:
        if pose.rival is None:
            return None
        rfid = self.cfg.rfid
        return plan_probe((pose.x, pose.y, pose.theta), pose.rival,
                          self.map.tag_position_m(tag), rfid.reader_offset_m,
                          rfid.read_range_m)

    def _come_to_rest(self) -> Flow:
        """Wheels stopped until the robot stands (PROBE_STEP_TIMEOUT_S at most)."""
        until = self._inputs().now + PROBE_STEP_TIMEOUT_S
        while abs(self._inputs().velocity[0]) > 0.01 and self._inputs().now < until:
            yield from self._tick((0.0, 0.0))

    def _steer_around(self, out: Any, now: float,
                      corridor: tuple[str, str] | None) -> tuple[float, float]:
        """The local planner's command; a way blocked for too long closes the corridor."""
        if out.status is PlannerStatus.BLOCKED:
            if self._way_blocked.start(now):
                self._emit("way_blocked", "warning", corridor=corridor and list(corridor),
                           reason=out.reason)
            if self._way_blocked.running_for(now) >= self.cfg.runtime.replan_after_blocked_s:
                self._way_blocked.stop(now)
                if corridor is None:  # driving back to a node, and that way is shut too
                    raise MissionFailed("trapped: the way back to the last node is blocked")
                raise CorridorBlocked(*corridor)
            return (0.0, 0.0)
        self._way_blocked.stop(now)
        return self._twist(out.v, out.omega)

    def _obstacle_speed_cap(self, inp: MissionInputs) -> float | None:
        """0 when the robot must stop; a speed limit near an obstacle; None when clear."""
        report = inp.obstacles
        stale = report is None or report.age(inp.now) > self.cfg.runtime.obstacle_report_max_age_s
        state = PathState.UNKNOWN if report is None or stale else report.state
        if self.avoider is not None and report is not None and not stale:
            # the local planner decides how to get past what the camera sees
            self.avoider.observe(report, inp.pose)
            if state is PathState.BLOCKED:
                state = PathState.CLEAR
        if (state is PathState.CLEAR and self._path_blocked.since is not None
                and report is not None and report.nearest is not None
                and forward_and_lateral(report.nearest)[0]
                <= self.cfg.robot.stop_distance_m + CLEAR_HYSTERESIS_M):
            state = PathState.BLOCKED  # not clear until clearly clear: no creeping stop-go
        if state is not PathState.CLEAR:
            self._note_blocked(inp.now, state, report)
            return 0.0
        waited = self._path_blocked.stop(inp.now)
        if waited is not None:
            self._emit("path_clear", waited_s=round(waited, 2))
        if report is None or report.nearest is None or self.avoider is not None:
            return None
        robot = self.cfg.robot
        ahead = forward_and_lateral(report.nearest)[0]
        fraction = (ahead - robot.stop_distance_m) / (robot.slow_distance_m - robot.stop_distance_m)
        return robot.cruise_speed_mps * max(0.15, min(1.0, fraction))

    def _note_blocked(self, now: float, state: PathState, report: ObstacleReport | None) -> None:
        if self._path_blocked.start(now):
            nearest = report.nearest if report is not None else None
            self._emit("path_blocked", "warning", state=state.value,
                       obstacle=None if nearest is None else nearest.cls,
                       distance_m=None if nearest is None else round(nearest.distance_m, 2))
        if self._path_blocked.running_for(now) > self.cfg.runtime.blocked_timeout_s:
            raise MissionFailed(
                f"path blocked for more than {self.cfg.runtime.blocked_timeout_s:g} s")

    def _hold(self, seconds: float) -> Flow:
        until = self._inputs().now + seconds
        while self._inputs().now < until:
            yield from self._tick((0.0, 0.0))

    # ------------------------------------------------------------------ plumbing

    def _tick(self, wheel_rpm: tuple[float, float]) -> Generator[tuple[float, float],
                                                                   MissionInputs, MissionInputs]:
        """Hand out one period's command, take in the next period's inputs, and settle what
        they say about tags and time."""
        inp = yield wheel_rpm
        if self._searching:
            found = next((o for o in inp.observations if self.map.is_tag(o.tag.node_id)), None)
            if found is not None:
                raise _TagFound(found)
        for obs in inp.observations:
            self._observe(obs)
        self._watch_corridor_tags()
        missed = self._nodes.overdue(inp.distance_m)
        if missed is not None:
            self._missed(missed)
            raise TagMissed(missed)
        if inp.now > self._deadline:
            raise MissionFailed(
                f"mission took longer than {self.cfg.runtime.mission_timeout_s:g} s")
        return inp

    def _pose_fields(self) -> dict[str, float]:
        """The estimate, as the journal records it with a verification."""
        pose = self._pose()
        return {"x": round(pose.x, 4), "y": round(pose.y, 4),
                "heading_deg": round(math.degrees(pose.theta), 2),
                "sigma_m": round(pose.sigma_max(), 4)}

    def _inputs(self) -> MissionInputs:
        assert self.inp is not None, "step() sets the inputs before the flow runs"
        return self.inp

    def _pose(self) -> Pose:
        return self._inputs().pose

    def _twist(self, v: float, omega: float) -> tuple[float, float]:
        robot = self.cfg.robot
        return wheel_rpm_from_twist(v, omega, robot.wheel_diameter_m, robot.track_width_m)
