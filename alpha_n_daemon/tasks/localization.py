"""Pose estimation: the pose filter fed with every wheel state and every tag read.

Flow is one way: wheel states, tag reads and pose resets (from a relocation scan) in; the
pose with its covariance and node observations out (the executor learns of tags from here,
together with what the fix did to the estimate).
"""

from __future__ import annotations

import asyncio
import math

import structlog

from alpha_n_daemon.localization.config import LocalizationConfig
from alpha_n_daemon.localization.hypotheses import PoseHypotheses
from alpha_n_daemon.localization.pose_filter import GyroModel, PoseFilter
from alpha_n_daemon.messages import NodeObservation, Pose, PoseReset, TagEvent, TagPass
from alpha_n_daemon.planning.floor_map import FloorMap
from alpha_n_daemon.rfid.config import RfidConfig
from alpha_n_daemon.runtime.bus import Bus

log = structlog.get_logger("localization")


class Localizer:
    def __init__(self, bus: Bus, floor_map: FloorMap, start: Pose, metres_per_count: float,
                 track_width_m: float, rfid: RfidConfig, cfg: LocalizationConfig,
                 gyro: GyroModel | None = None, gyro_period_s: float = 0.01):
        self.bus = bus
        self.map = floor_map
        self.rfid = rfid
        self.filter_config = cfg
        tags = {node.id: floor_map.position_m(node.id) for node in floor_map.nodes
                if node.tagged}
        tags.update({tag.id: (tag.x, tag.y) for tag in floor_map.corridor_tags})
        self.filter = PoseHypotheses(
            PoseFilter(start, cfg, metres_per_count, track_width_m, gyro=gyro), tags,
            rfid.reader_offset_m, rfid.read_range_m, cfg.tag_read_probability)
        #: a gyro sample older than this beside a wheel reading is stale (gyro failing)
        self.gyro_stale_s = 3 * gyro_period_s + 0.02
        self._last_fix: tuple[str, float] | None = None  # tag id, distance_m at its fix
        #: tags read whose pass has not ended yet, with the odometry distance at their
        #: latest read (the RFID task re-publishes a tag that stays in the field once per
        #: debounce period: the same pass, not a new read)
        self._in_field: dict[str, float] = {}
        bus.pose.publish(self.filter.pose)

    async def run(self) -> None:
        await asyncio.gather(self._follow_wheels(), self._follow_tags(), self._follow_passes(),
                             self._follow_resets())

    async def _follow_wheels(self) -> None:
        version = 0
        while True:
            state, version = await self.bus.wheel_states.next_after(version)
            gyro = self.bus.gyro.value
            angle = (None if gyro is None or abs(state.t - gyro.t) > self.gyro_stale_s
                     else (gyro.angle_rad, gyro.t))
            self.bus.pose.publish(self.filter.update(state.left_counts, state.right_counts,
                                                     state.t, angle))

    async def _follow_tags(self) -> None:
        while True:
            tag = await self.bus.tag_reads.get()
            await self.bus.node_observations.publish(self.observe(tag))

    async def _follow_passes(self) -> None:
        while True:
            self.observe_pass(await self.bus.tag_passes.get())

    async def _follow_resets(self) -> None:
        while True:
            self.reset(await self.bus.pose_resets.get())

    def observe(self, tag: TagEvent) -> NodeObservation:
        if not self.map.is_tag(tag.node_id):
            log.warning("tag_for_unknown_node", node=tag.node_id, uid=tag.uid)
            return NodeObservation(tag, False, math.nan, "not a tag of this map")
        if self.filter_config.tag_passes:
            travelled = self.filter.distance_m
            previous = self._in_field.get(tag.node_id)
            self._in_field[tag.node_id] = travelled
            # No drive across a field is longer than its diameter: farther than that since
            # the last read, it is a new pass (the end of the last was lost).
            if previous is not None and travelled - previous <= 2 * self.rfid.read_range_m + 0.05:
                # still in the field since its first read (resting on it, or a slow pass
                # longer than the debounce period): the first read was the fix
                return NodeObservation(tag, False, math.nan, "same tag again")
        elif (self._last_fix is not None and self._last_fix[0] == tag.node_id
                and self.filter.distance_m - self._last_fix[1] < self.rfid.read_range_m):
            # resting on it (the reader re-publishes it): nothing new to learn
            return NodeObservation(tag, False, math.nan, "same tag again")
        fix = self.filter.fix(tag.node_id, self.map.tag_position_m(tag.node_id), tag.t,
                              self.rfid.reader_offset_m, self.rfid.read_range_m,
                              self.rfid.poll_period_s, self.rfid.recalibration_gate_m)
        if fix.applied:
            self._last_fix = (tag.node_id, self.filter.distance_m)
            pose = self.filter.pose
            self.bus.pose.publish(pose)
            log.debug("tag_fix", tag=tag.node_id, correction_m=round(fix.correction_m, 3),
                      heading_correction_deg=round(math.degrees(fix.heading_correction_rad), 2),
                      sigma_m=round(pose.sigma_max(), 3), note=fix.reason)
        else:
            log.warning("recalibration_refused", node=tag.node_id, reason=fix.reason)
        return NodeObservation(tag, fix.applied, fix.correction_m, fix.reason)

    def observe_pass(self, tag_pass: TagPass) -> None:
        """A tag left the field: where the antenna entered and left it is a second fix,
        sharper than the read's (it sees across the direction of travel, too)."""
        self._in_field.pop(tag_pass.node_id, None)
        if not self.filter_config.tag_passes or not self.map.is_tag(tag_pass.node_id):
            return  # off, or not a tag of this map (the read already said so)
        entered = None if tag_pass.before_t is None else (tag_pass.before_t, tag_pass.first_t)
        fix = self.filter.pass_fix(tag_pass.node_id, self.map.tag_position_m(tag_pass.node_id),
                                   entered,
                                   (tag_pass.last_t, tag_pass.gone_t), self.rfid.reader_offset_m,
                                   self.rfid.read_range_m, self.rfid.recalibration_gate_m)
        if fix.applied:
            self.bus.pose.publish(self.filter.pose)
        log.debug("tag_pass_fix", tag=tag_pass.node_id, applied=fix.applied,
                  hypotheses=len(self.filter.hypotheses),
                  correction_m=round(fix.correction_m, 3),
                  heading_correction_deg=round(math.degrees(fix.heading_correction_rad), 2),
                  note=fix.reason)

    def reset(self, reset: PoseReset) -> None:
        """A relocation scan read this tag: the antenna is on it now."""
        self.filter.reset_on_tag(self.map.tag_position_m(reset.tag_id), self.rfid.reader_offset_m,
                                 self.rfid.read_range_m, reset.t)
        self._last_fix = (reset.tag_id, self.filter.distance_m)
        self.bus.pose.publish(self.filter.pose)
        log.info("pose_reset", tag=reset.tag_id)

    @property
    def distance_m(self) -> float:
        return self.filter.distance_m
