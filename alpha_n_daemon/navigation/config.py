"""`[avoidance]` config section: the local planner (improved DWA + APF, paper section 7).

```toml
[avoidance]
robot_radius_m = 0.15
safety_margin_m = 0.05
max_speed_mps = 0.4
[avoidance.weights]
heading = 0.6
potential = 1.0
[avoidance.apf]
influence_distance_m = 0.5
[avoidance.progress]
window_s = 4.0
[avoidance.recovery]
sequence = ["wait", "rotate", "backup"]
[avoidance.memory]
ttl_s = 12.0
```

Defaults suit a small indoor robot: about 0.3 m across, 0.3-0.5 m/s, in corridors about
1.2 m wide. All lengths in metres, times in seconds, angles in radians.
"""

from __future__ import annotations

import math
from typing import Literal

from pydantic import Field, field_validator, model_validator

from alpha_n_daemon.config_base import StrictModel

RecoveryBehaviour = Literal["wait", "rotate", "backup"]


class DwaWeights(StrictModel):
    """`[avoidance.weights]`: how much each normalised DWA score term counts."""

    heading: float = Field(
        default=0.6, ge=0.0, le=100.0, description="facing the waypoint at rollout end"
    )
    clearance: float = Field(
        default=0.5, ge=0.0, le=100.0, description="distance kept from obstacles/walls"
    )
    speed: float = Field(default=0.6, ge=0.0, le=100.0, description="forward speed")
    potential: float = Field(
        default=1.0, ge=0.0, le=100.0, description="alignment of the rollout with the APF force"
    )

    @model_validator(mode="after")
    def _not_all_zero(self) -> DwaWeights:
        if self.heading + self.clearance + self.speed + self.potential <= 0.0:
            raise ValueError(
                "[avoidance.weights]: all of heading, clearance, speed, potential are 0; "
                "at least one must be > 0 or every rollout scores the same"
            )
        return self


class ApfConfig(StrictModel):
    """`[avoidance.apf]`: artificial potential field gains (Khatib-style repulsion)."""

    attraction_gain: float = Field(
        default=1.0, gt=0.0, le=1000.0, description="pull towards the waypoint"
    )
    attraction_saturation_m: float = Field(
        default=1.0,
        gt=0.0, le=100.0,
        description="quadratic well inside this distance of the waypoint, constant pull outside",
    )
    repulsion_gain: float = Field(
        default=0.05, ge=0.0, le=1000.0, description="push away from obstacles"
    )
    influence_distance_m: float = Field(
        default=0.5, gt=0.0, le=10.0, description="d0: no repulsion beyond this clearance"
    )
    min_distance_m: float = Field(
        default=0.02,
        gt=0.0, le=10.0,
        description="clearance floor in 1/d terms (keeps the force finite)",
    )
    vortex_gain: float = Field(
        default=1.5,
        ge=0.0, le=100.0,
        description="tangential push around the obstacle whose side is committed (x repulsion)",
    )

    @model_validator(mode="after")
    def _check(self) -> ApfConfig:
        if self.min_distance_m >= self.influence_distance_m:
            raise ValueError(
                f"[avoidance.apf] min_distance_m ({self.min_distance_m:g}) must be below "
                f"influence_distance_m ({self.influence_distance_m:g})"
            )
        return self


class ProgressConfig(StrictModel):
    """`[avoidance.progress]`: stall and oscillation detection."""

    window_s: float = Field(
        default=4.0, gt=0.0, le=600.0, description="no progress for this long triggers a recovery"
    )
    min_progress_m: float = Field(
        default=0.1,
        gt=0.0, le=100.0,
        description="the waypoint must come this much closer per window",
    )
    oscillation_window_s: float = Field(default=3.0, gt=0.0, le=600.0)
    oscillation_flips: int = Field(
        default=4,
        ge=2, le=1000,
        description="turn-direction reversals within the window that count as oscillation",
    )
    oscillation_min_yaw_rate_rps: float = Field(
        default=0.3,
        gt=0.0, le=20.0,
        description="yaw rates below this are steering noise, not turns",
    )
    turn_lock_s: float = Field(
        default=2.0,
        gt=0.0, le=600.0,
        description="after an oscillation, keep one turn direction this long",
    )


class RecoveryConfig(StrictModel):
    """`[avoidance.recovery]`: what the planner tries when it makes no progress.

    Each stall runs the next behaviour of `sequence` that has retries left; once every
    behaviour has used its retries the planner reports BLOCKED until reset.
    """

    sequence: tuple[RecoveryBehaviour, ...] = Field(
        default=("wait", "rotate", "backup")
    )
    wait_duration_s: float = Field(default=2.0, gt=0.0, le=600.0)
    wait_max_retries: int = Field(default=1, ge=0, le=100)
    rotate_duration_s: float = Field(default=2.0, gt=0.0, le=600.0)
    rotate_yaw_rate_rps: float = Field(default=0.8, gt=0.0, le=20.0)
    rotate_max_retries: int = Field(default=1, ge=0, le=100)
    backup_distance_m: float = Field(default=0.2, gt=0.0, le=10.0)
    backup_speed_mps: float = Field(default=0.1, gt=0.0, le=5.0)
    backup_max_retries: int = Field(default=1, ge=0, le=100)
    reset_after_progress_m: float = Field(
        default=0.5,
        gt=0.0, le=1000.0,
        description="this much progress after a recovery restores all retries",
    )

    @field_validator("sequence")
    @classmethod
    def _unique(cls, seq: tuple[str, ...]) -> tuple[str, ...]:
        if len(set(seq)) != len(seq):
            raise ValueError(
                f"[avoidance.recovery] sequence {list(seq)} names a behaviour twice"
            )
        return seq

    def max_retries(self, behaviour: RecoveryBehaviour) -> int:
        return {
            "wait": self.wait_max_retries,
            "rotate": self.rotate_max_retries,
            "backup": self.backup_max_retries,
        }[behaviour]


class ObstacleMemoryConfig(StrictModel):
    """`[avoidance.memory]`: the short-lived local obstacle memory."""

    ttl_s: float = Field(
        default=12.0,
        gt=0.0, le=3600.0,
        description="forget an obstacle not seen this long; long enough to remember one the "
        "robot is passing (out of the camera's view beside it): seen-free clearing is what "
        "removes obstacles that went away",
    )
    merge_distance_m: float = Field(
        default=0.3,
        gt=0.0, le=10.0,
        description="a sighting this close (surface to surface) to where a remembered "
        "obstacle should be updates it",
    )
    clear_when_seen_free: bool = Field(
        default=True,
        description="drop remembered obstacles that the camera sees free again",
    )
    clear_misses: int = Field(
        default=2,
        ge=1, le=1000,
        description="consecutive in-view misses before an obstacle is dropped",
    )
    position_alpha: float = Field(
        default=0.6,
        gt=0.0,
        le=1.0,
        description="weight of a new sighting against the predicted position",
    )
    track_velocity: bool = Field(
        default=True, description="estimate obstacle velocity from sightings"
    )
    velocity_window_s: float = Field(
        default=1.0,
        gt=0.0, le=60.0,
        description="velocity = slope of the sightings of this last window",
    )
    max_speed_mps: float = Field(
        default=2.0, gt=0.0, le=20.0, description="velocity estimates are clipped here"
    )
    velocity_deadband_mps: float = Field(
        default=0.1,
        ge=0.0, le=10.0,
        description="speeds below this are detection jitter: reported as 0",
    )
    velocity_hold_s: float = Field(
        default=2.0,
        gt=0.0, le=600.0,
        description="an unseen moving obstacle coasts along its velocity this long, then stops",
    )


class AvoidanceConfig(StrictModel):
    """`[avoidance]`: robot envelope, dynamic window, rollout, and the nested sections."""

    robot_radius_m: float = Field(
        default=0.15, gt=0.0, le=2.0, description="radius of the robot's footprint"
    )
    safety_margin_m: float = Field(
        default=0.05, ge=0.0, le=2.0, description="extra gap kept to obstacles and walls"
    )
    max_speed_mps: float = Field(default=0.4, gt=0.0, le=5.0)
    max_accel_mps2: float = Field(
        default=0.5, gt=0.0, le=20.0, description="also the braking deceleration"
    )
    max_yaw_rate_rps: float = Field(default=1.5, gt=0.0, le=20.0)
    max_yaw_accel_rps2: float = Field(default=3.0, gt=0.0, le=100.0)
    v_samples: int = Field(
        default=7, ge=2, le=100, description="linear speeds sampled in the window"
    )
    w_samples: int = Field(
        default=15, ge=3, le=200, description="yaw rates sampled in the window"
    )
    horizon_s: float = Field(default=2.0, gt=0.0, le=30.0, description="rollout length")
    dt_s: float = Field(default=0.1, ge=0.01, le=1.0, description="rollout integration step")
    control_period_s: float = Field(
        default=0.1, gt=0.0, le=5.0, description="time between planner steps"
    )
    arrival_tolerance_m: float = Field(
        default=0.12, gt=0.0, le=10.0, description="ARRIVED within this distance of the waypoint"
    )
    clearance_cap_m: float = Field(
        default=0.5, gt=0.0, le=10.0, description="clearance beyond this earns no more score"
    )
    default_corridor_width_m: float = Field(
        default=1.2,
        gt=0.0, le=100.0,
        description="width of corridors the map gives none (FreeSpace.from_corridors)",
    )
    commit_lookahead_m: float = Field(
        default=2.5,
        gt=0.0, le=100.0,
        description="obstacles this far ahead on the way get a side committed",
    )
    side_switch_after_s: float = Field(
        default=1.5,
        gt=0.0, le=600.0,
        description=(
            "switch the committed side only after it has had no admissible rollout this long"
        ),
    )
    blocked_stop_distance_m: float = Field(
        default=0.4,
        ge=0.0, le=10.0,
        description="stop this far (beyond the keep-out) before an obstacle that blocks the "
        "whole corridor, and report BLOCKED",
    )
    yield_horizon_s: float = Field(
        default=4.0,
        ge=0.0, le=60.0,
        description="give way to a person whose path crosses the robot's way within this time",
    )
    yield_buffer_m: float = Field(
        default=0.15,
        ge=0.0, le=10.0,
        description="extra distance kept from a crossing person's path",
    )
    weights: DwaWeights = Field(default_factory=DwaWeights)
    apf: ApfConfig = Field(default_factory=ApfConfig)
    progress: ProgressConfig = Field(default_factory=ProgressConfig)
    recovery: RecoveryConfig = Field(default_factory=RecoveryConfig)
    memory: ObstacleMemoryConfig = Field(default_factory=ObstacleMemoryConfig)

    @property
    def rollout_steps(self) -> int:
        return round(self.horizon_s / self.dt_s)

    @property
    def keep_out_m(self) -> float:
        """Centre-to-surface distance the robot keeps: its radius plus the margin."""
        return self.robot_radius_m + self.safety_margin_m

    @model_validator(mode="after")
    def _check(self) -> AvoidanceConfig:
        steps = self.horizon_s / self.dt_s
        if steps < 1.0 - 1e-9:
            raise ValueError(
                f"[avoidance] horizon_s ({self.horizon_s:g}) must be at least dt_s ({self.dt_s:g})"
            )
        if abs(steps - round(steps)) > 1e-6:
            raise ValueError(
                f"[avoidance] horizon_s ({self.horizon_s:g}) must be a whole number of "
                f"dt_s ({self.dt_s:g}) steps"
            )
        if self.control_period_s > self.horizon_s:
            raise ValueError(
                f"[avoidance] control_period_s ({self.control_period_s:g}) must not exceed "
                f"horizon_s ({self.horizon_s:g}): the robot would drive past what was checked"
            )
        # A rollout checks collisions only at its steps: a step longer than the keep-out
        # distance could hop over a thin obstacle or a wall corner between two checks.
        step_m = self.max_speed_mps * self.dt_s
        if step_m >= self.keep_out_m:
            raise ValueError(
                f"[avoidance] max_speed_mps x dt_s = {step_m:.3f} m per rollout step must be "
                f"below robot_radius_m + safety_margin_m = {self.keep_out_m:.3f} m "
                "(collision checks would skip over obstacles); lower dt_s"
            )
        if self.arrival_tolerance_m >= self.commit_lookahead_m:
            raise ValueError(
                f"[avoidance] arrival_tolerance_m ({self.arrival_tolerance_m:g}) must be below "
                f"commit_lookahead_m ({self.commit_lookahead_m:g})"
            )
        if self.recovery.backup_speed_mps > self.max_speed_mps:
            raise ValueError(
                f"[avoidance.recovery] backup_speed_mps ({self.recovery.backup_speed_mps:g}) "
                f"exceeds max_speed_mps ({self.max_speed_mps:g})"
            )
        if self.recovery.rotate_yaw_rate_rps > self.max_yaw_rate_rps:
            raise ValueError(
                f"[avoidance.recovery] rotate_yaw_rate_rps ({self.recovery.rotate_yaw_rate_rps:g}) "
                f"exceeds max_yaw_rate_rps ({self.max_yaw_rate_rps:g})"
            )
        if 2.0 * self.keep_out_m >= self.default_corridor_width_m:
            raise ValueError(
                f"[avoidance] default_corridor_width_m ({self.default_corridor_width_m:g}) leaves "
                f"no room for the robot: it needs more than 2 x (robot_radius_m + "
                f"safety_margin_m) = {2.0 * self.keep_out_m:.3f} m"
            )
        return self


def check_drive_limits(
    cfg: AvoidanceConfig,
    wheel_diameter_m: float,
    track_width_m: float,
    max_wheel_rpm: float,
) -> None:
    """Raise ValueError when the planner's speed limits exceed what the wheels can do.

    The lead's config loader calls this with the drive section's numbers so a speed the
    motors cannot reach is a config error, not a planner that expects motion it never gets.
    """
    if wheel_diameter_m <= 0 or track_width_m <= 0 or max_wheel_rpm <= 0:
        raise ValueError(
            "wheel_diameter_m, track_width_m and max_wheel_rpm must all be > 0 "
            f"(got {wheel_diameter_m:g}, {track_width_m:g}, {max_wheel_rpm:g})"
        )
    for key, value, problem in drive_limit_problems(cfg, wheel_diameter_m, track_width_m,
                                                    max_wheel_rpm):
        raise ValueError(f"[avoidance] {key} ({value:g}) {problem}")


def drive_limit_problems(
    cfg: AvoidanceConfig,
    wheel_diameter_m: float,
    track_width_m: float,
    max_wheel_rpm: float,
) -> list[tuple[str, float, str]]:
    """Every speed limit of the planner that the wheels cannot reach: (its key in
    [avoidance], its value, what is wrong with it). The geometry must be positive."""
    problems = []
    wheel_mps = max_wheel_rpm / 60.0 * math.pi * wheel_diameter_m
    if cfg.max_speed_mps > wheel_mps:
        problems.append(("max_speed_mps", cfg.max_speed_mps, (
            f"exceeds the wheels' top speed {wheel_mps:.3f} m/s "
            f"({max_wheel_rpm:g} rpm x pi x {wheel_diameter_m:g} m)")))
    yaw_limit = 2.0 * wheel_mps / track_width_m
    if cfg.max_yaw_rate_rps > yaw_limit:
        problems.append(("max_yaw_rate_rps", cfg.max_yaw_rate_rps, (
            f"exceeds the in-place turn rate the wheels allow, {yaw_limit:.3f} rad/s "
            f"(2 x {wheel_mps:.3f} m/s / {track_width_m:g} m track)")))
    return problems
