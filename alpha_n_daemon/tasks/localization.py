"""Pose estimation: odometry from every wheel state, re-calibration at every tag read.

Flow is one way: wheel states and tag reads in, the pose and node observations out (the
executor learns of tags from here, together with whether the pose was snapped to them).
"""

from __future__ import annotations

import asyncio
import math

import structlog

from alpha_n_daemon.localization.odometry import Odometry
from alpha_n_daemon.localization.recalibration import recalibrate
from alpha_n_daemon.messages import Pose, TagEvent
from alpha_n_daemon.planning.floor_map import FloorMap
from alpha_n_daemon.rfid.config import RfidConfig
from alpha_n_daemon.runtime.bus import Bus, NodeObservation

log = structlog.get_logger("localization")


class Localizer:
    def __init__(self, bus: Bus, floor_map: FloorMap, start: Pose, metres_per_count: float,
                 track_width_m: float, rfid: RfidConfig):
        self.bus = bus
        self.map = floor_map
        self.rfid = rfid
        self.odometry = Odometry(start, metres_per_count, track_width_m)
        bus.pose.publish(start)

    async def run(self) -> None:
        await asyncio.gather(self._follow_wheels(), self._follow_tags())

    async def _follow_wheels(self) -> None:
        version = 0
        while True:
            state, version = await self.bus.wheel_states.next_after(version)
            pose = self.odometry.update(state.left_counts, state.right_counts, state.t)
            self.bus.pose.publish(pose)

    async def _follow_tags(self) -> None:
        while True:
            tag = await self.bus.tag_reads.get()
            await self.bus.node_observations.publish(self._observe(tag))

    def _observe(self, tag: TagEvent) -> NodeObservation:
        if tag.node_id not in self.map:
            log.warning("tag_for_unknown_node", node=tag.node_id, uid=tag.uid)
            return NodeObservation(tag, False, math.nan, "node not on this map")
        result = recalibrate(self.odometry, self.map.position_m(tag.node_id), tag.t,
                             self.rfid.reader_offset_m, self.rfid.read_range_m,
                             self.rfid.recalibration_gate_m)
        if result.applied:
            self.bus.pose.publish(self.odometry.pose)
            log.debug("recalibrated", node=tag.node_id, correction_m=round(result.correction_m, 3))
        else:
            log.warning("recalibration_refused", node=tag.node_id, reason=result.reason)
        return NodeObservation(tag, result.applied, result.correction_m, result.reason)

    def relocate_to(self, node_id: str) -> None:
        """A relocation scan read `node_id`'s tag: the antenna is over it now (the scan
        stops on the read), whatever odometry believed."""
        theta = self.odometry.pose.theta
        x, y = self.map.position_m(node_id)
        offset = self.rfid.reader_offset_m
        self.odometry.reset(x - offset * math.cos(theta), y - offset * math.sin(theta))
        self.bus.pose.publish(self.odometry.pose)
        log.info("pose_reset", node=node_id)

    @property
    def distance_m(self) -> float:
        return self.odometry.distance_m
