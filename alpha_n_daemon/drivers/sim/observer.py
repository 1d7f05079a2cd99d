"""What the simulated world can tell about a mission that the robot cannot: contacts, the
closest approach to an obstacle (how close, where, when), the obstacles themselves, the true
position (the trajectory's truth column), and how far the estimate was from the truth. It
samples the truth against the published estimate while the mission runs and adds it to the
report.
"""

from __future__ import annotations

import math

from alpha_n_daemon.drivers.sim.world import SimWorld
from alpha_n_daemon.messages import Pose
from alpha_n_daemon.mission_report import MissionResult
from alpha_n_daemon.runtime.channels import Latest

#: wheels this far apart in speed: the robot is turning
TURNING_RPM = 20.0


class SimMissionObserver:
    def __init__(self, world: SimWorld, pose: Latest[Pose]):
        self.world = world
        self.pose = pose
        self._collisions = 0
        self._start_t = 0.0
        self.max_position_error_m = 0.0
        self.max_heading_error_deg = 0.0

    def mission_started(self) -> None:
        self._collisions = self.world.collisions
        self._start_t = self.world.clock()
        self.world.take_min_obstacle_gap()
        self.max_position_error_m = 0.0
        self.max_heading_error_deg = 0.0

    def sample(self) -> None:
        """Once per control period: the truth against the estimate."""
        estimate = self.pose.value
        if estimate is None:
            return
        world = self.world
        world.sync()
        self.max_position_error_m = max(self.max_position_error_m,
                                        math.hypot(world.x - estimate.x, world.y - estimate.y))
        turning = abs(world.left.rpm - world.right.rpm) > TURNING_RPM
        if turning:  # the estimate is a period behind a turning robot: not an error
            return
        error = math.atan2(math.sin(world.theta - estimate.theta),
                           math.cos(world.theta - estimate.theta))
        self.max_heading_error_deg = max(self.max_heading_error_deg, abs(math.degrees(error)))

    def true_position(self) -> tuple[float, float]:
        # As of the last sync (`sample` syncs at this very loop time): syncing here too
        # would cut the world's sub-steps differently and change the seeded run.
        return self.world.x, self.world.y

    def mission_ended(self, result: MissionResult) -> None:
        result.collisions = self.world.collisions - self._collisions
        at = self.world.min_obstacle_gap_at
        gap = self.world.take_min_obstacle_gap()
        result.min_clearance_m = None if math.isinf(gap) else round(gap, 3)
        if at is not None and not math.isinf(gap):
            t, x, y, ox, oy, cls = at
            result.closest_approach = {"gap_m": round(gap, 3), "t": round(t - self._start_t, 2),
                                       "robot": [round(x, 3), round(y, 3)],
                                       "obstacle": [round(ox, 3), round(oy, 3)], "cls": cls}
        result.obstacles = [
            {"cls": ob.cls, "x": round(ob.start[0], 3), "y": round(ob.start[1], 3),
             "radius_m": ob.radius_m, "appear_at_s": ob.appear_at_s,
             "remove_at_s": ob.remove_at_s,
             "to": None if ob.goal is None else [round(ob.goal[0], 3), round(ob.goal[1], 3)],
             "speed_mps": ob.speed_mps}
            for ob in self.world.obstacles]
        result.truth = {"max_position_error_m": round(self.max_position_error_m, 3),
                        "max_heading_error_deg": round(self.max_heading_error_deg, 2)}
