"""The detector as the daemon runs it: a camera frame in, obstacle sightings out.

The Faster R-CNN gives boxes in the frame's pixels. An obstacle stands on the floor, so the
bottom edge of its box is where it meets the floor; the ray through that edge, through the
configured camera model (height, pitch, field of view), meets the floor at the obstacle's
ground distance and bearing. Per box:

- distance and bearing: of the floor point under the middle of the bottom edge;
- width: the span between the floor points under the bottom edge's two ends;
- lateral span: where the obstacle's sides are, for the path test: the box's side edges
  show its far corners, so they are taken `[camera] obstacle_depth_m` further ahead on the
  rays through the bottom edge's ends (as `training.evaluate.box_ground_footprint` does);
- all three measured from the camera lens (`Sighting`'s convention: the simulated
  ground-truth detector and the executor's stop distance use the lens, at the robot's
  front), so the camera model's reference-point results are shifted by the lens offset.

Dropped: classes listed as not obstacles (doors, wall corners), boxes whose bottom edge is at
or above the horizon (no floor point: a poster on a wall, a misdetection), and floor points
beyond `max_range_m`. A box cut off by the image's bottom border gives the nearest floor the
camera sees (the true base is nearer still); that floor is nearer than any sensible stop
distance, so the path is reported blocked either way.

Threads: `detect` runs on the detector's worker thread. Torch's thread count is set once per
process, before the first torch operation (`threads.set_torch_threads`, see DESIGN pitfalls).
"""

from __future__ import annotations

import math
import os
import sys
import threading
import time
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
import structlog

from alpha_n_daemon.detection.camera_model import CameraConfig, CameraModel
from alpha_n_daemon.detection.classes import STRUCTURE_CLASSES
from alpha_n_daemon.detection.threads import set_torch_threads
from alpha_n_daemon.messages import Sighting

log = structlog.get_logger("detector")

if TYPE_CHECKING:
    from alpha_n_daemon.detection.config import DetectorConfig
    from alpha_n_daemon.perception.camera_section import CameraSection


class BoxDetections(Protocol):
    """What a detection model returns for one frame (`detection.model.Detections`)."""

    # read-only (so a frozen dataclass fits): tensors or arrays
    @property
    def boxes(self) -> Any: ...  # [D, 4] (x1, y1, x2, y2) in the frame's pixels

    @property
    def scores(self) -> Any: ...  # [D]

    @property
    def labels(self) -> Any: ...  # [D] 1-based class labels


class DetectionModel(Protocol):
    def detect(self, image_bgr: np.ndarray) -> BoxDetections: ...


def _numpy(values: Any) -> np.ndarray:
    if hasattr(values, "detach"):  # a torch tensor: no torch import needed for the check
        values = values.detach().cpu().numpy()
    return np.asarray(values)


def box_to_sighting(box: Sequence[float] | np.ndarray, cls: str, score: float,
                    camera: CameraModel) -> Sighting | None:
    """One box (x1, y1, x2, y2 in pixels of `camera`'s image size) -> a Sighting from the
    lens, or None when its bottom edge does not meet the floor."""
    x1, _, x2, y2 = (float(v) for v in box)
    offset = camera.config.forward_offset_m
    points = []
    for u in (0.5 * (x1 + x2), x1, x2):
        ground = camera.ground_point_from_pixel(u, y2)
        if ground is None:
            return None
        distance, bearing = ground
        # reference point -> lens: the lens sits `offset` ahead on the robot's x axis
        points.append((distance * math.cos(bearing) - offset, distance * math.sin(bearing)))
    (cx, cy), (lx, ly), (rx, ry) = points
    # the side edges show the far corners: the sides lie obstacle_depth_m further on
    sides = camera.lateral_behind(np.array([lx, rx]) + offset, np.array([ly, ry]),
                                  camera.config.obstacle_depth_m)
    return Sighting(cls, float(score), math.atan2(cy, cx), math.hypot(cx, cy),
                    math.hypot(lx - rx, ly - ry),
                    lateral_span_m=(float(sides.min()), float(sides.max())))


class _TorchThreads:
    """Torch's threading, set up once per process before its first operation.

    OpenMP's worker threads spin while they wait for work (OMP_WAIT_POLICY=active is GNU
    OpenMP's default), so on a CPU shared with the event loop, the capture thread and other
    processes they burn the cores the others need, and any of them that is descheduled
    stalls every parallel region: measured here, a small model took 650 ms per frame with 2
    spinning threads on a loaded 2-core machine and 9 ms with passive waiting. The policy is
    read when the OpenMP runtime loads (with torch), hence it is set before the import;
    a value already in the environment (systemd's Environment=) wins.
    """

    _lock = threading.Lock()
    applied: int | None = None

    @classmethod
    def ensure(cls, cfg: DetectorConfig) -> None:
        with cls._lock:
            if cls.applied == cfg.torch_threads:
                return
            if cls.applied is None:
                if "torch" not in sys.modules:
                    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
                elif os.environ.get("OMP_WAIT_POLICY", "").upper() != "PASSIVE":
                    log.warning("torch_threads_spinning",
                                detail="torch was imported before the detector: OpenMP "
                                "threads keep their default (spinning) wait policy")
            # (a second detector config in one process, in tests or benchmarks, sets the
            # intra-op count again; the inter-op pool keeps its first size)
            set_torch_threads(cfg.torch_threads)
            cls.applied = cfg.torch_threads


def load_configured_model(detector: DetectorConfig) -> Any:
    """The FasterRCNN `[detector]` describes, in eval mode, built as the daemon builds it
    (torch's threads set up first). `alpha-n run` and `check-config` call this to load-check
    the weights before anything moves. Raises model.CheckpointError (a ValueError, with a
    one-line message naming the file) for weights that are not a usable checkpoint. The
    model's inference copies (`FasterRCNN.inference_modules`) are made here, so the first
    frame costs what every frame does."""
    _TorchThreads.ensure(detector)
    from alpha_n_daemon.detection.model import build_model

    model = build_model(detector)
    model.eval()
    model.inference_modules()  # its fused inference copies now, not on the first frame
    return model


class LiveDetector:
    """`detect(frame) -> list[Sighting]` with a detection model and the camera model.

    `classes[i - 1]` names label i. Frames of another size than the camera config's are
    handled with the same optics at that size (a device that ignored the requested size).
    """

    def __init__(self, model: DetectionModel, classes: Sequence[str], camera: CameraConfig,
                 *, not_obstacles: Sequence[str] = (), max_range_m: float = 4.0,
                 clock: Callable[[], float] = time.perf_counter):
        # A name the model does not know is harmless if it is a known part of a building
        # (STRUCTURE_CLASSES: a model trained without doors); anything else is a typo that
        # would let a class the user meant to ignore stop the robot, or the other way round.
        unknown = [c for c in not_obstacles if c not in classes and c not in STRUCTURE_CLASSES]
        if unknown:
            raise ValueError(
                f"camera.not_obstacles: {unknown} not among detector.classes "
                f"({', '.join(classes)}) nor {', '.join(STRUCTURE_CLASSES)}")
        self.model = model
        self.classes = tuple(classes)
        self.not_obstacles = frozenset(not_obstacles)
        self.max_range_m = max_range_m
        self._camera = CameraModel(camera)
        self._by_size = {(self._camera.width, self._camera.height): self._camera}
        self._clock = clock
        self.frames = 0
        self.last_inference_s = 0.0  # wall time of the last model call (the CPU cost)

    @classmethod
    def from_config(cls, detector: DetectorConfig, camera: CameraSection) -> LiveDetector:
        """Build the configured model (its weights if set) after applying the torch thread
        count (`load_configured_model`). Raises model.CheckpointError (a ValueError) for
        unusable weights.

        Frames of any size are safe to pass: the model's size rule bounds the network input
        (model.MAX_ASPECT_RATIO), so a camera that sends a frame of some odd shape costs a
        bounded inference, never an unbounded one."""
        model = load_configured_model(detector)
        return cls(model, detector.classes, camera.geometry(),
                   not_obstacles=camera.not_obstacles, max_range_m=camera.max_range_m)

    def camera_for(self, width: int, height: int) -> CameraModel:
        model = self._by_size.get((width, height))
        if model is None:
            model = self._by_size[(width, height)] = self._camera.with_image_size(width, height)
        return model

    def detect(self, image: np.ndarray) -> list[Sighting]:
        start = self._clock()
        dets = self.model.detect(image)
        self.last_inference_s = self._clock() - start
        self.frames += 1
        return self.sightings(dets, image.shape[1], image.shape[0])

    def sightings(self, dets: BoxDetections, width: int, height: int) -> list[Sighting]:
        """Model output for a width x height frame -> obstacle sightings, nearest first."""
        camera = self.camera_for(width, height)
        boxes = _numpy(dets.boxes).reshape(-1, 4)
        scores = _numpy(dets.scores).reshape(-1)
        labels = _numpy(dets.labels).reshape(-1)
        out = []
        for box, score, label in zip(boxes, scores, labels):
            label = int(label)
            if not 1 <= label <= len(self.classes):
                raise ValueError(f"detector returned label {label} outside 1..{len(self.classes)}")
            cls = self.classes[label - 1]
            if cls in self.not_obstacles:
                continue
            sighting = box_to_sighting(box, cls, float(score), camera)
            if sighting is not None and sighting.distance_m <= self.max_range_m:
                out.append(sighting)
        out.sort(key=lambda s: s.distance_m)
        return out
