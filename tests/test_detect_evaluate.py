"""Detector metrics against hand computations: VOC all-point AP, the Table 2 folds, the
path-blocked decision (camera geometry) and Fig. 4's confusion counts and empiric ROC area."""

from __future__ import annotations

import math

import numpy as np
import pytest

from alpha_n_daemon.detection.camera_model import CameraConfig, CameraModel
from alpha_n_daemon.detection.training.evaluate import (
    PathGeometry,
    binary_summary,
    box_ground_footprint,
    box_in_path,
    cross_validation,
    evaluate_map,
    evaluate_records,
    format_report,
    make_record,
    match_class,
    path_blocked_decision,
    roc_auc,
    roc_curve,
    two_fold_split,
    voc_ap,
)
from alpha_n_daemon.detection.training.synth import SyntheticDataset

CLASSES = ("box", "cone")


def rec(gt, gl, det, ds, dl, diff=None, blocked=None):  # type: ignore[no-untyped-def]
    return make_record(gt, gl, det, ds, dl, diff, path_blocked=blocked)


# ---------------------------------------------------------------------------- AP
def test_voc_ap_all_point_interpolation_by_hand() -> None:
    # recall 0.5, 0.5, 1.0 / precision 1, 0.5, 2/3: the envelope is 1 up to recall 0.5 and
    # 2/3 after, so AP = 0.5 * 1 + 0.5 * 2/3 (11-point would give 8/11 * ... differently)
    assert voc_ap(np.array([0.5, 0.5, 1.0]), np.array([1.0, 0.5, 2 / 3])) == pytest.approx(
        0.5 + 1 / 3)
    assert voc_ap(np.array([]), np.array([])) == 0.0
    assert voc_ap(np.array([1.0]), np.array([1.0])) == pytest.approx(1.0)
    # never reaching full recall: the rest of the axis contributes nothing
    assert voc_ap(np.array([0.25, 0.5]), np.array([1.0, 1.0])) == pytest.approx(0.5)


def test_map_matching_rules_by_hand() -> None:
    a = [0, 0, 10, 10]
    b = [20, 20, 30, 30]
    c = [40, 0, 50, 10]
    records = [
        # image 0: two boxes (class 1); detections: TP 0.9, duplicate of it (FP) 0.8
        rec([a, b], [1, 1], [a, [0, 0, 10, 11]], [0.9, 0.8], [1, 1]),
        # image 1: one box (class 1) and a difficult one; TP 0.7, a miss-placed FP 0.6,
        # a detection on the difficult object (ignored) 0.95
        rec([c, a], [1, 1], [c, [100, 100, 110, 110], a], [0.7, 0.6, 0.95], [1, 1, 1],
            diff=[False, True]),
    ]
    m = match_class(records, 1)
    assert m.n_gt == 3  # the difficult object is not counted
    assert m.scores.tolist() == [0.9, 0.8, 0.7, 0.6]  # 0.95 (difficult) dropped
    assert m.tp.tolist() == [True, False, True, False]
    # recall 1/3 1/3 2/3 2/3, precision 1 1/2 2/3 1/2 -> AP = 1/3 * 1 + 1/3 * 2/3 = 5/9
    result = evaluate_map(records, CLASSES)
    assert result.per_class[0].ap == pytest.approx(5 / 9)
    # class 2 has no ground truth: reported, but left out of the mean
    assert result.per_class[1].n_gt == 0
    assert result.map == pytest.approx(5 / 9)


def test_iou_threshold_and_wrong_class() -> None:
    gt = [0, 0, 10, 10]
    shifted = [0, 0, 10, 20]  # IoU 0.5 exactly: counts (VOC uses >=)
    far = [0, 0, 10, 21]  # IoU 10/21 < 0.5
    r = [rec([gt], [1], [shifted], [0.9], [1]), rec([gt], [1], [far], [0.9], [1]),
         rec([gt], [1], [gt], [0.9], [2])]  # right box, wrong class
    assert match_class(r[:1], 1).tp.tolist() == [True]
    assert match_class(r[1:2], 1).tp.tolist() == [False]
    assert match_class(r[2:], 1).n_gt == 1 and len(match_class(r[2:], 1).scores) == 0
    assert match_class(r[2:], 2).fp.tolist() == [True]


# ---------------------------------------------------------------------------- Table 2
def test_two_fold_table_on_a_toy_set() -> None:
    a, b, c = [0, 0, 10, 10], [20, 20, 30, 30], [40, 0, 50, 10]
    records = [
        rec([a, b], [1, 2], [a, c], [0.9, 0.8], [1, 1]),  # TP, FP
        rec([c], [1], [c], [0.3], [1]),  # below the 0.5 threshold: FN
        rec([a], [2], [a], [0.6], [2]),  # TP
        rec([b], [1], [], [], []),  # FN
    ]
    assert [list(f) for f in two_fold_split(5)] == [[0, 1], [2, 3, 4]]
    cv = cross_validation(records, CLASSES, score_threshold=0.5)
    f1, f2 = cv.folds
    # fold 1: objects a(1), b(2), c(1); b has no detection -> FN; TP a; FP c in image 0;
    # c in image 1 only at 0.3 -> FN
    assert (f1.tp, f1.fp, f1.fn, f1.n_images) == (1, 1, 2, 2)
    assert (f2.tp, f2.fp, f2.fn, f2.n_images) == (1, 0, 1, 2)
    assert f1.recall == pytest.approx(1 / 3) and f1.precision == pytest.approx(1 / 2)
    assert f2.recall == pytest.approx(1 / 2) and f2.precision == pytest.approx(1.0)
    assert cv.avg_recall == pytest.approx((1 / 3 + 1 / 2) / 2)
    assert cv.avg_precision == pytest.approx(3 / 4)
    assert cv.avg_fp == pytest.approx(0.5) and cv.avg_fn == pytest.approx(1.5)
    with pytest.raises(ValueError, match="at least 2"):
        cross_validation(records[:1], CLASSES, 0.5)


# ---------------------------------------------------------------------------- Fig. 4 summary
def test_binary_summary_and_roc_auc_by_hand() -> None:
    truth = [True, True, True, False, False, False, False]
    scores = [0.9, 0.6, 0.2, 0.7, 0.2, 0.0, 0.0]
    s = binary_summary(truth, scores, 0.5)
    assert (s.tp, s.fn, s.fp, s.tn) == (2, 1, 1, 3)
    assert s.n_cases == 7 and s.n_correct == 5
    assert s.accuracy == pytest.approx(5 / 7)
    assert s.sensitivity == pytest.approx(2 / 3) and s.specificity == pytest.approx(3 / 4)
    d = s.as_dict()
    assert d["pos_cases_missed"] == 1 and d["neg_cases_missed"] == 1
    # pairs (pos, neg): 0.9 beats all 4; 0.6 beats 3; 0.2 beats two zeros and ties 0.2
    assert roc_auc(truth, scores) == pytest.approx((4 + 3 + 2.5) / 12)
    assert s.auc == pytest.approx((4 + 3 + 2.5) / 12)
    assert math.isnan(roc_auc([True, True], [0.1, 0.2]))  # no negatives: undefined
    fpr, tpr = roc_curve(truth, scores)
    assert (fpr[0], tpr[0]) == (0.0, 0.0) and (fpr[-1], tpr[-1]) == (1.0, 1.0)
    # trapezoid area under the empiric curve is the Mann-Whitney statistic
    assert np.trapezoid(tpr, fpr) == pytest.approx((4 + 3 + 2.5) / 12)


# ---------------------------------------------------------------------------- path geometry
def _box_on_floor(cam: CameraModel, forward: float, left: float, right: float,
                  height_px: float = 20.0) -> list[float]:
    """The image box of a thin object whose near edge runs from (forward, left) to
    (forward, right) on the floor (robot frame, y positive left)."""
    ul = cam.project_point(forward, left, 0.0)
    ur = cam.project_point(forward, right, 0.0)
    assert ul is not None and ur is not None
    v = ul[1]
    return [ul[0], v - height_px, ur[0], v]


def test_box_ground_footprint_inverts_the_camera() -> None:
    # a thin object (obstacle_depth_m = 0): its sides are where the bottom edge's ends are
    cam = CameraModel(CameraConfig(obstacle_depth_m=0.0))
    box = _box_on_floor(cam, 1.5, 0.30, 0.10)
    fp = box_ground_footprint(box, cam)
    assert fp is not None
    # the decision uses the last pixel row (half a pixel up): a few cm of slack at 1.5 m
    assert fp.forward_m == pytest.approx(1.5, abs=0.05)
    assert fp.lateral_min_m == pytest.approx(0.10, abs=0.01)
    assert fp.lateral_max_m == pytest.approx(0.30, abs=0.01)
    d, brg = cam.ground_point_from_pixel(0.5 * (box[0] + box[2]), box[3] - 0.5)
    assert fp.distance_m == pytest.approx(d) and fp.bearing_rad == pytest.approx(brg)
    above = [100, 10, 120, cam.horizon_v - 1]  # bottom edge above the horizon
    assert box_ground_footprint(above, cam) is None


def test_box_sides_are_taken_obstacle_depth_behind_the_near_edge() -> None:
    # The side edges of a deep object's box are its far corners: the floor under them lies
    # obstacle_depth_m further on along the same rays, so lateral offsets grow by
    # (forward + depth) / forward from the lens (here the lens is the reference point).
    cam = CameraModel(CameraConfig(obstacle_depth_m=0.3))
    thin = CameraModel(CameraConfig(obstacle_depth_m=0.0))
    box = _box_on_floor(thin, 1.5, 0.30, 0.10)
    fp, fp_thin = box_ground_footprint(box, cam), box_ground_footprint(box, thin)
    assert fp is not None and fp_thin is not None
    scale = (fp_thin.forward_m + 0.3) / fp_thin.forward_m
    assert fp.lateral_min_m == pytest.approx(fp_thin.lateral_min_m * scale, rel=0.02)
    assert fp.lateral_max_m == pytest.approx(fp_thin.lateral_max_m * scale, rel=0.02)
    assert (fp.forward_m, fp.distance_m) == (fp_thin.forward_m, fp_thin.distance_m)
    # a box straddling the centre line stays on both sides of it
    ahead = box_ground_footprint(_box_on_floor(thin, 1.5, 0.05, -0.05), cam)
    assert ahead is not None and ahead.lateral_min_m < 0 < ahead.lateral_max_m


def test_box_in_path_rules() -> None:
    cam = CameraModel.default()
    path = PathGeometry(half_width_m=0.20, length_m=3.0)
    assert box_in_path(_box_on_floor(cam, 1.5, 0.05, -0.05), cam, path)  # dead ahead
    assert box_in_path(_box_on_floor(cam, 1.5, 0.40, 0.15), cam, path)  # overlaps the edge
    assert not box_in_path(_box_on_floor(cam, 1.5, 0.60, 0.30), cam, path)  # beside
    assert not box_in_path(_box_on_floor(cam, 1.5, -0.30, -0.60), cam, path)  # other side
    assert not box_in_path(_box_on_floor(cam, 3.6, 0.1, -0.1), cam, path)  # beyond 3 m
    assert box_in_path(_box_on_floor(cam, 3.6, 0.1, -0.1), cam, PathGeometry(0.2, 4.0))


def test_path_decision_uses_threshold_and_best_in_path_score() -> None:
    cam = CameraModel.default()
    path = PathGeometry()
    inside = _box_on_floor(cam, 1.0, 0.1, -0.1)
    beside = _box_on_floor(cam, 1.0, 0.9, 0.6)
    boxes, scores = np.array([inside, beside]), np.array([0.4, 0.95])
    d = path_blocked_decision(boxes, scores, cam, path, 0.5)
    assert d.in_path.tolist() == [True, False]
    assert not d.blocked and d.score == pytest.approx(0.4)
    assert path_blocked_decision(boxes, scores, cam, path, 0.3).blocked
    empty = path_blocked_decision(np.zeros((0, 4)), np.zeros(0), cam, path, 0.5)
    assert not empty.blocked and empty.score == 0.0


def test_decision_agrees_with_renderer_ground_truth() -> None:
    # Fed the renderer's own boxes, the decision must reproduce its in_path flags for
    # nearly every object. Taking the box's sides at its bottom edge's distance
    # (obstacle_depth_m = 0) agrees on 96.5% of these objects and 92.5% of the images; the
    # default 0.4 m depth on all 86 objects and all 40 images.
    ds = SyntheticDataset(40, seed=11, path_half_width_m=0.20, path_length_m=3.0)
    path = PathGeometry(0.20, 3.0)
    agree = total = 0
    blocked_ok = 0
    for i in range(len(ds)):
        f = ds.frame(i)
        d = path_blocked_decision(f.boxes, np.ones(len(f)), ds.camera, path, 0.5)
        agree += int((d.in_path == f.in_path).sum())
        total += len(f)
        blocked_ok += d.blocked == f.path_blocked
    assert total > 60
    assert agree / total >= 0.98
    assert blocked_ok / len(ds) >= 0.97


def test_report_text_and_dict() -> None:
    cam = CameraModel.default()
    inside = _box_on_floor(cam, 1.0, 0.1, -0.1)
    r = [make_record([inside], [1], [inside], [0.9], [1], path_blocked=True,
                     image_size=(cam.height, cam.width)),
         make_record([], [], [], [], [], path_blocked=False,
                     image_size=(cam.height, cam.width))]
    rep = evaluate_records(r, CLASSES, cam, PathGeometry(), 0.5)
    assert rep.map_result.map == pytest.approx(1.0)
    assert rep.path is not None and rep.path.accuracy == 1.0 and rep.path.auc == 1.0
    text = format_report(rep)
    for needle in ("mAP@0.5", "box", "fold 1", "fold 2", "Number of Cases     2",
                   "Sensitivity", "Empiric ROC Area    1.0000"):
        assert needle in text
    d = rep.as_dict()
    assert d["map50"] == pytest.approx(1.0)
    assert d["path_blocked"]["n_correct"] == 2
    assert len(d["cross_validation"]["folds"]) == 2
