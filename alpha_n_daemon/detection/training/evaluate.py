"""Detector metrics (paper §5.2, Table 2, Fig. 4): mAP, the 2-fold table, path-blocked ROC.

Everything here is plain numpy on per-image records, so it is testable by hand and the live
obstacle pipeline can reuse the path decision without importing torch
(`run_detector` is the one function that needs a model; it imports torch itself).

Definitions used throughout (and in `alpha_n_daemon/models/README.md`):

- **AP** (per class): Pascal VOC 2010+ "all-point" interpolation. Detections of the class
  over all images, best score first, are matched greedily to unmatched ground truth of the
  same class with IoU >= `iou_threshold` (0.5); a match to a `difficult` object counts
  neither as TP nor FP; a second detection of an already matched object is a FP. AP is the
  area under the precision envelope (precision made monotone from the right) over recall.
  **mAP** is the mean AP over the classes that have at least one non-difficult object.
- **Table 2 folds**: the held-out set, in its order, is cut into two halves (fold 1: the
  first `n // 2` images, fold 2: the rest); each fold is evaluated on its own. Recall =
  TP / (TP + FN) and precision = TP / (TP + FP) count detections with score >= the operating
  `score_threshold`, matched as for AP (difficult objects ignored); the "average" columns
  are means over the two folds, as are the FP and FN columns.
- **Path blocked** (Fig. 4): an image is "blocked" when some detection with score >= the
  threshold lies in the path (`box_in_path`); the ground truth is the renderer's
  `path_blocked`. Its ROC score is the highest score of the in-path detections (0 when there
  are none), so "score >= threshold" reproduces the decision; the empiric ROC area is the
  Mann-Whitney statistic (ties count one half). Its precision is the share of images
  called blocked that are, its recall the sensitivity.
- **Style families** (`FamilyResult`): the same report on one style family's own held-out
  set (leave-one-style-out: a family the model never trained on measures its look alone).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from alpha_n_daemon.detection.camera_model import CameraModel

if TYPE_CHECKING:
    from alpha_n_daemon.detection.model import FasterRCNN


# ---------------------------------------------------------------------------- records
@dataclass(frozen=True)
class ImageRecord:
    """One evaluated image: its ground truth and the detector's output, in the same pixels.

    Labels are 1-based class indices (0 is background, never used here). `path_blocked` is
    the ground-truth flag when known (synthetic data), else None.
    """

    gt_boxes: np.ndarray  # float (G, 4) x1 y1 x2 y2
    gt_labels: np.ndarray  # int (G,)
    gt_difficult: np.ndarray  # bool (G,)
    det_boxes: np.ndarray  # float (D, 4)
    det_scores: np.ndarray  # float (D,)
    det_labels: np.ndarray  # int (D,)
    image_size: tuple[int, int] = (0, 0)  # (height, width) of the pixels above
    path_blocked: bool | None = None
    image_id: str = ""

    def __post_init__(self) -> None:
        g, d = len(self.gt_labels), len(self.det_scores)
        if self.gt_boxes.shape != (g, 4) or self.gt_difficult.shape != (g,):
            raise ValueError(f"ImageRecord {self.image_id!r}: ground-truth arrays disagree")
        if self.det_boxes.shape != (d, 4) or self.det_labels.shape != (d,):
            raise ValueError(f"ImageRecord {self.image_id!r}: detection arrays disagree")


def make_record(
    gt_boxes: Any, gt_labels: Any, det_boxes: Any, det_scores: Any, det_labels: Any,
    gt_difficult: Any = None, *, image_size: tuple[int, int] = (0, 0),
    path_blocked: bool | None = None, image_id: str = "",
) -> ImageRecord:
    """`ImageRecord` from anything array-like (lists, numpy, CPU tensors)."""
    gb = np.asarray(gt_boxes, np.float64).reshape(-1, 4)
    gl = np.asarray(gt_labels, np.int64).reshape(-1)
    gd = (np.zeros(len(gl), bool) if gt_difficult is None
          else np.asarray(gt_difficult, bool).reshape(-1))
    return ImageRecord(
        gt_boxes=gb, gt_labels=gl, gt_difficult=gd,
        det_boxes=np.asarray(det_boxes, np.float64).reshape(-1, 4),
        det_scores=np.asarray(det_scores, np.float64).reshape(-1),
        det_labels=np.asarray(det_labels, np.int64).reshape(-1),
        image_size=image_size, path_blocked=path_blocked, image_id=image_id,
    )


def iou_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """[N, M] IoU of (x1, y1, x2, y2) boxes, continuous coordinates (no +1)."""
    a = np.asarray(a, np.float64).reshape(-1, 4)
    b = np.asarray(b, np.float64).reshape(-1, 4)
    lt = np.maximum(a[:, None, :2], b[None, :, :2])
    rb = np.minimum(a[:, None, 2:], b[None, :, 2:])
    wh = np.clip(rb - lt, 0, None)
    inter = wh[..., 0] * wh[..., 1]
    area_a = np.clip(a[:, 2] - a[:, 0], 0, None) * np.clip(a[:, 3] - a[:, 1], 0, None)
    area_b = np.clip(b[:, 2] - b[:, 0], 0, None) * np.clip(b[:, 3] - b[:, 1], 0, None)
    union = area_a[:, None] + area_b[None, :] - inter
    return np.where(union > 0, inter / np.maximum(union, 1e-12), 0.0)


# ---------------------------------------------------------------------------- AP / mAP
def voc_ap(recall: np.ndarray, precision: np.ndarray) -> float:
    """VOC all-point interpolated AP: area under the monotone precision envelope.

    `recall` must be non-decreasing (detections sorted by score). Empty input gives 0.
    """
    r = np.concatenate(([0.0], np.asarray(recall, np.float64), [1.0]))
    p = np.concatenate(([0.0], np.asarray(precision, np.float64), [0.0]))
    p = np.maximum.accumulate(p[::-1])[::-1]  # envelope: best precision at recall >= r
    steps = np.nonzero(r[1:] != r[:-1])[0]
    return float(np.sum((r[steps + 1] - r[steps]) * p[steps + 1]))


@dataclass(frozen=True)
class Matches:
    """Detections of one class (or of all classes) matched to ground truth.

    `scores`, `tp`, `fp` are per detection, sorted by score descending; detections matched
    to difficult objects are dropped. `n_gt` counts non-difficult objects."""

    scores: np.ndarray
    tp: np.ndarray  # bool
    fp: np.ndarray  # bool
    n_gt: int


def match_class(records: Sequence[ImageRecord], label: int, iou_threshold: float = 0.5,
                min_score: float = -math.inf) -> Matches:
    """VOC matching of the `label` detections (score >= min_score) over all images."""
    entries: list[tuple[float, int, int]] = []  # (score, image, detection index)
    n_gt = 0
    for k, rec in enumerate(records):
        n_gt += int(np.sum((rec.gt_labels == label) & ~rec.gt_difficult))
        for d in np.nonzero((rec.det_labels == label) & (rec.det_scores >= min_score))[0]:
            entries.append((float(rec.det_scores[d]), k, int(d)))
    # Stable sort on score: equal scores keep image order, as the VOC devkit's sort does.
    entries.sort(key=lambda e: -e[0])
    used = {k: np.zeros(len(r.gt_labels), bool) for k, r in enumerate(records)}
    scores: list[float] = []
    tp: list[bool] = []
    fp: list[bool] = []
    for score, k, j in entries:
        rec = records[k]
        gt_idx = np.nonzero(rec.gt_labels == label)[0]
        best, best_iou = -1, 0.0
        if gt_idx.size:
            ious = iou_matrix(rec.det_boxes[j : j + 1], rec.gt_boxes[gt_idx])[0]
            b = int(np.argmax(ious))
            best, best_iou = int(gt_idx[b]), float(ious[b])
        if best >= 0 and best_iou >= iou_threshold:
            if rec.gt_difficult[best]:
                continue  # neither right nor wrong
            if not used[k][best]:
                used[k][best] = True
                scores.append(score)
                tp.append(True)
                fp.append(False)
                continue
        scores.append(score)
        tp.append(False)
        fp.append(True)
    return Matches(np.array(scores, np.float64), np.array(tp, bool), np.array(fp, bool), n_gt)


@dataclass(frozen=True)
class ClassAP:
    """AP of one class and its precision/recall curve (one point per detection)."""

    name: str
    ap: float
    n_gt: int
    n_det: int
    recall: np.ndarray
    precision: np.ndarray


@dataclass(frozen=True)
class MapResult:
    """mAP over the classes that have ground truth, and the per-class details."""

    map: float
    per_class: list[ClassAP]
    iou_threshold: float

    def as_dict(self) -> dict[str, Any]:
        return {
            "map": self.map,
            "iou_threshold": self.iou_threshold,
            "per_class": {c.name: {"ap": c.ap if c.n_gt else None, "n_gt": c.n_gt,
                                   "n_det": c.n_det} for c in self.per_class},
        }


def precision_recall(m: Matches) -> tuple[np.ndarray, np.ndarray]:
    """Cumulative (recall, precision) after each detection of `m`."""
    ctp = np.cumsum(m.tp)
    cfp = np.cumsum(m.fp)
    recall = ctp / m.n_gt if m.n_gt else np.zeros(len(ctp))
    precision = ctp / np.maximum(ctp + cfp, 1)
    return recall.astype(np.float64), precision.astype(np.float64)


def evaluate_map(records: Sequence[ImageRecord], classes: Sequence[str],
                 iou_threshold: float = 0.5) -> MapResult:
    """Per-class VOC AP and their mean (classes without ground truth are left out)."""
    per_class = []
    for i, name in enumerate(classes):
        m = match_class(records, i + 1, iou_threshold)
        recall, precision = precision_recall(m)
        ap = voc_ap(recall, precision) if m.n_gt else 0.0
        per_class.append(ClassAP(name, ap, m.n_gt, len(m.scores), recall, precision))
    with_gt = [c.ap for c in per_class if c.n_gt]
    return MapResult(float(np.mean(with_gt)) if with_gt else 0.0, per_class, iou_threshold)


# ---------------------------------------------------------------------------- Table 2
@dataclass(frozen=True)
class FoldResult:
    """Detection counts of one fold at the operating threshold."""

    fold: int
    n_images: int
    tp: int
    fp: int
    fn: int
    map: float

    @property
    def recall(self) -> float:
        return self.tp / (self.tp + self.fn) if self.tp + self.fn else 0.0

    @property
    def precision(self) -> float:
        return self.tp / (self.tp + self.fp) if self.tp + self.fp else 0.0


@dataclass(frozen=True)
class CrossValidation:
    """Table 2: per-fold recall/precision and the averages of the two folds."""

    folds: list[FoldResult]
    score_threshold: float

    @property
    def avg_recall(self) -> float:
        return float(np.mean([f.recall for f in self.folds]))

    @property
    def avg_precision(self) -> float:
        return float(np.mean([f.precision for f in self.folds]))

    @property
    def avg_fp(self) -> float:
        return float(np.mean([f.fp for f in self.folds]))

    @property
    def avg_fn(self) -> float:
        return float(np.mean([f.fn for f in self.folds]))

    def as_dict(self) -> dict[str, Any]:
        return {
            "score_threshold": self.score_threshold,
            "folds": [{"fold": f.fold, "n_images": f.n_images, "recall": f.recall,
                       "precision": f.precision, "tp": f.tp, "fp": f.fp, "fn": f.fn,
                       "map": f.map} for f in self.folds],
            "avg_recall": self.avg_recall, "avg_precision": self.avg_precision,
            "avg_fp": self.avg_fp, "avg_fn": self.avg_fn,
        }


def detection_counts(records: Sequence[ImageRecord], num_classes: int, score_threshold: float,
                     iou_threshold: float = 0.5) -> tuple[int, int, int]:
    """(TP, FP, FN) over all classes for detections with score >= score_threshold."""
    tp = fp = n_gt = 0
    for label in range(1, num_classes + 1):
        m = match_class(records, label, iou_threshold, min_score=score_threshold)
        tp += int(m.tp.sum())
        fp += int(m.fp.sum())
        n_gt += m.n_gt
    return tp, fp, n_gt - tp


def two_fold_split(n: int) -> tuple[range, range]:
    """The folds of Table 2: the first n // 2 images, then the rest."""
    half = n // 2
    return range(0, half), range(half, n)


def cross_validation(records: Sequence[ImageRecord], classes: Sequence[str],
                     score_threshold: float, iou_threshold: float = 0.5) -> CrossValidation:
    """Evaluate each half of the held-out set on its own (Table 2)."""
    if len(records) < 2:
        raise ValueError(f"cross_validation: need at least 2 images, got {len(records)}")
    folds = []
    for k, idx in enumerate(two_fold_split(len(records)), start=1):
        part = [records[i] for i in idx]
        tp, fp, fn = detection_counts(part, len(classes), score_threshold, iou_threshold)
        folds.append(FoldResult(k, len(part), tp, fp, fn,
                                evaluate_map(part, classes, iou_threshold).map))
    return CrossValidation(folds, score_threshold)


# ---------------------------------------------------------------------------- path decision
@dataclass(frozen=True)
class PathGeometry:
    """The rectangle ahead of the robot that counts as "its path" (robot frame, metres):
    forward 0..`length_m`, lateral -`half_width_m`..+`half_width_m`. The synthetic ground
    truth (`render_view(path_half_width_m=..., path_length_m=...)`) uses the same one."""

    half_width_m: float = 0.20
    length_m: float = 3.0

    def __post_init__(self) -> None:
        if not (self.half_width_m > 0 and self.length_m > 0):
            raise ValueError(f"PathGeometry: sizes must be > 0, got {self}")


@dataclass(frozen=True)
class GroundFootprint:
    """Where a box's bottom edge meets the floor (robot frame: x forward, y left)."""

    distance_m: float  # from the robot's reference point to the bottom-centre ground point
    bearing_rad: float  # of the bottom-centre point, positive left
    forward_m: float  # nearest forward distance of the bottom edge
    lateral_min_m: float  # lateral extent (sides taken obstacle_depth_m behind the near edge)
    lateral_max_m: float

    @property
    def lateral_centre_m(self) -> float:
        return 0.5 * (self.lateral_min_m + self.lateral_max_m)

    @property
    def half_width_m(self) -> float:
        return 0.5 * (self.lateral_max_m - self.lateral_min_m)


def box_ground_footprint(
    box: Sequence[float] | np.ndarray, camera: CameraModel
) -> GroundFootprint | None:
    """Ground position of a box that stands on the floor: its bottom edge (v = y2) is where
    the object touches the floor, so the ray through the bottom-centre pixel meets the floor
    at its near edge. The box's left and right edges show the obstacle's far corners, so its
    sides are taken `camera.config.obstacle_depth_m` behind the near edge (on the corner
    rays through the bottom-left and bottom-right pixels). None when the bottom edge is at
    or above the horizon (the ray never reaches the floor)."""
    x1, _, x2, y2 = (float(c) for c in box)
    # The box's bottom edge is the continuous coordinate y2; the last pixel row it covers
    # is centred half a pixel above, which keeps boxes touching the image bottom finite.
    v = y2 - 0.5
    dist, bear = camera.ground_points_from_pixels(np.array([x1, 0.5 * (x1 + x2), x2]),
                                                  np.array([v, v, v]))
    if not np.all(np.isfinite(dist)):
        return None
    fx, fy = dist * np.cos(bear), dist * np.sin(bear)
    # the side edges are the silhouette of the far corners: their floor is further ahead
    sides = camera.lateral_behind(fx[[0, 2]], fy[[0, 2]], camera.config.obstacle_depth_m)
    return GroundFootprint(float(dist[1]), float(bear[1]), float(fx.min()),
                           float(sides.min()), float(sides.max()))


def footprint_in_path(fp: GroundFootprint | None, path: PathGeometry) -> bool:
    """The near edge overlaps the path rectangle: |lateral centre| - half its ground width
    <= the path's half width, and it starts within `length_m` ahead. This is the detector's
    view of the renderer's rule (the footprint polygon overlaps the rectangle)."""
    if fp is None:
        return False
    lateral_gap = abs(fp.lateral_centre_m) - fp.half_width_m
    return lateral_gap <= path.half_width_m and fp.forward_m <= path.length_m


def box_in_path(
    box: Sequence[float] | np.ndarray, camera: CameraModel, path: PathGeometry
) -> bool:
    """Is an object with this image box (camera pixels) standing in the robot's path?"""
    return footprint_in_path(box_ground_footprint(box, camera), path)


@dataclass(frozen=True)
class PathDecision:
    """The path verdict of one image and the in-path detections behind it."""

    blocked: bool
    score: float  # best score among in-path detections (0 when none): the ROC score
    in_path: np.ndarray  # bool per detection


def path_blocked_decision(boxes: np.ndarray, scores: np.ndarray, camera: CameraModel,
                          path: PathGeometry, score_threshold: float) -> PathDecision:
    """Blocked when some detection with score >= score_threshold lies in the path.

    `boxes` are in `camera`'s pixels (use `camera.with_image_size` for another resolution).
    """
    boxes = np.asarray(boxes, np.float64).reshape(-1, 4)
    scores = np.asarray(scores, np.float64).reshape(-1)
    inside = np.array([box_in_path(b, camera, path) for b in boxes], np.bool_)
    best = float(scores[inside].max()) if inside.any() else 0.0
    return PathDecision(bool(inside.any() and best >= score_threshold), best, inside)


# ---------------------------------------------------------------------------- binary summary
def roc_auc(labels: ArrayLike, scores: ArrayLike) -> float:
    """Empiric ROC area: P(score of a positive > score of a negative), ties one half."""
    y = np.asarray(labels, bool)
    s = np.asarray(scores, np.float64)
    pos, neg = s[y], s[~y]
    if not len(pos) or not len(neg):
        return float("nan")
    greater = (pos[:, None] > neg[None, :]).sum()
    ties = (pos[:, None] == neg[None, :]).sum()
    return float((greater + 0.5 * ties) / (len(pos) * len(neg)))


def roc_curve(labels: ArrayLike, scores: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """(false-positive rate, true-positive rate) at every distinct threshold, from (0, 0)."""
    y = np.asarray(labels, bool)
    s = np.asarray(scores, np.float64)
    thresholds = np.unique(s)[::-1]
    n_pos, n_neg = max(int(y.sum()), 1), max(int((~y).sum()), 1)
    fpr, tpr = [0.0], [0.0]
    for t in thresholds:
        flagged = s >= t
        tpr.append(float((flagged & y).sum()) / n_pos)
        fpr.append(float((flagged & ~y).sum()) / n_neg)
    return np.array(fpr), np.array(tpr)


@dataclass(frozen=True)
class BinarySummary:
    """Fig. 4's summary statistics of the path-blocked decision."""

    n_cases: int
    n_correct: int
    tp: int
    tn: int
    fp: int
    fn: int
    auc: float
    score_threshold: float

    @property
    def accuracy(self) -> float:
        return self.n_correct / self.n_cases if self.n_cases else 0.0

    @property
    def sensitivity(self) -> float:
        return self.tp / (self.tp + self.fn) if self.tp + self.fn else float("nan")

    @property
    def specificity(self) -> float:
        return self.tn / (self.tn + self.fp) if self.tn + self.fp else float("nan")

    @property
    def precision(self) -> float:
        """Of the images called blocked, the share that were (nan when none was called)."""
        return self.tp / (self.tp + self.fp) if self.tp + self.fp else float("nan")

    @property
    def recall(self) -> float:
        """The sensitivity, by its detection name."""
        return self.sensitivity

    def as_dict(self) -> dict[str, Any]:
        return {
            "n_cases": self.n_cases, "n_correct": self.n_correct, "accuracy": self.accuracy,
            "sensitivity": self.sensitivity, "specificity": self.specificity,
            "precision": self.precision, "recall": self.recall,
            "pos_cases_missed": self.fn, "neg_cases_missed": self.fp,
            "tp": self.tp, "tn": self.tn, "roc_auc_empiric": self.auc,
            "score_threshold": self.score_threshold,
        }


def binary_summary(truth: ArrayLike, scores: ArrayLike,
                   score_threshold: float) -> BinarySummary:
    """Confusion counts of "score >= threshold" against `truth`, plus the empiric AUC."""
    y = np.asarray(truth, bool)
    s = np.asarray(scores, np.float64)
    if y.shape != s.shape:
        raise ValueError(f"binary_summary: {y.shape} labels vs {s.shape} scores")
    pred = s >= score_threshold
    tp, tn = int((pred & y).sum()), int((~pred & ~y).sum())
    fp, fn = int((pred & ~y).sum()), int((~pred & y).sum())
    return BinarySummary(len(y), tp + tn, tp, tn, fp, fn, roc_auc(y, s), score_threshold)


def record_camera(rec: ImageRecord, camera: CameraModel) -> CameraModel:
    """`camera` at the resolution of the record's image (its boxes are in those pixels)."""
    h, w = rec.image_size
    if (w, h) != (0, 0) and (w, h) != (camera.width, camera.height):
        return camera.with_image_size(w, h)
    return camera


def path_scores(records: Sequence[ImageRecord], camera: CameraModel,
                path: PathGeometry) -> tuple[np.ndarray, np.ndarray]:
    """(ground-truth blocked flags, ROC scores) of the records that have a path flag.

    Boxes are mapped into `camera`'s resolution when a record's image size differs."""
    truth, scores = [], []
    for rec in records:
        if rec.path_blocked is None:
            continue
        d = path_blocked_decision(rec.det_boxes, rec.det_scores, record_camera(rec, camera),
                                  path, 1.0)
        truth.append(rec.path_blocked)
        scores.append(d.score)
    return np.array(truth, bool), np.array(scores, np.float64)


# ---------------------------------------------------------------------------- full report
@dataclass
class EvaluationReport:
    """Everything `alpha-n detector evaluate` prints."""

    n_images: int
    classes: list[str]
    map_result: MapResult
    cross_validation: CrossValidation | None
    path: BinarySummary | None
    path_geometry: PathGeometry
    path_truth: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    path_score: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def as_dict(self) -> dict[str, Any]:
        return {
            "n_images": self.n_images,
            "classes": self.classes,
            "map50": self.map_result.map,
            "detection": self.map_result.as_dict(),
            "cross_validation": None if self.cross_validation is None
            else self.cross_validation.as_dict(),
            "path_blocked": None if self.path is None else self.path.as_dict(),
            "path_geometry": {"half_width_m": self.path_geometry.half_width_m,
                              "length_m": self.path_geometry.length_m},
        }


def evaluate_records(records: Sequence[ImageRecord], classes: Sequence[str],
                     camera: CameraModel, path: PathGeometry, score_threshold: float,
                     iou_threshold: float = 0.5) -> EvaluationReport:
    """mAP, Table 2 and Fig. 4 for a list of records (detections kept down to a low score
    so the PR and ROC curves are complete; `score_threshold` is the operating point)."""
    truth, scores = path_scores(records, camera, path)
    return EvaluationReport(
        n_images=len(records),
        classes=list(classes),
        map_result=evaluate_map(records, classes, iou_threshold),
        cross_validation=(cross_validation(records, classes, score_threshold, iou_threshold)
                          if len(records) >= 2 else None),
        path=binary_summary(truth, scores, score_threshold) if len(truth) else None,
        path_geometry=path,
        path_truth=truth,
        path_score=scores,
    )


def _pct(x: float) -> str:
    return "n/a" if x is None or not math.isfinite(x) else f"{100 * x:.2f}"


def format_report(rep: EvaluationReport) -> str:
    """The report as text: mAP and per-class AP, Table 2, Fig. 4's summary."""
    lines = [f"held-out images: {rep.n_images}",
             f"mAP@{rep.map_result.iou_threshold:g} (VOC all-point): "
             f"{rep.map_result.map:.4f}", "per-class AP:"]
    for c in rep.map_result.per_class:
        ap = f"{c.ap:.4f}" if c.n_gt else "  n/a "
        lines.append(f"  {c.name:<14} {ap}  ({c.n_gt} objects, {c.n_det} detections)")
    cv = rep.cross_validation
    if cv is not None:
        lines += ["", f"2-fold cross-validation (Table 2), score >= {cv.score_threshold:g}:",
                  f"  {'n-Fold':<9}{'Recall':>8}{'Precision':>11}{'Avg Recall':>12}"
                  f"{'Avg Precision':>15}{'FP':>8}{'FN':>8}"]
        for k, f in enumerate(cv.folds):
            avg = (f"{_pct(cv.avg_recall):>12}{_pct(cv.avg_precision):>15}"
                   f"{cv.avg_fp:>8.1f}{cv.avg_fn:>8.1f}") if k == 0 else ""
            name = f"fold {f.fold}"
            lines.append(f"  {name:<9}{_pct(f.recall):>8}{_pct(f.precision):>11}{avg}")
        lines.append("  (folds: first and second half of the held-out set; FP/FN averaged)")
    p = rep.path
    if p is not None:
        g = rep.path_geometry
        lines += ["", f"path blocked (Fig. 4), path {g.length_m:g} m x +/-{g.half_width_m:g} m,"
                  f" score >= {p.score_threshold:g}:",
                  f"  Number of Cases     {p.n_cases}",
                  f"  Number Correct      {p.n_correct}",
                  f"  Accuracy            {_pct(p.accuracy)}%",
                  f"  Sensitivity         {_pct(p.sensitivity)}%",
                  f"  Specificity         {_pct(p.specificity)}%",
                  f"  Pos Cases Missed    {p.fn}",
                  f"  Neg Cases Missed    {p.fp}",
                  f"  Empiric ROC Area    {p.auc:.4f}"]
    return "\n".join(lines)


# ---------------------------------------------------------------------------- style families
@dataclass
class FamilyResult:
    """The evaluation of one style family's held-out set (leave-one-style-out protocol):
    `seen_in_training` is whether the model's training scenes included the family (None
    when the checkpoint does not say)."""

    style: str
    seed: int
    seen_in_training: bool | None
    report: EvaluationReport
    seconds_per_image: float = 0.0

    @property
    def n_objects(self) -> int:
        """Non-difficult ground-truth objects: mAP means something only when > 0."""
        return sum(c.n_gt for c in self.report.map_result.per_class)

    @property
    def map50(self) -> float | None:
        return self.report.map_result.map if self.n_objects else None

    @property
    def n_blocked(self) -> int:
        return int(self.report.path_truth.sum())

    def as_dict(self) -> dict[str, Any]:
        p = self.report.path
        return {
            "style": self.style, "seed": self.seed, "seen_in_training": self.seen_in_training,
            "n_images": self.report.n_images, "n_objects": self.n_objects,
            "n_blocked": self.n_blocked, "map50": self.map50,
            "path_accuracy": None if p is None else p.accuracy,
            "path_precision": None if p is None else p.precision,
            "path_recall": None if p is None else p.recall,
            "detection": self.report.map_result.as_dict(),
            "path_blocked": None if p is None else p.as_dict(),
            "seconds_per_image": self.seconds_per_image,
        }


def format_family_table(results: Sequence[FamilyResult]) -> str:
    """One line per style family: mAP@0.5 and the path-blocked accuracy, precision, recall."""
    lines = [f"  {'family':<22}{'seen':>5}{'images':>8}{'blocked':>8}{'objects':>8}"
             f"{'mAP@0.5':>9}{'accuracy':>10}{'precision':>10}{'recall':>8}{'ROC':>7}"]
    for r in results:
        p = r.report.path
        seen = {True: "yes", False: "no", None: "?"}[r.seen_in_training]
        m = "n/a" if r.map50 is None else f"{r.map50:.4f}"
        acc, prec, rec, auc = ("n/a",) * 4 if p is None else (
            _pct(p.accuracy), _pct(p.precision), _pct(p.recall),
            "n/a" if not math.isfinite(p.auc) else f"{p.auc:.3f}")
        lines.append(f"  {r.style:<22}{seen:>5}{r.report.n_images:>8}{r.n_blocked:>8}"
                     f"{r.n_objects:>8}{m:>9}{acc:>10}{prec:>10}{rec:>8}{auc:>7}")
    lines.append("  (accuracy, precision, recall: the path-blocked decision, in %; "
                 "seen: the family was in the model's training scenes)")
    return "\n".join(lines)


# ---------------------------------------------------------------------------- running a model
def run_detector(model: FasterRCNN, images: Sequence[np.ndarray],
                 score_threshold: float | None = None) -> list[tuple[np.ndarray, ...]]:
    """(boxes, scores, labels) numpy arrays per BGR image, boxes in that image's pixels.

    `score_threshold` temporarily overrides the model's (evaluation wants low-score
    detections too, for complete PR/ROC curves)."""
    import torch

    cfg = model.cfg
    if score_threshold is not None:
        model.cfg = cfg.model_copy(update={"score_threshold": score_threshold})
    was_training = model.training
    model.eval()
    out: list[tuple[np.ndarray, ...]] = []
    try:
        with torch.inference_mode():
            for img in images:
                d = model.detect(img)
                out.append((d.boxes.numpy().astype(np.float64), d.scores.numpy().astype(
                    np.float64), d.labels.numpy().astype(np.int64)))
    finally:
        model.cfg = cfg
        model.train(was_training)
    return out
