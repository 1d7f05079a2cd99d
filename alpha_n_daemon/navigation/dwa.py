"""Dynamic Window Approach (Fox, Burgard, Thrun 1997), vectorised, with an APF score term.

One call of `evaluate`:

1. the *dynamic window*: the (v, omega) pairs inside the robot's limits that the current
   (v, omega) can reach within one control period at the configured accelerations;
2. a grid of samples in it, each rolled out as a constant-velocity unicycle arc over the
   horizon, all samples x all steps at once;
3. admissibility: a rollout is rejected when it comes closer than robot radius + margin to
   an obstacle (obstacles may move: their positions are predicted at each step) or to the
   boundary of free space, unless the robot can still brake to a stop before that point
   (Fox's v <= sqrt(2 * dist * decel), with one control period of reaction time). When the
   robot is already inside the margin (an obstacle appeared close), the bar is its current
   clearance, so it may move but not get closer;
4. score = weighted sum of heading (facing the waypoint at the rollout's end), clearance,
   speed and the APF alignment, each term divided by its largest value over the admissible
   rollouts (the literature's normalisation, which keeps a term's weight meaningful
   whatever its units);
5. preference filters drop rollouts that disagree with a committed side of an obstacle, a
   locked turn direction, and (last) rollouts that reach the keep-out distance within the
   horizon (admissible only thanks to braking), each only when some admissible rollout
   agrees, so they can never turn a drivable situation into a blocked one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from alpha_n_daemon.navigation.apf import Vortex, apf_force
from alpha_n_daemon.navigation.config import AvoidanceConfig
from alpha_n_daemon.navigation.geometry import FreeSpace
from alpha_n_daemon.navigation.kinematics import unicycle_arcs, wrap_angle


@dataclass(frozen=True, slots=True)
class DynamicWindow:
    """Reachable velocities for the next control period."""

    v_lo: float
    v_hi: float
    w_lo: float
    w_hi: float


@dataclass(frozen=True, slots=True)
class SideConstraint:
    """Pass the obstacle at `point` on `side` (+1: keep it on the robot's right)."""

    point: tuple[float, float]
    side: int


@dataclass(frozen=True, slots=True)
class DriveLimit:
    """Differential-drive coupling: |v| + |omega| * track/2 must not exceed the wheel speed."""

    track_width_m: float
    max_wheel_speed_mps: float

    @classmethod
    def from_wheels(
        cls, wheel_diameter_m: float, track_width_m: float, max_wheel_rpm: float
    ) -> DriveLimit:
        """The limit of wheels of this diameter turning at most max_wheel_rpm."""
        if wheel_diameter_m <= 0 or track_width_m <= 0 or max_wheel_rpm <= 0:
            raise ValueError(
                "DriveLimit.from_wheels: wheel_diameter_m, track_width_m and max_wheel_rpm "
                f"must be > 0 (got {wheel_diameter_m}, {track_width_m}, {max_wheel_rpm})"
            )
        return cls(track_width_m, max_wheel_rpm / 60.0 * math.pi * wheel_diameter_m)


@dataclass(frozen=True)
class DwaResult:
    """What `evaluate` decided, with the per-sample arrays for diagnostics and tests."""

    v: float
    w: float
    found: bool  # False: no admissible rollout; (v, w) is then a full-braking command
    samples_v: np.ndarray
    samples_w: np.ndarray
    admissible: np.ndarray
    score: np.ndarray  # -inf where not admissible or filtered out
    min_clearance: np.ndarray  # per rollout, centre-to-nearest-surface (m)
    best_index: int | None
    side_filter_fallback: bool  # a side constraint was given but no rollout honoured it
    current_clearance: float


def ramp(current: float, target: float, max_step: float) -> float:
    """Move `current` towards `target` by at most `max_step` (acceleration limiting)."""
    return current + max(-max_step, min(max_step, target - current))


def dynamic_window(
    v0: float, w0: float, cfg: AvoidanceConfig, v_cap: float | None = None
) -> DynamicWindow:
    """Velocities reachable within one control period, clipped to the limits.

    Forward speeds only: reversing is a recovery behaviour, not a DWA choice. If the robot is
    still rolling backwards the window is the one braking step towards 0. `v_cap` lowers the
    top (e.g. to stop at the waypoint) but never below what braking can reach.
    """
    T = cfg.control_period_s
    dv, dw = cfg.max_accel_mps2 * T, cfg.max_yaw_accel_rps2 * T
    if v0 < 0.0:
        v_lo = v_hi = min(0.0, v0 + dv)
    else:
        v_lo = max(0.0, v0 - dv)
        v_hi = max(v_lo, min(cfg.max_speed_mps, v0 + dv))
        if v_cap is not None:
            v_hi = max(v_lo, min(v_hi, v_cap))
    wmax = cfg.max_yaw_rate_rps
    w_lo = max(-wmax, w0 - dw)
    w_hi = min(wmax, w0 + dw)
    if w_lo > w_hi:  # measured |w0| above the limit: brake towards it
        w_lo = w_hi = ramp(w0, math.copysign(wmax, w0), dw)
    return DynamicWindow(v_lo, v_hi, w_lo, w_hi)


def sample_window(
    win: DynamicWindow, cfg: AvoidanceConfig
) -> tuple[np.ndarray, np.ndarray]:
    """A grid of (v, w) samples (K,) covering the window; includes w = 0 when reachable.

    Yaw rates are ordered by |w| so that exact score ties go to the straighter rollout.
    """
    vs = _grid(win.v_lo, win.v_hi, cfg.v_samples)
    ws = _grid(win.w_lo, win.w_hi, cfg.w_samples)
    if win.w_lo <= 0.0 <= win.w_hi and min(abs(w) for w in ws) > 1e-12:
        ws.append(0.0)
    ws.sort(key=lambda w: (abs(w), w))
    v_arr = np.repeat(np.array(vs), len(ws))
    w_arr = np.tile(np.array(ws), len(vs))
    return v_arr, w_arr


def _grid(lo: float, hi: float, n: int) -> list[float]:
    """n evenly spaced values from lo to hi, or just [lo] when the range is empty."""
    if hi - lo < 1e-12:
        return [lo]
    step = (hi - lo) / (n - 1)
    return [lo + k * step for k in range(n)]


def as_obstacles(obstacles: np.ndarray | None) -> np.ndarray:
    """Obstacles as an (N, 5) float array [x, y, radius, vx, vy] (velocity 0 if not given)."""
    if obstacles is None:
        return np.zeros((0, 5))
    arr = np.asarray(obstacles, dtype=float)
    if arr.size == 0:
        return np.zeros((0, 5))
    if arr.ndim != 2 or arr.shape[1] not in (3, 5):
        raise ValueError(
            f"obstacles must be an (N, 3) [x, y, r] or (N, 5) [x, y, r, vx, vy] array, "
            f"got shape {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        raise ValueError("obstacles contain NaN or infinite values")
    if np.any(arr[:, 2] < 0.0):
        raise ValueError("obstacle radii must be >= 0")
    if arr.shape[1] == 3:
        arr = np.concatenate([arr, np.zeros((len(arr), 2))], axis=1)
    return arr


def clearance_at(
    points: np.ndarray,
    t: np.ndarray | float,
    obstacles: np.ndarray,
    free_space: FreeSpace,
) -> np.ndarray:
    """Centre-to-nearest-surface distance at points (..., S, 2) at times t (S,) or scalar.

    Obstacles are moved along their velocity to each time; walls do not move.
    """
    pts = np.asarray(points, dtype=float)
    clear = free_space.clearance(pts)
    if len(obstacles):
        t_arr = np.broadcast_to(np.asarray(t, dtype=float), pts.shape[-2:-1])
        # (N, S): each obstacle's predicted centre at each step; obstacles on the first axis
        # so the min over them is a fast elementwise reduce (see geometry.segment_offsets_mp)
        ox = obstacles[:, 0:1] + obstacles[:, 3:4] * t_arr[None, :]
        oy = obstacles[:, 1:2] + obstacles[:, 4:5] * t_arr[None, :]
        extra = (1,) * (pts.ndim - 2)
        ox = ox.reshape((len(obstacles),) + extra + t_arr.shape)
        oy = oy.reshape((len(obstacles),) + extra + t_arr.shape)
        r = obstacles[:, 2].reshape((len(obstacles),) + (1,) * (pts.ndim - 1))
        dx = pts[..., 0][None] - ox
        dy = pts[..., 1][None] - oy
        d = np.sqrt(dx * dx + dy * dy) - r
        clear = np.minimum(clear, np.minimum.reduce(d, axis=0))
    return clear


def evaluate(
    pose: tuple[float, float, float],
    velocity: tuple[float, float],
    goal: tuple[float, float],
    obstacles: np.ndarray,
    free_space: FreeSpace,
    cfg: AvoidanceConfig,
    *,
    v_cap: float | None = None,
    vortex: Vortex | None = None,
    side: SideConstraint | None = None,
    turn_lock: int = 0,
    drive_limit: DriveLimit | None = None,
) -> DwaResult:
    """Pick the best admissible (v, omega) for the next control period (see module doc).

    obstacles: (N, 5) from `as_obstacles`; free_space: preferably already cropped around the
    robot with `FreeSpace.local`.
    """
    x0, y0, th0 = pose
    v0, w0 = velocity
    win = dynamic_window(v0, w0, cfg, v_cap)
    v, w = sample_window(win, cfg)
    steps = cfg.rollout_steps
    t = cfg.dt_s * np.arange(1, steps + 1)
    xs, ys, ths = unicycle_arcs(x0, y0, th0, v, w, t)
    pts = np.stack([xs, ys], axis=-1)  # (K, S, 2)

    clear = clearance_at(pts, t, obstacles, free_space)  # (K, S)
    # A rollout ends where it reaches the goal: the robot stops there or turns to the next
    # waypoint, so what lies beyond (the dead-end wall behind a node) must not slow it.
    gx, gy = goal
    at_goal = np.hypot(xs - gx, ys - gy) <= cfg.arrival_tolerance_m
    reaches = at_goal.any(axis=1)
    beyond = np.cumsum(at_goal, axis=1) > 1
    clear = np.where(beyond, np.inf, clear)
    c0 = float(
        clearance_at(np.array([[x0, y0]]), np.zeros(1), obstacles, free_space)[0]
    )
    keep_out = cfg.keep_out_m
    bar = keep_out if c0 >= keep_out else c0 - 1e-3

    hit = clear < bar
    any_hit = hit.any(axis=1)
    first = np.argmax(hit, axis=1)  # index of the first step below the bar
    speed = np.abs(v)
    free_run = speed * cfg.dt_s * first  # distance driven before that step
    brakeable = speed * speed <= 2.0 * cfg.max_accel_mps2 * np.maximum(
        free_run - speed * cfg.control_period_s, 0.0
    )
    admissible = ~any_hit | brakeable
    if drive_limit is not None:
        wheel = speed + np.abs(w) * 0.5 * drive_limit.track_width_m
        admissible &= wheel <= drive_limit.max_wheel_speed_mps + 1e-9
    min_clear = clear.min(axis=1)

    n = len(v)
    score = np.full(n, -np.inf)
    if not admissible.any():
        T = cfg.control_period_s
        return DwaResult(
            v=ramp(v0, 0.0, cfg.max_accel_mps2 * T),
            w=ramp(w0, 0.0, cfg.max_yaw_accel_rps2 * T),
            found=False,
            samples_v=v,
            samples_w=w,
            admissible=admissible,
            score=score,
            min_clearance=min_clear,
            best_index=None,
            side_filter_fallback=False,
            current_clearance=c0,
        )

    xe, ye, the = xs[:, -1], ys[:, -1], ths[:, -1]
    # heading: facing the goal from where the rollout ends; rollouts that pass over the goal
    # have done their job whatever their final heading.
    err = np.abs(wrap_angle(np.arctan2(gy - ye, gx - xe) - the))
    heading = 1.0 - err / math.pi
    heading = np.where(reaches, 1.0, heading)

    # measured from the keep-out distance: grazing the margin earns nothing
    clearance = (
        np.clip(min_clear - keep_out, 0.0, cfg.clearance_cap_m) / cfg.clearance_cap_m
    )
    speed_term = np.clip(v, 0.0, None) / cfg.max_speed_mps

    ends = np.stack([xe, ye], axis=1)
    obs_end = obstacles
    if len(obstacles):
        obs_end = obstacles.copy()
        obs_end[:, :2] += obstacles[:, 3:5] * t[-1]
    force = apf_force(
        ends,
        np.array([gx, gy]),
        obs_end,
        free_space.walls,
        cfg.robot_radius_m,
        cfg.apf,
        vortex,
    )
    fnorm = np.hypot(force[:, 0], force[:, 1])
    cos = (force[:, 0] * np.cos(the) + force[:, 1] * np.sin(the)) / np.maximum(
        fnorm, 1e-12
    )
    # Where attraction and repulsion (nearly) cancel, the field's direction is noise (an APF
    # local minimum): weigh the alignment by the force's strength relative to the full pull
    # so the term fades to neutral there and heading/speed decide.
    full_pull = cfg.apf.attraction_gain * cfg.apf.attraction_saturation_m
    confidence = np.clip(fnorm / full_pull, 0.0, 1.0)
    potential = np.where(fnorm > 1e-9, 0.5 * (1.0 + cos * confidence), 0.5)
    potential = np.where(reaches, 1.0, potential)  # past the goal the field points back

    wts = cfg.weights
    total = np.zeros(n)
    for weight, term in (
        (wts.heading, heading),
        (wts.clearance, clearance),
        (wts.speed, speed_term),
        (wts.potential, potential),
    ):
        top = term[admissible].max()
        if weight > 0.0 and top > 1e-12:
            total += weight * term / top

    keep = admissible.copy()
    fallback = False
    if side is not None:
        ox, oy = side.point
        qx = (xe - x0) + 0.05 * np.cos(the)
        qy = (ye - y0) + 0.05 * np.sin(the)
        cross = (ox - x0) * qy - (oy - y0) * qx
        agrees = side.side * cross >= -1e-6
        if (keep & agrees).any():
            keep &= agrees
        else:
            fallback = True
    if turn_lock:
        agrees = turn_lock * w >= -0.05
        if (keep & agrees).any():
            keep &= agrees
    # Prefer rollouts that stay clear for the whole horizon over those admissible only
    # because the robot could still brake: following the latter drives the robot up to the
    # keep-out distance, where every forward motion is ruled out (a DWA dead end).
    clean = keep & ~any_hit
    if clean.any():
        keep = clean

    score = np.where(keep, total, -np.inf)
    best = int(np.argmax(score))
    return DwaResult(
        v=float(v[best]),
        w=float(w[best]),
        found=True,
        samples_v=v,
        samples_w=w,
        admissible=admissible,
        score=score,
        min_clearance=min_clear,
        best_index=best,
        side_filter_fallback=fallback,
        current_clearance=c0,
    )
