"""The live detector: model boxes -> obstacle sightings through the camera model.

The expected distances and bearings are computed here from the pinhole geometry written
out by hand (camera at height h, tilted down by p, square pixels), not with CameraModel.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from alpha_n_daemon.detection.camera_model import CameraConfig
from alpha_n_daemon.detection.config import DetectorConfig
from alpha_n_daemon.detection.live_detector import LiveDetector
from alpha_n_daemon.perception.camera_section import CameraSection

CLASSES = ("box", "chair", "door", "wall_corner")
CAM = CameraConfig(height_m=0.25, pitch_deg=8.0, hfov_deg=60.0, image_width=320,
                   image_height=240, forward_offset_m=0.1)


def _intrinsics(cam: CameraConfig):
    fx = (cam.image_width / 2) / math.tan(math.radians(cam.hfov_deg) / 2)
    return fx, cam.image_width / 2, cam.image_height / 2, math.radians(cam.pitch_deg)


def pixel_of_floor_point(cam: CameraConfig, x: float, y: float) -> tuple[float, float]:
    """Pixel of the floor point (x ahead of the lens, y to the left)."""
    fx, cx, cy, p = _intrinsics(cam)
    h = cam.height_m
    xc = -y  # camera X points right
    yc = -x * math.sin(p) + h * math.cos(p)  # camera Y points down (and back, tilted)
    zc = x * math.cos(p) + h * math.sin(p)  # optical axis: forward, tilted down
    return cx + fx * xc / zc, cy + fx * yc / zc


def floor_point_of_pixel(cam: CameraConfig, u: float, v: float) -> tuple[float, float]:
    """(ahead of the lens, left) of the floor seen at pixel (u, v)."""
    fx, cx, cy, p = _intrinsics(cam)
    a, b = (u - cx) / fx, (v - cy) / fx
    t = cam.height_m / (b * math.cos(p) + math.sin(p))
    return t * (math.cos(p) - b * math.sin(p)), -a * t


@dataclass
class FixedDetections:
    boxes: np.ndarray
    scores: np.ndarray
    labels: np.ndarray


class FixedModel:
    """A detection model that returns given boxes (whatever the frame)."""

    def __init__(self, boxes, labels, scores=None):
        if scores is None:
            scores = [0.9] * len(labels)
        self.dets = FixedDetections(np.asarray(boxes, np.float32).reshape(-1, 4),
                                    np.asarray(scores, np.float32),
                                    np.asarray(labels, np.int64))
        self.calls = 0

    def detect(self, image):
        self.calls += 1
        return self.dets


def _box_on_floor_point(cam, x, y, half_w_px=12.0, h_px=30.0):
    u, v = pixel_of_floor_point(cam, x, y)
    return [u - half_w_px, v - h_px, u + half_w_px, v]


@pytest.mark.parametrize("x,y", [(1.0, 0.0), (2.0, 0.5), (0.8, -0.3), (3.5, 1.0)])
def test_box_bottom_edge_gives_distance_bearing_and_width_from_the_lens(x, y):
    box = _box_on_floor_point(CAM, x, y)
    det = LiveDetector(FixedModel([box], [1]), CLASSES, CAM)
    (s,) = det.detect(np.zeros((240, 320, 3), np.uint8))
    assert s.cls == "box" and s.score == pytest.approx(0.9)
    assert s.distance_m == pytest.approx(math.hypot(x, y), abs=1e-6)
    assert s.bearing_rad == pytest.approx(math.atan2(y, x), abs=1e-6)
    (lx, ly), (rx, ry) = (floor_point_of_pixel(CAM, box[0], box[3]),
                          floor_point_of_pixel(CAM, box[2], box[3]))
    assert s.width_m == pytest.approx(math.hypot(lx - rx, ly - ry), abs=1e-6)
    assert s.width_m > 0.05  # 24 px at these ranges is a real width, not a rounding error
    # the sides: the box's side edges show the far corners, on the same rays from the lens
    # obstacle_depth_m further ahead: lateral offsets grow by (ahead + depth) / ahead
    d = CAM.obstacle_depth_m
    right, left = s.lateral_span_m
    assert right == pytest.approx(min(ly * (lx + d) / lx, ry * (rx + d) / rx), abs=1e-6)
    assert left == pytest.approx(max(ly * (lx + d) / lx, ry * (rx + d) / rx), abs=1e-6)


def test_doors_corners_far_and_sky_boxes_are_not_obstacles_and_nearest_comes_first():
    near = _box_on_floor_point(CAM, 0.9, 0.1)
    far = _box_on_floor_point(CAM, 2.5, -0.2)
    too_far = _box_on_floor_point(CAM, 6.0, 0.0)
    door = _box_on_floor_point(CAM, 1.5, 0.6)
    sky = [100.0, 10.0, 140.0, 40.0]  # bottom edge above the horizon (row ~81)
    model = FixedModel([far, door, near, too_far, sky], [2, 3, 1, 1, 1])
    det = LiveDetector(model, CLASSES, CAM, not_obstacles=("door", "wall_corner"),
                       max_range_m=4.0)
    sightings = det.detect(np.zeros((240, 320, 3), np.uint8))
    assert [s.cls for s in sightings] == ["box", "chair"]
    assert sightings[0].distance_m == pytest.approx(math.hypot(0.9, 0.1), abs=1e-6)
    assert sightings[1].distance_m == pytest.approx(math.hypot(2.5, 0.2), abs=1e-6)
    assert det.frames == 1 and det.last_inference_s >= 0


def test_a_frame_of_another_size_uses_the_same_optics_at_that_size():
    box = _box_on_floor_point(CAM, 1.5, 0.4)
    big = LiveDetector(FixedModel([[2 * c for c in box]], [1]), CLASSES, CAM)
    (s,) = big.detect(np.zeros((480, 640, 3), np.uint8))
    assert s.distance_m == pytest.approx(math.hypot(1.5, 0.4), abs=1e-6)
    assert s.bearing_rad == pytest.approx(math.atan2(0.4, 1.5), abs=1e-6)


def test_configuration_mistakes_are_named():
    with pytest.raises(ValueError, match=r"camera.not_obstacles: \['dor'\]"):
        LiveDetector(FixedModel([], []), CLASSES, CAM, not_obstacles=("dor",))
    det = LiveDetector(FixedModel([[0, 0, 10, 200]], [9]), CLASSES, CAM)
    with pytest.raises(ValueError, match="label 9 outside 1..4"):
        det.detect(np.zeros((240, 320, 3), np.uint8))


def test_from_config_builds_the_faster_rcnn_with_the_configured_threads():
    import torch

    cfg = DetectorConfig(weights=None, width_multiplier=0.0625, input_size=64, fc_width=16,
                         rpn_pre_nms_top_n_test=200, rpn_post_nms_top_n_test=20,
                         score_threshold=0.0, torch_threads=1)
    det = LiveDetector.from_config(cfg, CameraSection())
    assert torch.get_num_threads() == 1  # the default here would be 2 (one per core)
    assert not det.model.training
    frame = np.random.default_rng(0).integers(0, 255, (240, 320, 3), np.uint8)
    sightings = det.detect(frame)
    # an untrained model says something (score threshold 0), and all of it is well formed
    assert all(s.cls in cfg.classes and s.cls not in ("door", "wall_corner") for s in sightings)
    assert all(0 <= s.distance_m <= 4.0 and abs(s.bearing_rad) < math.radians(40)
               for s in sightings)
    assert det.last_inference_s > 0


def test_the_daemons_path_rule_agrees_with_the_evaluations_path_decision():
    """perception.path_assessment (the daemon, on Sightings) and
    detection.training.evaluate.path_blocked_decision (the ROC metric, on boxes) are one
    rule: in the path when the obstacle's sides (on the rays through the bottom edge's ends,
    obstacle_depth_m behind it) reach within the half-width of the centre line, within the
    length ahead. They place the floor line half a pixel apart (evaluate uses the
    centre of the box's last pixel row, the daemon the box's bottom edge), so boxes within
    a few centimetres of the path's edges are left out of the comparison."""
    from alpha_n_daemon.detection.camera_model import CameraModel
    from alpha_n_daemon.detection.live_detector import box_to_sighting
    from alpha_n_daemon.detection.training.evaluate import PathGeometry, path_blocked_decision
    from alpha_n_daemon.perception.path_assessment import (
        forward_and_lateral,
        in_corridor,
    )

    cam = CameraModel(CAM.model_copy(update={"forward_offset_m": 0.0}))
    half_width, length = 0.2, 1.5
    rng = np.random.default_rng(5)
    x1 = rng.uniform(0, 300, 400)
    y2 = rng.uniform(90, 240, 400)
    boxes = np.stack([x1, y2 - 30, x1 + rng.uniform(4, 80, 400), y2], 1)
    decision = path_blocked_decision(boxes, np.ones(len(boxes)), cam,
                                     PathGeometry(half_width, length), 0.5)
    compared = agreed = 0
    for box, evaluated in zip(boxes, decision.in_path):
        s = box_to_sighting(box, "box", 1.0, cam)
        forward, _ = forward_and_lateral(s)
        right, left = s.lateral_span_m
        inner = 0.0 if right <= 0 <= left else min(abs(right), abs(left))
        if abs(forward - length) < 0.1 or abs(inner - half_width) < 0.03:
            continue
        daemon = in_corridor(s, half_width) and forward <= length
        compared += 1
        agreed += daemon == bool(evaluated)
    assert compared > 300 and agreed == compared
