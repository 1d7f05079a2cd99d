"""Local obstacle avoidance (paper section 7: improved DWA combined with an APF).

Pure library: numpy only, no asyncio, no hardware. The path executor calls
`LocalPlanner.step` once per control period with the pose, velocity, next waypoint,
obstacles (from `ObstacleMemory.obstacles`) and the corridor map's `FreeSpace`, and turns
the returned (v, omega) into wheel speeds with `wheel_rpm_from_twist`.
"""

from alpha_n_daemon.navigation.config import AvoidanceConfig, check_drive_limits
from alpha_n_daemon.navigation.dwa import DriveLimit
from alpha_n_daemon.navigation.geometry import (
    CorridorSpec,
    FreeSpace,
    free_space_from_floor_map,
)
from alpha_n_daemon.navigation.kinematics import (
    twist_from_wheel_rpm,
    wheel_rpm_from_twist,
)
from alpha_n_daemon.navigation.local_planner import (
    LocalPlanner,
    PlannerOutput,
    PlannerStatus,
)
from alpha_n_daemon.navigation.obstacle_memory import ObstacleMemory

__all__ = [
    "AvoidanceConfig",
    "CorridorSpec",
    "DriveLimit",
    "FreeSpace",
    "LocalPlanner",
    "ObstacleMemory",
    "PlannerOutput",
    "PlannerStatus",
    "check_drive_limits",
    "free_space_from_floor_map",
    "twist_from_wheel_rpm",
    "wheel_rpm_from_twist",
]
