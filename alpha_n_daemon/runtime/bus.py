"""All the channels of one daemon, in one place, so every task is handed the same bus."""

from __future__ import annotations

from dataclasses import dataclass, field

from alpha_n_daemon.messages import (
    Fault,
    GyroState,
    NodeObservation,
    ObstacleReport,
    Pose,
    PoseReset,
    TagEvent,
    TagPass,
    WheelCommand,
    WheelState,
)
from alpha_n_daemon.runtime.channels import Events, Latest


@dataclass
class Bus:
    # sampled state: newest value wins
    wheel_commands: Latest[WheelCommand] = field(default_factory=lambda: Latest("wheel_commands"))
    wheel_states: Latest[WheelState] = field(default_factory=lambda: Latest("wheel_states"))
    pose: Latest[Pose] = field(default_factory=lambda: Latest("pose"))
    obstacles: Latest[ObstacleReport] = field(default_factory=lambda: Latest("obstacles"))
    gyro: Latest[GyroState] = field(default_factory=lambda: Latest("gyro"))
    # events: never lost
    tag_reads: Events[TagEvent] = field(default_factory=lambda: Events("tag_reads"))
    #: a tag has left the field (its pass's boundaries): a second, sharper fix
    tag_passes: Events[TagPass] = field(default_factory=lambda: Events("tag_passes"))
    node_observations: Events[NodeObservation] = field(
        default_factory=lambda: Events("node_observations"))
    faults: Events[Fault] = field(default_factory=lambda: Events("faults"))
    pose_resets: Events[PoseReset] = field(default_factory=lambda: Events("pose_resets"))
