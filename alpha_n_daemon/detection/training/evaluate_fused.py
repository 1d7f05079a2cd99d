"""The robot's own path-blocked verdict on evaluation scenes: the detector fused with the
free-space check.

`alpha-n detector evaluate` scores the detector's decision (some detection in the path
rectangle); the robot decides with the class-agnostic free-space check beside it, fused by
`[camera] free_space` (`perception.path_assessment.fuse_verdicts`). This module computes
that second verdict per scene the way the camera task does: the check on the frame alone
(cold: an evaluation scene has no frames before it), looking along the path rectangle from
the lens, but only up to `wall_margin_m` short of the first wall that crosses it
(`tasks.camera.FreeSpaceStage.range_for`, with the scene's own walls standing in for the
map's, `perception.known_walls`: the robot knows the walls of its floor). The detector's
verdict is the evaluation's rule (`evaluate.path_blocked_decision` at the operating
threshold), so the two summaries differ by the free-space check alone.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from alpha_n_daemon.detection.camera_model import CameraModel
from alpha_n_daemon.detection.free_space import FreeSpaceChecker
from alpha_n_daemon.detection.training.datasets import Sample
from alpha_n_daemon.detection.training.evaluate import (
    ImageRecord,
    PathGeometry,
    path_blocked_decision,
    record_camera,
)
from alpha_n_daemon.detection.training.synth import SyntheticDataset
from alpha_n_daemon.messages import Pose
from alpha_n_daemon.perception.known_walls import KnownWalls
from alpha_n_daemon.perception.path_assessment import Verdict, fuse_verdicts
from alpha_n_daemon.tasks.camera import FreeSpaceStage


def scene_walls(data: Any, index: int) -> tuple[KnownWalls, Pose] | None:
    """The walls of generator scene `index` and the robot's pose in it (None: a dataset
    that does not say, e.g. real images or the independent drawer, whose end wall stands
    beyond the path)."""
    if not isinstance(data, SyntheticDataset):
        return None
    pose, walls, _, _ = data.scene(index)
    segments = np.array([[(w.x1, w.y1), (w.x2, w.y2)] for w in walls], np.float64)
    return KnownWalls(segments.reshape(-1, 2, 2)), Pose(float(pose[0]), float(pose[1]),
                                                        float(pose[2]), 0.0)


@dataclass
class FreeSpaceVerdicts:
    """Iterates a dataset unchanged and keeps the free-space verdict of each sample's
    image, in order (rendered once: the verdict is taken as the sample goes by)."""

    data: Iterable[Sample]
    camera: CameraModel
    path: PathGeometry
    wall_margin_m: float  # `[camera] free_space_wall_margin_m`
    verdicts: list[Verdict] = field(default_factory=list)
    ranges_m: list[float] = field(default_factory=list)

    def __iter__(self) -> Iterator[Sample]:
        lens = self.camera.config.forward_offset_m
        reach = self.path.length_m - lens  # the path rectangle, measured from the lens
        for index, sample in enumerate(self.data):
            image = sample.load_image()
            camera_config = self.camera.config
            h, w = image.shape[:2]
            if (w, h) != (self.camera.width, self.camera.height):
                camera_config = self.camera.with_image_size(w, h).config
            checker = FreeSpaceChecker(camera_config, self.path.half_width_m, reach,
                                       online=False)
            known = scene_walls(self.data, index)
            stage = FreeSpaceStage(checker, "either", None if known is None else known[0],
                                   lens, self.wall_margin_m)
            looked = stage.range_for(None if known is None else known[1],
                                     self.path.half_width_m)
            result = checker.check(image, looked) if looked > 0 else None
            self.ranges_m.append(looked)
            self.verdicts.append(Verdict(False, None) if result is None
                                 else Verdict(result.blocked, result.distance_m))
            yield sample


@dataclass(frozen=True)
class FusedSummary:
    """Path-blocked accuracy of one verdict over the scenes with a path flag."""

    source: str  # "detector", "free space" or the fusion mode
    n: int
    correct: int
    missed_blocked: int  # blocked scenes it called clear
    false_alarms: int  # clear scenes it called blocked
    blocked_scenes: int

    @property
    def accuracy(self) -> float:
        return self.correct / self.n if self.n else float("nan")

    @property
    def missed_fraction(self) -> float:
        return self.missed_blocked / self.blocked_scenes if self.blocked_scenes else 0.0

    def as_dict(self) -> dict[str, Any]:
        return {"source": self.source, "n": self.n, "accuracy": self.accuracy,
                "missed_blocked": self.missed_blocked, "false_alarms": self.false_alarms,
                "blocked_scenes": self.blocked_scenes,
                "missed_fraction": self.missed_fraction}


def _summary(source: str, truth: np.ndarray, said: np.ndarray) -> FusedSummary:
    return FusedSummary(source, len(truth), int((truth == said).sum()),
                        int((truth & ~said).sum()), int((~truth & said).sum()),
                        int(truth.sum()))


def fused_summaries(records: Sequence[ImageRecord], free_space: Sequence[Verdict],
                    camera: CameraModel, path: PathGeometry, score_threshold: float,
                    mode: str) -> tuple[FusedSummary, FusedSummary, FusedSummary]:
    """(detector, free space, fused by `mode`) over the records with a path flag; record
    i's free-space verdict is `free_space[i]`."""
    if len(free_space) != len(records):
        raise ValueError(f"fused_summaries: {len(records)} records, "
                         f"{len(free_space)} free-space verdicts")
    truth, det, fs, fused = [], [], [], []
    for rec, fs_verdict in zip(records, free_space):
        if rec.path_blocked is None:
            continue
        decision = path_blocked_decision(rec.det_boxes, rec.det_scores,
                                         record_camera(rec, camera), path, score_threshold)
        detector = Verdict(decision.blocked, None)
        truth.append(rec.path_blocked)
        det.append(detector.blocked)
        fs.append(fs_verdict.blocked)
        fused.append(fuse_verdicts(mode, detector, fs_verdict).blocked)
    t = np.array(truth, bool)
    return (_summary("detector", t, np.array(det, bool)),
            _summary("free space", t, np.array(fs, bool)),
            _summary(mode, t, np.array(fused, bool)))


def format_fused(rows: Sequence[tuple[str, Sequence[FusedSummary]]]) -> str:
    """One line per (set name, its three summaries): accuracy and blocked scenes missed."""
    if not rows:
        return ""
    names = [s.source for s in rows[0][1]]
    head = "".join(f"{n + ' (acc, missed)':>30}" for n in names)
    lines = [f"    {'set':<20}{'images':>7}{head}"]
    for name, summaries in rows:
        cells = "".join(
            f"{100 * s.accuracy:>13.2f}% {s.missed_blocked:>4}/{s.blocked_scenes:<4}"
            f"({100 * s.missed_fraction:4.1f}%)" for s in summaries)
        lines.append(f"    {name:<20}{summaries[0].n:>7}{cells}")
    return "\n".join(lines)
