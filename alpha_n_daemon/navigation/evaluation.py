"""Closed-loop kinematic harness for the local planner (tests and the benchmark script).

A deliberately small world: an ideal unicycle that does exactly what the planner commands
for one control period (the planner already respects the acceleration limits; the harness
records how much it changed per step so tests can check that), circular obstacles that
stand still or walk along straight lines, corridor walls from `FreeSpace`, and an executor
stand-in that hands out the route's waypoints one after another. Perception is either
perfect (every obstacle, with its true velocity) or a camera cone feeding `ObstacleMemory`.

Contact is judged by the harness itself from the true geometry, independently of the
planner's own clearance computation.
"""

from __future__ import annotations

import math
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from itertools import pairwise
from typing import Literal

import numpy as np

from alpha_n_daemon.navigation.config import AvoidanceConfig
from alpha_n_daemon.navigation.geometry import CorridorSpec, FreeSpace
from alpha_n_daemon.navigation.kinematics import integrate_pose, wrap_angle
from alpha_n_daemon.navigation.local_planner import LocalPlanner, PlannerStatus
from alpha_n_daemon.navigation.obstacle_memory import ObstacleMemory


@dataclass(frozen=True, slots=True)
class MovingObstacle:
    """A disc that walks from `start` at `velocity` between t_start and t_stop."""

    start: tuple[float, float]
    velocity: tuple[float, float]
    radius: float
    t_start: float = 0.0
    t_stop: float = math.inf

    def position(self, t: float) -> tuple[float, float]:
        tau = min(max(t, self.t_start), self.t_stop) - self.t_start
        return self.start[0] + self.velocity[0] * tau, self.start[1] + self.velocity[
            1
        ] * tau

    def velocity_at(self, t: float) -> tuple[float, float]:
        return self.velocity if self.t_start <= t < self.t_stop else (0.0, 0.0)


@dataclass(frozen=True)
class Scenario:
    name: str
    corridors: tuple[CorridorSpec, ...]
    start: tuple[float, float, float]
    waypoints: tuple[tuple[float, float], ...]
    static: np.ndarray = field(
        default_factory=lambda: np.zeros((0, 3))
    )  # (N, 3) x, y, r
    moving: tuple[MovingObstacle, ...] = ()
    time_limit_s: float = 60.0

    def free_space(self) -> FreeSpace:
        return FreeSpace.from_corridors(self.corridors)

    def obstacles_at(self, t: float) -> np.ndarray:
        """True obstacles at time t as (N, 5) [x, y, r, vx, vy]."""
        rows = [
            (x, y, r, 0.0, 0.0) for x, y, r in np.asarray(self.static).reshape(-1, 3)
        ]
        for m in self.moving:
            px, py = m.position(t)
            vx, vy = m.velocity_at(t)
            rows.append((px, py, m.radius, vx, vy))
        return np.array(rows, dtype=float).reshape(-1, 5)


@dataclass(frozen=True, slots=True)
class Camera:
    """A forward cone: what the simulated detector can see."""

    fov_rad: float = math.radians(62.0)  # Pi camera v2 horizontal field of view
    range_m: float = 3.0


@dataclass
class RunResult:
    reached: bool
    contact: bool
    min_clearance_m: (
        float  # robot surface to nearest obstacle surface or wall, whole run
    )
    path_length_m: float
    time_s: float
    steps: int
    first_blocked_s: float | None  # first step reported BLOCKED
    exhausted: bool  # ended in the planner's sticky BLOCKED
    final_speed: float
    max_dv: float  # largest per-step change of the commanded v (acceleration check)
    max_dw: float
    status_counts: Counter[PlannerStatus]
    step_times_s: np.ndarray  # wall-clock time of each planner step
    step_cpu_s: (
        np.ndarray
    )  # CPU time of each step (immune to a busy machine's preemption)
    trajectory: np.ndarray  # (T, 6): t, x, y, heading, v, omega (commanded)
    statuses: list[PlannerStatus]
    committed_sides: list[int]


def run_scenario(
    scenario: Scenario,
    cfg: AvoidanceConfig | None = None,
    *,
    planner: LocalPlanner | None = None,
    perception: Literal["truth", "memory"] = "truth",
    camera: Camera | None = None,
    stop_when_exhausted: bool = True,
) -> RunResult:
    """Drive the scenario closed-loop until the last waypoint, the time limit, or (with
    stop_when_exhausted) the planner giving up."""
    cfg = cfg or AvoidanceConfig()
    planner = planner or LocalPlanner(cfg)
    camera = camera or Camera()
    memory = ObstacleMemory(cfg.memory) if perception == "memory" else None
    space = scenario.free_space()
    T = cfg.control_period_s
    pose = scenario.start
    v = w = 0.0
    wp_i = 0
    t = 0.0
    min_clear = math.inf
    path = 0.0
    statuses: list[PlannerStatus] = []
    sides: list[int] = []
    traj = []
    times = []
    cpu = []  # CPU time of the step's thread: wall time minus preemption by other work
    first_blocked = None
    reached = contact = False
    max_dv = max_dw = 0.0
    steps = 0
    while t <= scenario.time_limit_s:
        truth = scenario.obstacles_at(t)
        clear = _true_clearance(pose, truth, space, cfg.robot_radius_m)
        min_clear = min(min_clear, clear)
        if clear <= 0.0:
            contact = True
        if memory is not None:
            seen = _camera_view(pose, truth, camera)
            for x, y, r in seen:
                memory.add((x, y), r, t, "camera")
            memory.clear_in_view(pose, camera.fov_rad, camera.range_m, t, seen)
            obstacles = memory.obstacles(t)
        else:
            obstacles = truth
        last = wp_i == len(scenario.waypoints) - 1
        t0, c0 = time.perf_counter(), time.thread_time()
        out = planner.step(
            pose,
            (v, w),
            scenario.waypoints[wp_i],
            obstacles,
            space,
            t,
            stop_at_waypoint=last,
        )
        times.append(time.perf_counter() - t0)
        cpu.append(time.thread_time() - c0)
        steps += 1
        statuses.append(out.status)
        sides.append(planner.committed_side)
        max_dv = max(max_dv, abs(out.v - v))
        max_dw = max(max_dw, abs(out.omega - w))
        traj.append((t, pose[0], pose[1], pose[2], out.v, out.omega))
        if out.status is PlannerStatus.BLOCKED and first_blocked is None:
            first_blocked = t
        if out.status is PlannerStatus.ARRIVED:
            if last:
                reached = True
                break
            wp_i += 1
        if (
            stop_when_exhausted
            and planner.exhausted
            and abs(out.v) < 1e-9
            and abs(out.omega) < 1e-9
        ):
            break
        v, w = out.v, out.omega
        new_pose = integrate_pose(pose, v, w, T)
        path += math.hypot(new_pose[0] - pose[0], new_pose[1] - pose[1])
        pose = new_pose
        t = round(t + T, 9)
    return RunResult(
        reached=reached,
        contact=contact,
        min_clearance_m=min_clear,
        path_length_m=path,
        time_s=t,
        steps=steps,
        first_blocked_s=first_blocked,
        exhausted=planner.exhausted,
        final_speed=abs(v),
        max_dv=max_dv,
        max_dw=max_dw,
        status_counts=Counter(statuses),
        step_times_s=np.array(times),
        step_cpu_s=np.array(cpu),
        trajectory=np.array(traj).reshape(-1, 6),
        statuses=statuses,
        committed_sides=sides,
    )


def _true_clearance(
    pose: Sequence[float], truth: np.ndarray, space: FreeSpace, robot_radius: float
) -> float:
    p = np.array([[pose[0], pose[1]]])
    c = float(space.clearance(p)[0]) - robot_radius
    if len(truth):
        d = (
            np.hypot(truth[:, 0] - pose[0], truth[:, 1] - pose[1])
            - truth[:, 2]
            - robot_radius
        )
        c = min(c, float(d.min()))
    return c


def _camera_view(pose: Sequence[float], truth: np.ndarray, cam: Camera) -> np.ndarray:
    """Obstacles whose centre is in the cone and not hidden behind a nearer one: (M, 3)."""
    x, y, th = pose
    rel = truth[:, :2] - (x, y)
    rng = np.hypot(rel[:, 0], rel[:, 1])
    brg = np.arctan2(rel[:, 1], rel[:, 0])
    vis = (rng <= cam.range_m) & (np.abs(wrap_angle(brg - th)) <= 0.5 * cam.fov_rad)
    half = np.arcsin(np.clip(truth[:, 2] / np.maximum(rng, 1e-9), 0.0, 1.0))
    out = []
    for i in np.flatnonzero(vis):
        nearer = (
            vis
            & (rng < rng[i] - truth[i, 2])
            & (np.abs(wrap_angle(brg - brg[i])) < half)
        )
        if not nearer.any():
            out.append(truth[i, :3])
    return np.array(out).reshape(-1, 3)


# --------------------------------------------------------------------------- scenarios


def cluttered_route(
    seed: int,
    *,
    legs: int = 1,
    leg_length_m: float = 5.0,
    width_m: float = 1.2,
    obstacles_per_leg: tuple[int, int] = (1, 3),
    radius_range_m: tuple[float, float] = (0.08, 0.2),
    min_gap_m: float = 0.5,
    spacing_m: float = 1.4,
    with_obstacles: bool = True,
) -> Scenario:
    """A seeded route of straight corridor legs (alternating east / north turns) with boxes.

    Each box leaves at least one gap of `min_gap_m` to a wall (the robot needs
    2 x (radius + margin)), boxes on one leg are `spacing_m` apart along it and stay clear of
    the junctions, so every generated route is passable.
    """
    rng = np.random.default_rng(seed)
    nodes = [(0.0, 0.0)]
    for k in range(legs):
        x, y = nodes[-1]
        nodes.append((x + leg_length_m, y) if k % 2 == 0 else (x, y + leg_length_m))
    corridors = tuple(CorridorSpec(a, b, width_m) for a, b in pairwise(nodes))
    boxes = []
    half = 0.5 * width_m
    for a, b in pairwise(nodes):
        if not with_obstacles:
            break
        ax, ay = a
        ux, uy = (b[0] - a[0]) / leg_length_m, (b[1] - a[1]) / leg_length_m
        nx, ny = -uy, ux
        n_obs = int(rng.integers(obstacles_per_leg[0], obstacles_per_leg[1] + 1))
        lo, hi = 1.2, leg_length_m - 1.2
        slots = max(1, int((hi - lo) // spacing_m) + 1)
        n_obs = min(n_obs, slots)
        first = rng.uniform(lo, hi - (n_obs - 1) * spacing_m)
        for j in range(n_obs):
            s = first + j * spacing_m + rng.uniform(0.0, 0.1)
            r = float(rng.uniform(*radius_range_m))
            # lateral offset so that at least one side leaves min_gap_m
            left_ok = (-half + r, half - min_gap_m - r)  # gap on the left (+n) side
            right_ok = (-half + min_gap_m + r, half - r)
            choices = [iv for iv in (left_ok, right_ok) if iv[1] >= iv[0]]
            lo_o, hi_o = choices[int(rng.integers(len(choices)))]
            off = float(rng.uniform(lo_o, hi_o))
            boxes.append((ax + ux * s + nx * off, ay + uy * s + ny * off, r))
    return Scenario(
        name=f"cluttered-{seed}",
        corridors=corridors,
        start=(0.0, 0.0, 0.0),
        waypoints=tuple(nodes[1:]),
        static=np.array(boxes, dtype=float).reshape(-1, 3),
        time_limit_s=legs * leg_length_m / 0.1,
    )


def straight_corridor(
    length_m: float = 10.0,
    width_m: float = 1.2,
    static: Sequence[tuple[float, float, float]] = (),
    moving: Sequence[MovingObstacle] = (),
    time_limit_s: float = 80.0,
) -> Scenario:
    """An east-going corridor from (0, 0) to (length, 0) with the given obstacles."""
    return Scenario(
        name="straight",
        corridors=(CorridorSpec((0.0, 0.0), (length_m, 0.0), width_m),),
        start=(0.0, 0.0, 0.0),
        waypoints=((length_m, 0.0),),
        static=np.array(static, dtype=float).reshape(-1, 3),
        moving=tuple(moving),
        time_limit_s=time_limit_s,
    )
