"""The local planner: one `step` per control period turns pose + world into (v, omega).

Layers, in the order `step` applies them:

1. arrival: within `arrival_tolerance_m` of the waypoint -> ARRIVED (braking);
2. a running recovery behaviour (wait / rotate in place / back up) -> RECOVERING;
3. progress watch: the waypoint has not come `min_progress_m` closer for `window_s` ->
   start the next recovery behaviour that has retries left (and flip a committed side: it
   did not work); none left -> BLOCKED, and the planner stays BLOCKED (braking to a stop)
   until `reset()` or a new waypoint;
4. side commitment: the nearest static obstacle in the way gets a side (the one with a gap
   the robot fits through; else the one needing less detour; a tie goes left), chosen once
   and kept until the obstacle is passed; switched only after the chosen side has had no
   admissible rollout for `side_switch_after_s`, or after a stall. It becomes a DWA filter
   and an APF vortex, so a centred obstacle cannot trap the robot in the symmetric
   (v, omega) = (0, 0) minimum and the robot does not swing between the two sides;
5. way blocked: when that obstacle leaves no gap on either side (walls and other obstacles
   counted), the robot stops `blocked_stop_distance_m` short of it and reports BLOCKED for as
   long as that holds; it drives on by itself if the way opens (people step aside);
6. oscillation watch: `oscillation_flips` reversals of the turn direction within
   `oscillation_window_s` lock the turn direction for `turn_lock_s`;
7. yielding (`yielding.py`): the speed is capped to stop before the strip a crossing person
   will sweep; with `stop_at_waypoint`, also to stop at the waypoint;
8. DWA + APF (`dwa.evaluate`): DRIVING with the best admissible command, or BLOCKED
   (braking) for this step when no rollout is admissible.

The executor times how long BLOCKED lasts to decide on re-planning, and calls `reset()`
when it re-plans. Every command respects the acceleration limits from the velocity passed
in. No randomness, no clock reads: `t` is the caller's clock, so the same inputs give the
same outputs.
"""

from __future__ import annotations

import enum
import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from alpha_n_daemon.navigation.apf import Vortex, apf_force
from alpha_n_daemon.navigation.config import AvoidanceConfig, RecoveryBehaviour
from alpha_n_daemon.navigation.dwa import (
    DriveLimit,
    DwaResult,
    SideConstraint,
    as_obstacles,
    clearance_at,
    evaluate,
    ramp,
)
from alpha_n_daemon.navigation.geometry import FreeSpace
from alpha_n_daemon.navigation.kinematics import wrap_angle
from alpha_n_daemon.navigation.yielding import MOVING_SPEED_MPS, yield_speed_cap


class PlannerStatus(enum.Enum):
    DRIVING = "driving"
    ARRIVED = "arrived"
    BLOCKED = "blocked"
    RECOVERING = "recovering"


@dataclass(frozen=True, slots=True)
class PlannerOutput:
    """The command for the next control period and why."""

    v: float
    omega: float
    status: PlannerStatus
    reason: str = ""


@dataclass(slots=True)
class _Recovery:
    behaviour: RecoveryBehaviour
    start_t: float
    start_xy: tuple[float, float]
    direction: float  # rotate: +1 counter-clockwise, -1 clockwise


@dataclass(slots=True)
class _Commit:
    point: tuple[float, float]
    radius: float
    side: int
    since_t: float
    unreachable_since: float | None = None
    switches: int = 0


class LocalPlanner:
    """Improved DWA + APF local planner with recovery; see the module docstring."""

    def __init__(
        self,
        cfg: AvoidanceConfig | None = None,
        *,
        drive_limit: DriveLimit | None = None,
    ) -> None:
        self.cfg = cfg or AvoidanceConfig()
        self.drive_limit = drive_limit
        self.last_result: DwaResult | None = None
        self.reset()

    # ------------------------------------------------------------------ state

    def reset(self) -> None:
        """Forget progress, recoveries, commitments: call after re-planning."""
        self._waypoint: tuple[float, float] | None = None
        self._anchor_d = math.inf
        self._anchor_t = 0.0
        self._recovery: _Recovery | None = None
        self._used: dict[str, int] = {b: 0 for b in ("wait", "rotate", "backup")}
        self._next_behaviour = 0
        self._exhausted = False
        self._d_after_recovery: float | None = None
        self._commit: _Commit | None = None
        self._turns: deque[tuple[float, int]] = deque()
        self._turn_lock = 0
        self._turn_lock_until = -math.inf
        self._way_blocked = False

    @property
    def committed_side(self) -> int:
        """+1 / -1 while passing an obstacle on a committed side, else 0."""
        return self._commit.side if self._commit else 0

    @property
    def exhausted(self) -> bool:
        """True once every recovery behaviour has used its retries (sticky BLOCKED)."""
        return self._exhausted

    # ------------------------------------------------------------------ the step

    def step(
        self,
        pose: tuple[float, float, float],
        velocity: tuple[float, float],
        waypoint: tuple[float, float],
        obstacles: np.ndarray | None = None,
        free_space: FreeSpace | None = None,
        t: float = 0.0,
        *,
        stop_at_waypoint: bool = True,
    ) -> PlannerOutput:
        """One control period: the (v, omega) to command now and the planner's status.

        pose (x, y, heading) and waypoint (x, y) in the map frame; velocity the measured
        (v, omega); obstacles (N, 3) [x, y, r] or (N, 5) with velocities; free_space the
        corridor map (None: open space); t the caller's clock in seconds.
        stop_at_waypoint: slow down to stop at the waypoint (False for a pass-through point).
        """
        cfg = self.cfg
        x, y, th = (float(c) for c in pose)
        v0, w0 = (float(c) for c in velocity)
        gx, gy = (float(c) for c in waypoint)
        if not all(math.isfinite(c) for c in (x, y, th, v0, w0, gx, gy, t)):
            raise ValueError(
                f"LocalPlanner.step: non-finite input pose={pose} velocity={velocity} "
                f"waypoint={waypoint} t={t}"
            )
        obs = as_obstacles(obstacles)
        space = free_space if free_space is not None else FreeSpace.unbounded()

        if (
            self._waypoint is None
            or math.hypot(gx - self._waypoint[0], gy - self._waypoint[1]) > 1e-3
        ):
            self._new_waypoint((gx, gy), t)
        d = math.hypot(gx - x, gy - y)

        if self._exhausted:
            return self._brake(v0, w0, PlannerStatus.BLOCKED, "recoveries exhausted")
        if d <= cfg.arrival_tolerance_m:
            self._recovery = None
            self._commit = None
            self._anchor_d, self._anchor_t = d, t
            return self._brake(v0, w0, PlannerStatus.ARRIVED, "within tolerance")

        # Crop the world to what a rollout (and the APF at its end) can touch; obstacles
        # also as far ahead as the side commitment looks.
        roll_reach = (
            cfg.max_speed_mps * cfg.horizon_s
            + max(cfg.apf.influence_distance_m, cfg.clearance_cap_m)
            + cfg.keep_out_m
        )
        wide_reach = max(
            roll_reach, cfg.commit_lookahead_m + 2.0 * cfg.keep_out_m + 0.8
        )
        local = space.local((x, y), roll_reach)
        if len(obs):
            moved = np.hypot(obs[:, 3], obs[:, 4]) * cfg.horizon_s
            near = (
                np.hypot(obs[:, 0] - x, obs[:, 1] - y) - obs[:, 2] - moved <= wide_reach
            )
            obs = obs[near]

        if self._recovery is not None:
            out = self._recovery_step((x, y, th), (v0, w0), obs, local, t)
            if out is not None:
                return out
            self._anchor_d, self._anchor_t = d, t
            self._d_after_recovery = d

        # progress watch
        if d < self._anchor_d - cfg.progress.min_progress_m:
            self._anchor_d, self._anchor_t = d, t
        if (
            self._d_after_recovery is not None
            and d < self._d_after_recovery - cfg.recovery.reset_after_progress_m
        ):
            self._used = {b: 0 for b in self._used}
            self._d_after_recovery = None
        if t - self._anchor_t >= cfg.progress.window_s:
            if self._commit is not None:
                # the committed side has not worked for a whole window: try the other one
                self._commit.side = -self._commit.side
                self._commit.switches += 1
            if self._start_recovery((x, y, th), (gx, gy), obs, local, t):
                out = self._recovery_step((x, y, th), (v0, w0), obs, local, t)
                if out is not None:
                    return out
            else:
                self._exhausted = True
                return self._brake(
                    v0, w0, PlannerStatus.BLOCKED, "recoveries exhausted"
                )

        # side commitment and turn lock
        blocked = (
            self._update_commit((x, y), (v0, w0), (gx, gy), obs, space, t) is not None
        )
        self._way_blocked = blocked
        if blocked:
            # Nothing to try: stop short of it and say so; the executor times this to
            # re-plan, and driving resumes by itself if the way opens (a person steps aside).
            self._anchor_t = t
            return self._brake(v0, w0, PlannerStatus.BLOCKED, "way blocked")
        vortex = side = None
        if self._commit is not None:
            idx = self._match(self._commit, obs)
            if idx is not None:
                vortex = Vortex(idx, self._commit.side)
            side = SideConstraint(self._commit.point, self._commit.side)
        turn_lock = self._turn_lock if t < self._turn_lock_until else 0

        v_cap = yield_speed_cap((x, y), (gx, gy), obs, cfg)
        if stop_at_waypoint:
            stop = math.sqrt(
                2.0 * cfg.max_accel_mps2 * max(d - 0.5 * cfg.arrival_tolerance_m, 0.0)
            )
            v_cap = stop if v_cap is None else min(v_cap, stop)
        res = evaluate(
            (x, y, th),
            (v0, w0),
            (gx, gy),
            obs,
            local,
            cfg,
            v_cap=v_cap,
            vortex=vortex,
            side=side,
            turn_lock=turn_lock,
            drive_limit=self.drive_limit,
        )
        self.last_result = res
        self._watch_side(res, t)
        if not res.found:
            return PlannerOutput(
                res.v, res.w, PlannerStatus.BLOCKED, "no admissible rollout"
            )
        self._watch_turns(res.w, t)
        return PlannerOutput(res.v, res.w, PlannerStatus.DRIVING)

    # ------------------------------------------------------------------ helpers

    def _new_waypoint(self, wp: tuple[float, float], t: float) -> None:
        self.reset()
        self._waypoint = wp
        self._anchor_t = t

    def _brake(
        self, v0: float, w0: float, status: PlannerStatus, reason: str
    ) -> PlannerOutput:
        T = self.cfg.control_period_s
        return PlannerOutput(
            ramp(v0, 0.0, self.cfg.max_accel_mps2 * T),
            ramp(w0, 0.0, self.cfg.max_yaw_accel_rps2 * T),
            status,
            reason,
        )

    # ---- recovery

    def _start_recovery(
        self,
        pose: tuple[float, float, float],
        goal: tuple[float, float],
        obs: np.ndarray,
        space: FreeSpace,
        t: float,
    ) -> bool:
        """Begin the next behaviour with retries left (round robin); False if none is left."""
        rec_cfg = self.cfg.recovery
        seq = rec_cfg.sequence
        for k in range(len(seq)):
            idx = (self._next_behaviour + k) % len(seq)
            behaviour = seq[idx]
            if self._used[behaviour] >= rec_cfg.max_retries(behaviour):
                continue
            self._used[behaviour] += 1
            if behaviour == "backup" and not self._backup_clear(
                pose, obs, space, rec_cfg.backup_distance_m
            ):
                continue  # the way back is not free: this try is spent, go to the next
            self._next_behaviour = idx + 1
            self._recovery = _Recovery(
                behaviour,
                t,
                (pose[0], pose[1]),
                self._rotate_direction(pose, goal, obs, space),
            )
            return True
        return False

    def _rotate_direction(
        self,
        pose: tuple[float, float, float],
        goal: tuple[float, float],
        obs: np.ndarray,
        space: FreeSpace,
    ) -> float:
        """Turn towards the committed side, else towards the APF force, else the goal."""
        if self._commit is not None:
            return float(self._commit.side)
        x, y, th = pose
        f = apf_force(
            np.array([[x, y]]),
            np.array(goal),
            obs,
            space.walls,
            self.cfg.robot_radius_m,
            self.cfg.apf,
        )[0]
        err = wrap_angle(math.atan2(f[1], f[0]) - th)
        if abs(err) < 1e-3:
            err = wrap_angle(math.atan2(goal[1] - y, goal[0] - x) - th)
        return 1.0 if err >= 0.0 else -1.0

    def _backup_clear(
        self,
        pose: tuple[float, float, float],
        obs: np.ndarray,
        space: FreeSpace,
        dist: float,
    ) -> bool:
        """True when backing straight up by `dist` keeps the keep-out distance (or does not
        make an already-too-small clearance worse)."""
        x, y, th = pose
        s = np.linspace(0.0, dist, max(2, math.ceil(dist / 0.02) + 1))
        pts = np.stack([x - s * math.cos(th), y - s * math.sin(th)], axis=1)
        speed = self.cfg.recovery.backup_speed_mps
        clear = clearance_at(pts[None, :, :], s / speed, obs, space)[0]
        bar = min(self.cfg.keep_out_m, clear[0] - 1e-3)
        return bool((clear[1:] >= bar).all())

    def _recovery_step(
        self,
        pose: tuple[float, float, float],
        vel: tuple[float, float],
        obs: np.ndarray,
        space: FreeSpace,
        t: float,
    ) -> PlannerOutput | None:
        """The command of the running behaviour, or None when it has just finished."""
        rec = self._recovery
        assert rec is not None
        cfg = self.cfg
        rc = cfg.recovery
        T = cfg.control_period_s
        dv, dw = cfg.max_accel_mps2 * T, cfg.max_yaw_accel_rps2 * T
        v0, w0 = vel
        elapsed = t - rec.start_t
        reason = f"recovery: {rec.behaviour}"
        if rec.behaviour == "wait":
            if elapsed >= rc.wait_duration_s:
                self._recovery = None  # over: the caller drives on
                return None
            return PlannerOutput(
                ramp(v0, 0.0, dv), ramp(w0, 0.0, dw), PlannerStatus.RECOVERING, reason
            )
        if rec.behaviour == "rotate":
            if elapsed >= rc.rotate_duration_s:
                self._recovery = None  # over: the caller drives on
                return None
            w = ramp(w0, rec.direction * rc.rotate_yaw_rate_rps, dw)
            return PlannerOutput(ramp(v0, 0.0, dv), w, PlannerStatus.RECOVERING, reason)
        # backup
        moved = math.hypot(pose[0] - rec.start_xy[0], pose[1] - rec.start_xy[1])
        overtime = elapsed >= 2.0 * rc.backup_distance_m / rc.backup_speed_mps + 1.0
        if moved >= rc.backup_distance_m or overtime:
            self._recovery = None  # over: the caller drives on
            return None
        look = max(0.05, rc.backup_speed_mps * 0.5)
        if not self._backup_clear(pose, obs, space, look):
            self._recovery = None  # over: the caller drives on
            return None
        return PlannerOutput(
            ramp(v0, -rc.backup_speed_mps, dv),
            ramp(w0, 0.0, dw),
            PlannerStatus.RECOVERING,
            reason,
        )

    # ---- side commitment

    def _match(self, commit: _Commit, obs: np.ndarray) -> int | None:
        """Index of the obstacle that is the committed one (nearest, within 0.3 m)."""
        if not len(obs):
            return None
        d = np.hypot(obs[:, 0] - commit.point[0], obs[:, 1] - commit.point[1])
        i = int(np.argmin(d))
        return i if d[i] <= 0.3 + commit.radius else None

    def _update_commit(
        self,
        p: tuple[float, float],
        vel: tuple[float, float],
        g: tuple[float, float],
        obs: np.ndarray,
        space: FreeSpace,
        t: float,
    ) -> int | None:
        """Keep, release or make the side commitment; returns the index of an obstacle that
        blocks the way fully and is close (see `_blocker_close`), or None.

        Fully blocked: the nearest static obstacle on the straight way to the waypoint has
        no gap the robot fits through on either side (walls and other obstacles counted).
        """
        cfg = self.cfg
        px, py = p
        gx, gy = g
        dist = math.hypot(gx - px, gy - py)
        ux, uy = (gx - px) / dist, (gy - py) / dist
        if len(obs):
            static = np.hypot(obs[:, 3], obs[:, 4]) < MOVING_SPEED_MPS
        else:
            static = np.zeros(0, dtype=bool)
        if self._commit is not None:
            idx = self._match(self._commit, obs)
            if idx is None or not static[idx]:
                self._commit = None
            else:
                ox, oy, r = obs[idx, 0], obs[idx, 1], obs[idx, 2]
                along = (ox - px) * ux + (oy - py) * uy
                lateral = abs((ox - px) * uy - (oy - py) * ux)
                band = r + cfg.keep_out_m + 0.4
                if along <= 0.0 or along > dist + r or lateral > band:
                    self._commit = None  # passed, beyond the goal, or well off the way
                else:
                    self._commit.point = (float(ox), float(oy))
                    self._commit.radius = float(r)
        if not len(obs):
            return None
        along = (obs[:, 0] - px) * ux + (obs[:, 1] - py) * uy
        lateral = (obs[:, 0] - px) * uy - (
            obs[:, 1] - py
        ) * ux  # > 0: obstacle right of the way
        blocking = (
            static
            & (along > 0.0)
            & (along < min(cfg.commit_lookahead_m, dist + cfg.keep_out_m))
            & (np.abs(lateral) < obs[:, 2] + cfg.keep_out_m + 0.05)
        )
        if not blocking.any():
            return None
        cand = np.flatnonzero(blocking)
        surface = np.hypot(obs[cand, 0] - px, obs[cand, 1] - py) - obs[cand, 2]
        i = int(cand[np.argmin(surface)])
        close = self._blocker_close(p, vel, obs[i])
        if self._commit is not None and not close:
            return None  # the gaps are not needed: skip probing them
        gaps = self._gaps(i, (ux, uy), obs, space)
        if self._commit is None:
            side = self._choose_side(gaps, float(lateral[i]))
            self._commit = _Commit(
                (float(obs[i, 0]), float(obs[i, 1])), float(obs[i, 2]), side, t
            )
        return i if close and max(gaps.values()) < 2.0 * cfg.keep_out_m else None

    def _gaps(
        self, i: int, u: tuple[float, float], obs: np.ndarray, space: FreeSpace
    ) -> dict[int, float]:
        """Free width beside obstacle i on each side of the way (+1 left, -1 right), probed
        along the way's normal from the obstacle's surface to the next wall or obstacle."""
        cfg = self.cfg
        ox, oy, r = obs[i, 0], obs[i, 1], obs[i, 2]
        nx, ny = -u[1], u[0]  # left normal of the way
        s = np.arange(0.0, 2.0 * cfg.keep_out_m + 0.6, 0.025)
        space = space.local((ox, oy), r + s[-1] + 0.05)  # the probes reach no further
        others = np.delete(obs, i, axis=0)
        gaps = {}
        for side in (1, -1):
            pts = np.stack([ox + side * nx * (r + s), oy + side * ny * (r + s)], axis=1)
            free = space.clearance(pts) > 0.0
            if len(others):
                d = (
                    np.hypot(
                        pts[:, 0, None] - others[None, :, 0],
                        pts[:, 1, None] - others[None, :, 1],
                    )
                    - others[None, :, 2]
                )
                free &= (d > 0.0).all(axis=1)
            blocked = np.flatnonzero(~free)
            # the last free probe, so the probe's resolution never makes a gap look wider
            gaps[side] = (
                float(s[blocked[0] - 1])
                if len(blocked) and blocked[0] > 0
                else (0.0 if len(blocked) else float(s[-1]))
            )
        return gaps

    def _blocker_close(
        self, p: tuple[float, float], vel: tuple[float, float], blocker: np.ndarray
    ) -> bool:
        """True once the blocking obstacle is within braking distance plus
        `blocked_stop_distance_m` of the robot's keep-out distance."""
        gap = (
            math.hypot(blocker[0] - p[0], blocker[1] - p[1])
            - blocker[2]
            - self.cfg.keep_out_m
        )
        v = max(vel[0], 0.0)
        braking = (
            v * v / (2.0 * self.cfg.max_accel_mps2) + v * self.cfg.control_period_s
        )
        # once stopped for it, stay stopped: without the hysteresis, braking shrinks the
        # braking distance, the blocker stops counting as close, the robot creeps on...
        hysteresis = 0.3 if self._way_blocked else 0.0
        return gap <= braking + self.cfg.blocked_stop_distance_m + hysteresis

    def _choose_side(self, gaps: dict[int, float], lateral: float) -> int:
        """+1: pass with the obstacle on the robot's right (go left), -1: the other side.

        A side whose gap fits the robot wins; if both or neither fit, the side needing less
        detour (the obstacle lies to the other side of the way), and for a centred obstacle
        the wider gap, ties to the left: deterministic.
        """
        need = 2.0 * self.cfg.keep_out_m
        fits = {sd: gaps[sd] >= need for sd in gaps}
        if fits[1] != fits[-1]:
            return 1 if fits[1] else -1
        if abs(lateral) > 0.05:
            return 1 if lateral > 0.0 else -1  # obstacle right of the way: go left
        return 1 if gaps[1] >= gaps[-1] else -1

    def _watch_side(self, res: DwaResult, t: float) -> None:
        """Switch the committed side only after it has been impossible for a while."""
        c = self._commit
        if c is None:
            return
        if not res.side_filter_fallback:
            c.unreachable_since = None
            return
        if c.unreachable_since is None:
            c.unreachable_since = t
        elif t - c.unreachable_since >= self.cfg.side_switch_after_s:
            c.side = -c.side
            c.switches += 1
            c.unreachable_since = None

    # ---- oscillation

    def _watch_turns(self, w: float, t: float) -> None:
        pc = self.cfg.progress
        if abs(w) < pc.oscillation_min_yaw_rate_rps:
            return
        sign = 1 if w > 0 else -1
        if self._turns and self._turns[-1][1] == sign:
            return
        self._turns.append((t, sign))
        while self._turns and t - self._turns[0][0] > pc.oscillation_window_s:
            self._turns.popleft()
        if len(self._turns) - 1 >= pc.oscillation_flips:
            self._turn_lock = sign
            self._turn_lock_until = t + pc.turn_lock_s
            self._turns.clear()
