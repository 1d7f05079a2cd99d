"""`[detector]` config section: the Faster R-CNN / VGG16 object detection module (paper §5).

Defaults describe the shipped Raspberry Pi model (`alpha_n_daemon/models/`: VGG16-BN at
width 0.25 and a 224 px shorter side, 100 proposals at test time); the paper's full-size
network is `width_multiplier = 1.0`, `batch_norm = false`, `input_size = 600`,
`fc_width = 4096`. `weights = "builtin"` (the default) loads the shipped model; None gives a
freshly initialised (untrained) network.
Every size that the reference design states at its 600 px input (anchor scales, the RPN's
minimum proposal size) is given at `anchor_reference_size` and scaled by
`input_size / anchor_reference_size`, so a model trained at 224 px keeps the same anchors
relative to the image.

Labels: class `i` of `classes` (0-based) is label `i + 1`; label 0 is the implicit background.
"""

from __future__ import annotations

import math

from pydantic import Field, ValidationInfo, field_validator, model_validator

from alpha_n_daemon.config_base import StrictModel
from alpha_n_daemon.detection.classes import OBSTACLE_CLASSES

# The shipped model's classes: the seven obstacle classes (`classes.OBSTACLE_CLASSES`, all of
# which the synthetic renderer draws). Doors and wall corners are left out: they are never
# in the path (the renderer's `in_path` is always False for them), so detecting them cannot
# change a stop decision, and they would cost the small network capacity and mAP for nothing.
DEFAULT_CLASSES: tuple[str, ...] = OBSTACLE_CLASSES

# Fields that define the network's shape: a checkpoint is only usable by a config that agrees
# on all of them (see model.build_model).
ARCHITECTURE_FIELDS: tuple[str, ...] = (
    "classes",
    "width_multiplier",
    "batch_norm",
    "anchor_scales",
    "anchor_ratios",
    "roi_output_size",
    "fc_width",
)


#: the largest value each of these tuples' items may take
_VALUE_LIMITS = {"anchor_scales": 10_000.0, "anchor_ratios": 100.0, "pixel_std_bgr": 255.0,
                 "bbox_target_stds": 10.0}


class DetectorConfig(StrictModel):
    """Configuration of the detector model, its training targets and its post-processing."""

    # ------------------------------------------------------------------ what it detects
    classes: tuple[str, ...] = Field(
        default=DEFAULT_CLASSES,
        description="object class names; background is implicit (label 0)",
    )

    # ------------------------------------------------------------------ input
    input_size: int = Field(
        default=224, ge=32, le=2000, description="shorter image side the network sees, px"
    )
    max_input_size: int | None = Field(
        default=None,
        ge=32,
        le=8192,
        description="cap on the longer side after resizing, px (reference design: 1000)",
    )
    pixel_mean_bgr: tuple[float, float, float] = (103.53, 116.28, 123.675)
    pixel_std_bgr: tuple[float, float, float] = (57.375, 57.12, 58.395)

    # ------------------------------------------------------------------ network
    width_multiplier: float = Field(
        default=0.25, gt=0.0, le=4.0, description="VGG16 channel widths x this (1.0 = paper)"
    )
    batch_norm: bool = Field(
        default=True,
        description="BatchNorm after every backbone conv (VGG16-BN); false = the paper's VGG16",
    )
    # Paper: 128, 256, 512. Ours (80, 200, 500 at 600 px = 30, 75, 187 px at 224) span the
    # synthetic objects' 15..230 px at 224 evenly in log scale; 128 would leave anything
    # under ~40 px (a third of them) without a fitting anchor.
    anchor_scales: tuple[float, ...] = (80.0, 200.0, 500.0)
    anchor_ratios: tuple[float, ...] = (0.5, 1.0, 2.0)
    anchor_reference_size: int = Field(default=600, ge=1, le=8192)
    roi_output_size: int = Field(default=7, ge=1, le=32)
    fc_width: int = Field(default=256, ge=8, le=16384,
                          description="width of the two fc layers (paper 4096)")
    dropout: float = Field(default=0.25, ge=0.0, lt=1.0)

    # ------------------------------------------------------------------ proposals (RPN)
    # Reference design: 12000 / 2000 / 6000 / 300. A 224 px input has only ~2400 anchors,
    # and 100 proposals at test time keep the head's cost small on the Pi.
    rpn_pre_nms_top_n_train: int = Field(default=2000, ge=1, le=100_000)
    rpn_post_nms_top_n_train: int = Field(default=600, ge=1, le=100_000)
    rpn_pre_nms_top_n_test: int = Field(default=1000, ge=1, le=100_000)
    rpn_post_nms_top_n_test: int = Field(default=100, ge=1, le=100_000)
    rpn_nms_iou: float = Field(default=0.7, gt=0.0, le=1.0)
    rpn_min_size: float = Field(
        default=16.0,
        ge=0.0,
        le=1000.0,
        description="min proposal side at anchor_reference_size, px",
    )

    # ------------------------------------------------------------------ detections
    det_nms_iou: float = Field(default=0.3, gt=0.0, le=1.0)
    score_threshold: float = Field(default=0.5, ge=0.0, le=1.0)
    max_detections: int = Field(default=100, ge=1, le=10_000)

    # ------------------------------------------------------------------ losses
    rpn_sigma: float = Field(default=3.0, gt=0.0, le=100.0)
    roi_sigma: float = Field(default=1.0, gt=0.0, le=100.0)
    bbox_target_stds: tuple[float, float, float, float] = (0.1, 0.1, 0.2, 0.2)

    # ------------------------------------------------------------------ RPN anchor sampling
    rpn_batch_size: int = Field(default=256, ge=1, le=100_000)
    rpn_fg_fraction: float = Field(default=0.5, gt=0.0, le=1.0)
    rpn_positive_iou: float = Field(default=0.7, gt=0.0, le=1.0)
    rpn_negative_iou: float = Field(default=0.3, ge=0.0, lt=1.0)
    rpn_border_margin: float = Field(
        default=0.0,
        ge=0.0, le=1000.0,
        description="anchors crossing the image border by more than this (px) are ignored",
    )

    # ------------------------------------------------------------------ RoI sampling
    roi_batch_size: int = Field(default=128, ge=1, le=100_000)
    roi_fg_fraction: float = Field(default=0.25, gt=0.0, le=1.0)
    roi_fg_iou: float = Field(default=0.5, gt=0.0, le=1.0)
    # 0.0 (Detectron) rather than py-faster-rcnn's 0.1: RoIs touching no object stay
    # eligible as background, so empty corridor frames still teach the head "nothing here".
    roi_bg_iou_low: float = Field(default=0.0, ge=0.0, lt=1.0)
    roi_bg_iou_high: float = Field(default=0.5, gt=0.0, le=1.0)

    # ------------------------------------------------------------------ runtime
    torch_threads: int = Field(default=2, ge=1, le=64)
    weights: str | None = Field(
        default="builtin",
        description="checkpoint path (model.save_checkpoint); \"builtin\": the shipped model; "
        "None: untrained",
    )

    # ------------------------------------------------------------------ validators
    @field_validator("classes")
    @classmethod
    def _check_classes(cls, v: tuple[str, ...]) -> tuple[str, ...]:
        if not v:
            raise ValueError("[detector] classes: need at least one class name")
        for name in v:
            if not name.strip():
                raise ValueError("[detector] classes: class names must not be empty")
            if name.strip().lower() in ("background", "__background__"):
                raise ValueError(
                    f"[detector] classes: {name!r} is implicit (label 0); do not list it"
                )
        dupes = sorted({n for n in v if v.count(n) > 1})
        if dupes:
            raise ValueError(f"[detector] classes: duplicate names {dupes}")
        return v

    @field_validator("anchor_scales", "anchor_ratios")
    @classmethod
    def _check_positive_list(cls, v: tuple[float, ...], info: ValidationInfo) -> tuple[float, ...]:
        name = info.field_name
        assert name is not None  # always set for a field validator
        if not v:
            raise ValueError(f"[detector] {name}: need at least one value")
        if len(v) > 16:
            raise ValueError(f"[detector] {name}: at most 16 values, got {len(v)}")
        top = _VALUE_LIMITS[name]
        bad = [x for x in v if not (math.isfinite(x) and 0 < x <= top)]
        if bad:
            raise ValueError(f"[detector] {name}: values must be > 0 and <= {top:g}, got "
                             + ", ".join(f"{x:g}" for x in bad))
        return v

    @field_validator("pixel_std_bgr", "bbox_target_stds")
    @classmethod
    def _check_stds(cls, v: tuple[float, ...], info: ValidationInfo) -> tuple[float, ...]:
        name = info.field_name
        assert name is not None  # always set for a field validator
        top = _VALUE_LIMITS[name]
        if any(not (math.isfinite(x) and 0 < x <= top) for x in v):
            raise ValueError(f"[detector] {name}: every std must be > 0 and <= {top:g}, got "
                             + ", ".join(f"{x:g}" for x in v))
        return v

    @field_validator("pixel_mean_bgr")
    @classmethod
    def _check_means(cls, v: tuple[float, ...]) -> tuple[float, ...]:
        if any(not (math.isfinite(x) and 0 <= x <= 255) for x in v):
            raise ValueError("[detector] pixel_mean_bgr: every mean must be >= 0 and <= 255, got "
                             + ", ".join(f"{x:g}" for x in v))
        return v

    @model_validator(mode="after")
    def _check_cross_fields(self) -> DetectorConfig:
        if self.max_input_size is not None and self.max_input_size < self.input_size:
            raise ValueError(
                f"[detector] max_input_size ({self.max_input_size:g}) must be >= input_size "
                f"({self.input_size:g})"
            )
        if self.rpn_post_nms_top_n_train > self.rpn_pre_nms_top_n_train:
            raise ValueError(
                "[detector] rpn_post_nms_top_n_train must be <= rpn_pre_nms_top_n_train "
                f"({self.rpn_post_nms_top_n_train:g} > {self.rpn_pre_nms_top_n_train:g})"
            )
        if self.rpn_post_nms_top_n_test > self.rpn_pre_nms_top_n_test:
            raise ValueError(
                "[detector] rpn_post_nms_top_n_test must be <= rpn_pre_nms_top_n_test "
                f"({self.rpn_post_nms_top_n_test:g} > {self.rpn_pre_nms_top_n_test:g})"
            )
        if self.rpn_negative_iou > self.rpn_positive_iou:
            raise ValueError(
                f"[detector] rpn_negative_iou ({self.rpn_negative_iou:g}) must be <= "
                f"rpn_positive_iou ({self.rpn_positive_iou:g})"
            )
        if self.roi_bg_iou_low >= self.roi_bg_iou_high:
            raise ValueError(
                f"[detector] roi_bg_iou_low ({self.roi_bg_iou_low:g}) must be < "
                f"roi_bg_iou_high ({self.roi_bg_iou_high:g})"
            )
        if self.roi_bg_iou_high > self.roi_fg_iou:
            raise ValueError(
                f"[detector] roi_bg_iou_high ({self.roi_bg_iou_high:g}) must be <= roi_fg_iou "
                f"({self.roi_fg_iou:g}): a RoI cannot be both foreground and background"
            )
        return self

    # ------------------------------------------------------------------ derived values
    @property
    def num_classes(self) -> int:
        """Number of object classes, background not counted."""
        return len(self.classes)

    @property
    def input_scale(self) -> float:
        """Factor from the reference design's 600 px sizes to this model's input."""
        return self.input_size / self.anchor_reference_size

    @property
    def scaled_anchor_scales(self) -> tuple[float, ...]:
        """Anchor sides (sqrt of area) in network-input pixels."""
        return tuple(s * self.input_scale for s in self.anchor_scales)

    @property
    def scaled_rpn_min_size(self) -> float:
        """Smallest proposal side kept by the proposal layer, network-input pixels."""
        return self.rpn_min_size * self.input_scale

    @property
    def num_anchors(self) -> int:
        """Anchors per feature-map location (k, 9 in the paper)."""
        return len(self.anchor_scales) * len(self.anchor_ratios)

    def label_name(self, label: int) -> str:
        """Name of a 1-based label (0 is 'background')."""
        if label == 0:
            return "background"
        if not 1 <= label <= self.num_classes:
            raise ValueError(f"label {label} outside 0..{self.num_classes}")
        return self.classes[label - 1]
