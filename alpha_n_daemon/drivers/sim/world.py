"""One simulated world shared by the simulated motors, RFID reader and camera.

The world is integrated lazily: every driver call first brings it up to the event loop's
current time (`sync`), in small fixed sub-steps, from the duties the motors were last given.
That keeps it exact under virtual time (the clock may jump by two minutes at once) and
deterministic for a seed (one numpy Generator, consumed in a fixed order).

Physics, deliberately simple but with the errors that matter to the robot:
- each wheel is a DC motor: first-order speed response to its duty (time constant
  `motor_tau_s`, free speed `free_rpm` at full duty);
- each wheel's ground speed differs from its rim speed by a slowly varying slip (an
  Ornstein-Uhlenbeck process), so odometry drifts the way it does on a real floor;
- the wheels are not what the config says (UMBmark's systematic errors): their effective
  diameters differ from each other and from `wheel_diameter_m`, and the effective track
  differs from `track_width_m`; the odometry does not know by how much;
- the encoder counts the rim, quantised to counts, with a little read noise;
- the robot moves by differential-drive kinematics from the two ground speeds;
- tags lie at the map's nodes and along its corridors; obstacles are discs placed in grid
  coordinates, standing or walking to a goal; the corridors' sides are walls (touching one is
  a collision).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import structlog

from alpha_n_daemon.config import AlphaNConfig
from alpha_n_daemon.navigation.geometry import free_space_from_floor_map
from alpha_n_daemon.planning.floor_map import FloorMap
from alpha_n_daemon.rfid.payload import encode_payload

log = structlog.get_logger("sim")

SUBSTEP_S = 0.005
WALL_CHECK_EVERY = 10  # sub-steps between wall-contact checks (50 ms: 15 mm at cruise)


@dataclass
class SimWheel:
    duty: float = 0.0
    rpm: float = 0.0  # rim speed
    revolutions: float = 0.0  # rim revolutions, cumulative
    slip: float = 0.0  # ground speed = rim speed x (1 + slip)
    last_edge_t: float | None = None
    edge_interval_s: float | None = None


@dataclass(frozen=True)
class SimTag:
    node_id: str
    x: float
    y: float
    uid: bytes
    block: bytes


@dataclass
class SimObstacleState:
    x: float  # where it is now
    y: float
    radius_m: float
    cls: str
    appear_at_s: float
    remove_at_s: float | None
    start: tuple[float, float] = (0.0, 0.0)
    goal: tuple[float, float] | None = None  # a walker heads here at speed_mps
    speed_mps: float = 0.0
    in_contact: bool = False

    def present(self, t: float) -> bool:
        return t >= self.appear_at_s and (self.remove_at_s is None or t < self.remove_at_s)

    def move_to_time(self, t: float) -> None:
        if self.goal is None or t < self.appear_at_s:
            return
        (x0, y0), (x1, y1) = self.start, self.goal
        length = math.hypot(x1 - x0, y1 - y0)
        f = 1.0 if length == 0 else min(1.0, self.speed_mps * (t - self.appear_at_s) / length)
        self.x, self.y = x0 + f * (x1 - x0), y0 + f * (y1 - y0)

    @property
    def velocity(self) -> tuple[float, float]:
        if self.goal is None or (self.x, self.y) == self.goal:
            return 0.0, 0.0
        dx, dy = self.goal[0] - self.start[0], self.goal[1] - self.start[1]
        n = math.hypot(dx, dy)
        return self.speed_mps * dx / n, self.speed_mps * dy / n


@dataclass
class SimWorld:
    cfg: AlphaNConfig
    floor_map: FloorMap
    clock: Callable[[], float]
    counts_per_rev: float
    free_rpm: float
    motor_tau_s: float = 0.06
    x: float = 0.0
    y: float = 0.0
    theta: float = 0.0
    t: float = field(init=False)
    left: SimWheel = field(default_factory=SimWheel)
    right: SimWheel = field(default_factory=SimWheel)
    collisions: int = 0
    distance_m: float = 0.0
    yaw_total: float = 0.0  # heading change since the start, unwrapped (radians)
    tags: list[SimTag] = field(default_factory=list)
    obstacles: list[SimObstacleState] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.t = self.clock()
        self.rng = np.random.default_rng(self.cfg.simulation.seed)
        sim = self.cfg.simulation
        untagged = set(sim.missing_tags)
        for node in self.floor_map.nodes:
            if node.id in untagged or not node.tagged:
                continue
            x, y = self.floor_map.position_m(node.id)
            uid = (0xA0000000 + node.index * 7919).to_bytes(4, "big")
            self.tags.append(SimTag(node.id, x, y, uid,
                                    encode_payload(node.id, sim.tag_codes.get(node.id))))
        for i, corridor_tag in enumerate(self.floor_map.corridor_tags):
            if corridor_tag.id in untagged:
                continue
            uid = (0xB0000000 + i * 7919).to_bytes(4, "big")
            self.tags.append(SimTag(corridor_tag.id, corridor_tag.x, corridor_tag.y, uid,
                                    encode_payload(corridor_tag.id,
                                                   sim.tag_codes.get(corridor_tag.id),
                                                   corridor=True)))
        # The real wheels: right/left ground travel per rim revolution, and the real track.
        scale = math.pi * self.cfg.robot.wheel_diameter_m * (1.0 + sim.wheel_scale_error)
        half_ratio = 0.5 * sim.wheel_diameter_ratio_error
        self._metres_per_rev = (scale * (1.0 - half_ratio), scale * (1.0 + half_ratio))
        self._track_m = self.cfg.robot.track_width_m * (1.0 + sim.track_error)
        cell = self.floor_map.cell_size_m
        for ob in sim.obstacles:
            start = (ob.col * cell, -ob.row * cell)
            # (the config allows both of to_row / to_col or neither)
            goal = (None if ob.to_row is None or ob.to_col is None
                    else (ob.to_col * cell, -ob.to_row * cell))
            self.obstacles.append(SimObstacleState(
                start[0], start[1], ob.radius_m, ob.cls, ob.appear_at_s, ob.remove_at_s,
                start=start, goal=goal, speed_mps=ob.speed_mps))
        # The walls are the corridors' sides: driving into one is a collision too.
        self.free_space = free_space_from_floor_map(self.floor_map)
        self.wall_contacts = 0
        #: smallest gap between the robot's footprint and an obstacle since the last take
        self.min_obstacle_gap_m = math.inf
        #: ... where and when: (t, robot x, y, obstacle x, y, obstacle's class)
        self.min_obstacle_gap_at: tuple[float, float, float, float, float, str] | None = None
        self._touching_wall = False
        self._steps = 0

    @classmethod
    def at_node(cls, cfg: AlphaNConfig, floor_map: FloorMap, clock: Callable[[], float],
                node_id: str, theta: float, counts_per_rev: float, free_rpm: float) -> SimWorld:
        world = cls(cfg, floor_map, clock, counts_per_rev, free_rpm)
        world.x, world.y = floor_map.position_m(node_id)
        world.theta = theta
        return world

    def ground_velocity(self) -> tuple[float, float]:
        """(forward m/s, yaw rad/s) the wheels turn at now, as of the last sync, slip left
        out."""
        ground_l = self.left.rpm / 60.0 * self._metres_per_rev[0]
        ground_r = self.right.rpm / 60.0 * self._metres_per_rev[1]
        return 0.5 * (ground_l + ground_r), (ground_r - ground_l) / self._track_m

    def coast(self, v: float, omega: float) -> None:
        """Where the robot rolls on from (v, omega) with the motors unpowered: each wheel's
        speed decays with the motor's time constant, so it covers v*tau and turns omega*tau
        (a power cut; the daemon's restart finds it there)."""
        tau = self.motor_tau_s
        mid = self.theta + 0.5 * omega * tau
        self.x += v * tau * math.cos(mid)
        self.y += v * tau * math.sin(mid)
        self.theta = math.remainder(self.theta + omega * tau, math.tau)

    # ------------------------------------------------------------------ integration

    def sync(self) -> None:
        """Integrate from the last sync to the loop's current time."""
        now = self.clock()
        if self.t < now - 1e-12:
            self._step(now)

    def _step(self, now: float) -> None:
        """Integrate from `self.t` to `now` in sub-steps of SUBSTEP_S (the last one shorter).

        The simulator's hot path: the state lives in locals for the run and the per-sub-step
        constants are computed once per distinct dt; the arithmetic, and the order of the
        random draws (left wheel, right wheel, sub-step by sub-step), are those of
        integrating each sub-step on its own, so a seed gives bit-for-bit the same world.
        """
        sim = self.cfg.simulation
        normal = self.rng.standard_normal
        left, right = self.left, self.right
        mpr_left, mpr_right = self._metres_per_rev
        counts_per_rev, tau, track = self.counts_per_rev, self.motor_tau_s, self._track_m
        slip_correlation_s, wheel_slip = sim.slip_correlation_s, sim.wheel_slip
        target_left, target_right = left.duty * self.free_rpm, right.duty * self.free_rpm
        rpm_l, rev_l, slip_l = left.rpm, left.revolutions, left.slip
        rpm_r, rev_r, slip_r = right.rpm, right.revolutions, right.slip
        x, y, theta, travelled = self.x, self.y, self.theta, self.distance_m
        yaw = self.yaw_total
        t, steps = self.t, self._steps
        obstacles = bool(self.obstacles)
        floor, ceil, exp, sqrt = math.floor, math.ceil, math.exp, math.sqrt
        sin, cos, atan2 = math.sin, math.cos, math.atan2
        last_dt = None
        decay = noise = gain = 0.0
        while t < now - 1e-12:
            dt = now - t
            if dt >= SUBSTEP_S:
                dt = SUBSTEP_S
            if dt != last_dt:
                decay = exp(-dt / slip_correlation_s)
                noise = wheel_slip * sqrt(1.0 - decay * decay)
                gain = 1.0 - exp(-dt / tau)  # first-order motor response over dt
                last_dt = dt
            # left wheel: motor, encoder edge, slip
            rpm_l += (target_left - rpm_l) * gain
            before = rev_l * counts_per_rev
            rps_l = rpm_l / 60.0
            rev_l += rps_l * dt
            after = rev_l * counts_per_rev
            if floor(before) != floor(after):  # an encoder edge in this sub-step
                frac = (ceil(before) - before) / max(abs(after - before), 1e-12)
                edge_t = t + min(1.0, abs(frac)) * dt
                if left.last_edge_t is not None:
                    left.edge_interval_s = edge_t - left.last_edge_t
                left.last_edge_t = edge_t
            slip_l = slip_l * decay + noise * normal()
            ground_l = rps_l * mpr_left * (1.0 + slip_l)
            # right wheel
            rpm_r += (target_right - rpm_r) * gain
            before = rev_r * counts_per_rev
            rps_r = rpm_r / 60.0
            rev_r += rps_r * dt
            after = rev_r * counts_per_rev
            if floor(before) != floor(after):
                frac = (ceil(before) - before) / max(abs(after - before), 1e-12)
                edge_t = t + min(1.0, abs(frac)) * dt
                if right.last_edge_t is not None:
                    right.edge_interval_s = edge_t - right.last_edge_t
                right.last_edge_t = edge_t
            slip_r = slip_r * decay + noise * normal()
            ground_r = rps_r * mpr_right * (1.0 + slip_r)
            # differential-drive kinematics (midpoint heading)
            v = 0.5 * (ground_l + ground_r)
            omega = (ground_r - ground_l) / track
            mid_theta = theta + 0.5 * omega * dt
            x += v * cos(mid_theta) * dt
            y += v * sin(mid_theta) * dt
            turned = omega * dt
            ahead = theta + turned
            theta = atan2(sin(ahead), cos(ahead))
            yaw += turned  # unwrapped: what a gyro integrates
            travelled += abs(v) * dt
            steps += 1
            check_walls = steps % WALL_CHECK_EVERY == 0
            if obstacles or check_walls:  # contacts at this pose, at the sub-step's start time
                self.x, self.y, self.theta, self.t = x, y, theta, t
                self.yaw_total, self.distance_m = yaw, travelled
                left.rpm, right.rpm = rpm_l, rpm_r  # a contact's log line gives the speed
                self._check_contacts(check_walls)
            t += dt
        left.rpm, left.revolutions, left.slip = rpm_l, rev_l, slip_l
        right.rpm, right.revolutions, right.slip = rpm_r, rev_r, slip_r
        self.x, self.y, self.theta, self.distance_m = x, y, theta, travelled
        self.yaw_total = yaw
        self.t, self._steps = t, steps

    def _check_contacts(self, check_walls: bool = True) -> None:
        """Contacts at the current pose and time: obstacles (each sub-step) and, when
        `check_walls` (every WALL_CHECK_EVERY sub-steps), the corridor walls."""
        x, y, t = self.x, self.y, self.t
        robot_radius = self.cfg.robot.radius_m
        for ob in self.obstacles:
            if ob.goal is not None:  # a walker; a standing obstacle stays where it is
                ob.move_to_time(t)
            touching = False
            if ob.present(t):
                distance = math.hypot(ob.x - x, ob.y - y)
                touching = distance < (ob.radius_m + robot_radius)
                gap = distance - ob.radius_m - robot_radius
                if gap < self.min_obstacle_gap_m:
                    self.min_obstacle_gap_m = gap
                    self.min_obstacle_gap_at = (t, x, y, ob.x, ob.y, ob.cls)
            if touching and not ob.in_contact:
                self.collisions += 1
                self._log_contact(ob.cls)
            ob.in_contact = touching
        if not check_walls:
            return
        # The clearance (signed distance to the walls) changes by at most the distance moved:
        # while the last one computed, give or take the distance from where it was, stays on
        # one side of the footprint's radius by a margin, the answer is known without
        # computing it; only near that radius is it computed (same answers, a fraction of
        # the numpy calls).
        probe = getattr(self, "_wall_probe", None)
        moved = math.inf if probe is None else math.hypot(x - probe[0], y - probe[1])
        if probe is not None and probe[2] - moved > robot_radius + 1e-6:
            touching = False
        elif probe is not None and probe[2] + moved < robot_radius - 1e-6:
            touching = True
        else:
            clearance = float(self.free_space.clearance(np.array([[x, y]]))[0])
            self._wall_probe = (x, y, clearance)
            touching = clearance < robot_radius
        if touching and not self._touching_wall:
            self.wall_contacts += 1
            self.collisions += 1
            self._log_contact("wall")
        self._touching_wall = touching

    def _log_contact(self, what: str) -> None:
        speed = 0.5 * abs(self.left.rpm + self.right.rpm) / 60.0 * math.pi * \
            self.cfg.robot.wheel_diameter_m
        log.warning("sim_contact", touched=what, x=round(self.x, 3), y=round(self.y, 3),
                    speed_mps=round(speed, 3), detail="the simulated robot touched it")

    def take_min_obstacle_gap(self) -> float:
        """The smallest footprint-to-obstacle gap since the last call (inf: none seen)."""
        gap, self.min_obstacle_gap_m = self.min_obstacle_gap_m, math.inf
        self.min_obstacle_gap_at = None
        return gap

    # ------------------------------------------------------------------ sensors

    def encoder_counts(self, wheel: SimWheel) -> int:
        noise = self.cfg.simulation.encoder_noise_counts * float(self.rng.standard_normal())
        return math.floor(wheel.revolutions * self.counts_per_rev + noise)

    def edge_interval(self, wheel: SimWheel) -> float | None:
        if wheel.last_edge_t is None or wheel.edge_interval_s is None:
            return None
        if self.t - wheel.last_edge_t > 4 * wheel.edge_interval_s:
            return None  # stale: the wheel has slowed or stopped since
        return wheel.edge_interval_s

    def reader_position(self, offset_m: float) -> tuple[float, float]:
        return self.x + offset_m * math.cos(self.theta), self.y + offset_m * math.sin(self.theta)

    def present_obstacles(self) -> list[SimObstacleState]:
        return [ob for ob in self.obstacles if ob.present(self.t)]
