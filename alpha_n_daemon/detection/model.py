"""Faster R-CNN with a VGG16 backbone (paper §5): the model, pre-processing, checkpoints.

Training (batch of 1 is the reference design; N >= 1 works, losses are averaged over
images): `model.train(); losses = model(images, targets)` gives the four losses
(`rpn_objectness`, `rpn_box`, `roi_class`, `roi_box`); their sum is what SGD minimises.
Inference: `model.eval(); dets = model(images)` gives one `Detections` per image in the
pixels of the network input, or `model.detect(frame_bgr)` for one camera frame in its own
pixels. Without gradients (inference mode or no_grad) and in eval mode the model runs
inference copies of its backbone, RPN head and RoI head (`inference_modules`: BatchNorm
folded into the convs, channels-last) and the gather-based RoI pooling; the same detections
to float rounding (docs/detector-speed.md).

Targets: `{"boxes": float [G, 4] (x1, y1, x2, y2) in network-input pixels, "labels": int64
[G] in 1..num_classes}` (label i is `cfg.classes[i - 1]`; 0 is background). G may be 0.
"""

from __future__ import annotations

import pickle
import re
import stat
import warnings
import zipfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from pydantic import ValidationError
from torch import Tensor, nn

from alpha_n_daemon.detection.anchors import AnchorGenerator
from alpha_n_daemon.detection.boxes import (
    batched_nms,
    clip_boxes,
    decode_boxes,
    remove_small_boxes,
)
from alpha_n_daemon.detection.config import ARCHITECTURE_FIELDS, DetectorConfig
from alpha_n_daemon.detection.head import RoIHead, sample_proposal_targets
from alpha_n_daemon.detection.losses import (
    box_regression_loss,
    classification_loss,
    objectness_loss,
)
from alpha_n_daemon.detection.roi_pool import roi_pool
from alpha_n_daemon.detection.rpn import RPNHead, assign_anchor_targets, generate_proposals
from alpha_n_daemon.detection.vgg import VGG16Backbone

CHECKPOINT_FORMAT = "alpha-n/faster-rcnn-vgg16/1"

#: The size rule's bound on the network input's longer side, as a multiple of `input_size`,
#: where `[detector] max_input_size` sets none. The rule scales the shorter side to
#: input_size, so unbounded an image of extreme aspect ratio grows without limit: a 1 x 4000 px
#: strip became 224 x 896,000 px (2.4 GB of input floats, then convolutions that never end).
#: 8x is far wider than any camera frame (16:9 is 1.78; the reference design's own cap, 1000 px
#: at a 600 px input, is 1.67), so real frames never meet it, and the largest network input
#: (224 x 1792 px for the shipped model) costs about 6x a 4:3 frame: bounded on every path,
#: the daemon's camera frames included.
MAX_ASPECT_RATIO = 8.0
#: The shorter side an image needs for the detector to accept it (`image_size_problem`): one
#: cell of the backbone's feature map (its stride, 16 px). A smaller image holds less than a
#: cell's worth of pixels; scaling it up to input_size only makes up what the network sees.
MIN_IMAGE_SIDE = 16

Target = dict[str, Tensor]


@dataclass(frozen=True, slots=True)
class Detections:
    """Detected objects of one image, best score first."""

    boxes: Tensor  #: [D, 4] float (x1, y1, x2, y2), pixels
    scores: Tensor  #: [D] float in [0, 1], softmax probability of the label
    labels: Tensor  #: [D] int64 in 1..num_classes

    def __len__(self) -> int:
        return int(self.scores.shape[0])

    def to_original(self, scale: float, original_size: tuple[int, int]) -> Detections:
        """The same detections in the pixels of the image before `preprocess` resized it."""
        boxes = boxes_to_original(self.boxes, scale, original_size)
        return Detections(boxes, self.scores, self.labels)


class FasterRCNN(nn.Module):
    """VGG16 conv1_1..conv5_3 -> RPN -> RoI pooling -> fc head, as configured by `cfg`."""

    bbox_stds: Tensor  # a buffer (see __init__)

    def __init__(self, cfg: DetectorConfig):
        super().__init__()
        self.cfg = cfg
        self.backbone = VGG16Backbone(cfg.width_multiplier, cfg.batch_norm)
        channels = self.backbone.out_channels
        self.anchor_generator = AnchorGenerator(
            cfg.scaled_anchor_scales, cfg.anchor_ratios, self.backbone.stride
        )
        # The RPN's 3x3 conv keeps conv5_3's width (512 in the reference design).
        self.rpn = RPNHead(channels, channels, self.anchor_generator.num_anchors)
        self.roi_head = RoIHead(
            channels, cfg.roi_output_size, cfg.fc_width, cfg.num_classes, cfg.dropout
        )
        self.register_buffer(
            "bbox_stds", torch.tensor(cfg.bbox_target_stds, dtype=torch.float32), persistent=False
        )
        self._fast: _InferenceCopies | None = None  # (not a submodule: no state_dict entry)

    def inference_modules(self) -> tuple[nn.Module, nn.Module, nn.Module]:
        """(backbone, RPN head, RoI head) for inference: `VGG16Backbone.inference_copy`
        (BatchNorm folded into the convolutions, channels-last), `RPNHead.inference_copy`
        (channels-last weights) and `RoIHead.inference_copy` (takes the channels-last pooled
        features `roi_pool_table` gives, without a transpose), made on first use and made
        again whenever one of their weights or BN statistics has changed since: an
        optimiser step or a load_state_dict (each bumps the tensor's version), a `.to()`
        (new storage), a parameter or layer replaced (another object). So they always
        compute what `self.backbone`, `self.rpn` and `self.roi_head` compute in eval mode,
        to float rounding. The plain modules where versions cannot be read (tensors made in
        inference mode)."""
        fast = self._fast
        plain = (self.backbone, self.rpn, self.roi_head)
        layers = _InferenceCopies.layers_of(*plain)
        try:
            if fast is None or not fast.matches(plain, layers):
                self._fast = fast = _InferenceCopies.of(plain, layers)
        except RuntimeError:  # inference tensors keep no version counter
            self._fast = None
            return plain
        return fast.copies

    def inference_backbone(self) -> nn.Module:
        """The backbone for inference (see `inference_modules`)."""
        return self.inference_modules()[0]

    # ------------------------------------------------------------------ forward
    def forward(
        self,
        images: Tensor,
        targets: Sequence[Target] | None = None,
        image_sizes: Sequence[tuple[int, int]] | None = None,
    ) -> dict[str, Tensor] | list[Detections]:
        """Losses (training mode, targets required) or detections (eval mode).

        `image_sizes` gives each image's valid (height, width) when a batch is zero-padded
        to a common size; by default every image fills the tensor.
        """
        if images.dim() != 4 or images.shape[1] != 3:
            raise ValueError(f"FasterRCNN: images must be [N, 3, H, W], got {tuple(images.shape)}")
        n, _, height, width = images.shape
        sizes = list(image_sizes) if image_sizes is not None else [(height, width)] * n
        if len(sizes) != n:
            raise ValueError(f"FasterRCNN: {len(sizes)} image_sizes for {n} images")
        if self.training:
            if targets is None or len(targets) != n:
                raise ValueError("FasterRCNN: training needs one target dict per image")
            for i, t in enumerate(targets):
                self._check_target(i, t)

        backbone: nn.Module = self.backbone
        rpn: nn.Module = self.rpn
        head: nn.Module = self.roi_head
        if not (self.training or torch.is_grad_enabled()):
            # inference: the fused channels-last copies (same values to float rounding)
            backbone, rpn, head = self.inference_modules()
            images = images.contiguous(memory_format=torch.channels_last)
        features = backbone(images)
        anchors = self.anchor_generator(features.shape[-2], features.shape[-1], features.device)
        objectness, deltas = rpn(features)
        if self.training:
            assert targets is not None
            return self._losses(features, anchors, objectness, deltas, targets, sizes)
        return self._detect(features, anchors, objectness, deltas, sizes, head)

    def _check_target(self, i: int, t: Target) -> None:
        if "boxes" not in t or "labels" not in t:
            raise ValueError(f"target {i}: needs 'boxes' and 'labels'")
        boxes, labels = t["boxes"], t["labels"]
        if boxes.dim() != 2 or boxes.shape[1] != 4 or labels.shape != (boxes.shape[0],):
            raise ValueError(
                f"target {i}: boxes must be [G, 4] and labels [G], got "
                f"{tuple(boxes.shape)} and {tuple(labels.shape)}"
            )
        if labels.numel() and (int(labels.min()) < 1 or int(labels.max()) > self.cfg.num_classes):
            raise ValueError(
                f"target {i}: labels must be in 1..{self.cfg.num_classes} (0 is background), "
                f"got {labels.tolist()}"
            )
        flipped = (boxes[:, 2] <= boxes[:, 0]) | (boxes[:, 3] <= boxes[:, 1])
        if bool(flipped.any()):
            raise ValueError(f"target {i}: every box needs x2 > x1 and y2 > y1")

    # ------------------------------------------------------------------ training
    def _losses(
        self,
        features: Tensor,
        anchors: Tensor,
        objectness: Tensor,
        deltas: Tensor,
        targets: Sequence[Target],
        sizes: Sequence[tuple[int, int]],
    ) -> dict[str, Tensor]:
        cfg = self.cfg
        n = features.shape[0]
        rpn_cls = features.new_zeros(())
        rpn_box = features.new_zeros(())
        rois, roi_labels, roi_targets = [], [], []
        for i in range(n):
            gt_boxes = targets[i]["boxes"].to(features.device, torch.float32)
            gt_labels = targets[i]["labels"].to(features.device, torch.long)
            at = assign_anchor_targets(
                anchors,
                gt_boxes,
                sizes[i],
                positive_iou=cfg.rpn_positive_iou,
                negative_iou=cfg.rpn_negative_iou,
                batch_size=cfg.rpn_batch_size,
                fg_fraction=cfg.rpn_fg_fraction,
                border_margin=cfg.rpn_border_margin,
            )
            sampled = at.labels >= 0
            positive = at.labels == 1
            rpn_cls = rpn_cls + objectness_loss(objectness[i][sampled], at.labels[sampled])
            rpn_box = rpn_box + box_regression_loss(
                deltas[i][positive], at.box_targets[positive], cfg.rpn_sigma, sampled.sum()
            )

            proposals, _ = generate_proposals(
                anchors,
                objectness[i].detach(),
                deltas[i].detach(),
                sizes[i],
                cfg.rpn_pre_nms_top_n_train,
                cfg.rpn_post_nms_top_n_train,
                cfg.rpn_nms_iou,
                cfg.scaled_rpn_min_size,
            )
            pt = sample_proposal_targets(
                proposals,
                gt_boxes,
                gt_labels,
                batch_size=cfg.roi_batch_size,
                fg_fraction=cfg.roi_fg_fraction,
                fg_iou=cfg.roi_fg_iou,
                bg_iou_low=cfg.roi_bg_iou_low,
                bg_iou_high=cfg.roi_bg_iou_high,
                target_stds=cfg.bbox_target_stds,
            )
            rois.append(_with_batch_index(pt.rois, i))
            roi_labels.append(pt.labels)
            roi_targets.append(pt.box_targets)

        all_rois = torch.cat(rois)
        labels = torch.cat(roi_labels)
        box_targets = torch.cat(roi_targets)
        pooled = roi_pool(features, all_rois, cfg.roi_output_size, 1.0 / self.backbone.stride)
        class_logits, box_deltas = self.roi_head(pooled)
        fg = torch.nonzero(labels > 0).flatten()
        fg_deltas = box_deltas.view(-1, cfg.num_classes + 1, 4)[fg, labels[fg]]
        return {
            "rpn_objectness": rpn_cls / n,
            "rpn_box": rpn_box / n,
            "roi_class": classification_loss(class_logits, labels),
            "roi_box": box_regression_loss(
                fg_deltas, box_targets[fg], cfg.roi_sigma, labels.numel()
            ),
        }

    # ------------------------------------------------------------------ inference
    def _detect(
        self,
        features: Tensor,
        anchors: Tensor,
        objectness: Tensor,
        deltas: Tensor,
        sizes: Sequence[tuple[int, int]],
        head: nn.Module,
    ) -> list[Detections]:
        cfg = self.cfg
        proposals = [
            generate_proposals(
                anchors,
                objectness[i],
                deltas[i],
                sizes[i],
                cfg.rpn_pre_nms_top_n_test,
                cfg.rpn_post_nms_top_n_test,
                cfg.rpn_nms_iou,
                cfg.scaled_rpn_min_size,
            )[0]
            for i in range(features.shape[0])
        ]
        all_rois = torch.cat([_with_batch_index(p, i) for i, p in enumerate(proposals)])
        pooled = roi_pool(features, all_rois, cfg.roi_output_size, 1.0 / self.backbone.stride)
        class_logits, box_deltas = head(pooled)
        probs = torch.softmax(class_logits, dim=1)
        stds = self.bbox_stds.repeat(cfg.num_classes + 1)
        out: list[Detections] = []
        start = 0
        for i, props in enumerate(proposals):
            stop = start + props.shape[0]
            out.append(
                self._postprocess(props, probs[start:stop], box_deltas[start:stop] * stds, sizes[i])
            )
            start = stop
        return out

    def _postprocess(
        self, proposals: Tensor, probs: Tensor, deltas: Tensor, size: tuple[int, int]
    ) -> Detections:
        """Per-class boxes -> score threshold -> per-class NMS -> best max_detections.

        Only the (proposal, class) pairs over the score threshold are decoded (a handful of
        the 100 x K): the same per-pair arithmetic as decoding every column, in the same
        (proposal, class) order."""
        cfg = self.cfg
        k = cfg.num_classes
        scores = probs[:, 1:]  # drop the background column
        pair = torch.nonzero(scores >= cfg.score_threshold)  # [D, 2] row-major
        rows, cls = pair[:, 0], pair[:, 1] + 1
        pair_deltas = deltas.view(-1, k + 1, 4)[rows, cls]
        boxes = clip_boxes(decode_boxes(proposals[rows], pair_deltas), size[0], size[1])
        scores, labels = probs[rows, cls], cls
        keep = remove_small_boxes(boxes, 1e-2)
        boxes, scores, labels = boxes[keep], scores[keep], labels[keep]
        keep = batched_nms(boxes, scores, labels, cfg.det_nms_iou, cfg.max_detections)
        return Detections(boxes[keep], scores[keep], labels[keep])

    @torch.inference_mode()
    def detect(self, image_bgr: np.ndarray) -> Detections:
        """Detect objects in one BGR uint8 frame; boxes in that frame's pixels."""
        if self.training:
            raise RuntimeError("FasterRCNN.detect: call model.eval() first (dropout is on)")
        cfg = self.cfg
        tensor, scale = preprocess(
            image_bgr, cfg.input_size, cfg.max_input_size, cfg.pixel_mean_bgr, cfg.pixel_std_bgr
        )
        device = next(self.parameters()).device
        dets = self(tensor.to(device))
        assert isinstance(dets, list)
        return dets[0].to_original(scale, (image_bgr.shape[0], image_bgr.shape[1]))


@dataclass(frozen=True, slots=True)
class _InferenceCopies:
    """The inference copies of a backbone, an RPN head and a RoI head, and what they were
    made from: the three modules and their layers (identity), and each weight and BN
    statistic as (its owner's dict, name, tensor, version, data pointer) at that time."""

    plain: tuple[VGG16Backbone, RPNHead, RoIHead]
    layers: tuple[nn.Module, ...]
    tensors: tuple[tuple[dict[str, Any], str, Tensor, int, int], ...]
    copies: tuple[nn.Module, nn.Module, nn.Module]

    @staticmethod
    def layers_of(backbone: VGG16Backbone, rpn: RPNHead, head: RoIHead
                  ) -> tuple[nn.Module, ...]:
        return (*backbone.body.children(), *rpn.children(), *head.children())

    @staticmethod
    def of(plain: tuple[VGG16Backbone, RPNHead, RoIHead], layers: tuple[nn.Module, ...]
           ) -> _InferenceCopies:
        tensors = tuple(
            (owner, name, t, t._version, t.data_ptr())
            for layer in layers for owner in (layer._parameters, layer._buffers)
            for name, t in owner.items() if t is not None)
        backbone, rpn, head = plain
        return _InferenceCopies(plain, layers, tensors, (
            backbone.inference_copy(), rpn.inference_copy(), head.inference_copy()))

    def matches(self, plain: tuple[nn.Module, nn.Module, nn.Module],
                layers: tuple[nn.Module, ...]) -> bool:
        """Whether the copies still compute the plain modules (about 25 us)."""
        return (all(a is b for a, b in zip(plain, self.plain)) and layers == self.layers
                and all(owner.get(name) is t and t._version == version
                        and t.data_ptr() == pointer
                        for owner, name, t, version, pointer in self.tensors))


def _with_batch_index(boxes: Tensor, i: int) -> Tensor:
    return torch.cat((boxes.new_full((boxes.shape[0], 1), float(i)), boxes), dim=1)


# ---------------------------------------------------------------------- pre/post-processing
def resize_scale(height: int, width: int, input_size: int, max_size: int | None = None) -> float:
    """Scale that brings the shorter side to input_size, unless the longer then exceeds
    max_size (None: `input_size * MAX_ASPECT_RATIO`, so the result is bounded for any shape)."""
    if height < 1 or width < 1:
        raise ValueError(f"resize_scale: an image of {width}x{height} px has no pixels")
    cap = max_size if max_size is not None else input_size * MAX_ASPECT_RATIO
    scale = input_size / min(height, width)
    if round(scale * max(height, width)) > cap:
        scale = cap / max(height, width)
    return scale


def image_size_problem(height: int, width: int) -> str | None:
    """Why the detector refuses a height x width image ("WxH px: ..."), None when it takes it:
    the shorter side at least MIN_IMAGE_SIDE, the aspect ratio at most MAX_ASPECT_RATIO (beyond
    it the size rule would shrink the shorter side below input_size; see those constants)."""
    short, long = min(height, width), max(height, width)
    reasons = []
    if short >= 1 and long / short > MAX_ASPECT_RATIO:
        reasons.append(f"aspect ratio {round(long / short, 1):g}:1 is beyond the detector's "
                       f"{MAX_ASPECT_RATIO:g}:1")
    if short < MIN_IMAGE_SIDE:
        reasons.append(f"its shorter side is under {MIN_IMAGE_SIDE} px")
    return f"{width}x{height} px: {' and '.join(reasons)}" if reasons else None


def preprocess(
    image_bgr_uint8: np.ndarray,
    input_size: int,
    max_size: int | None = None,
    mean_bgr: Sequence[float] = DetectorConfig.model_fields["pixel_mean_bgr"].default,
    std_bgr: Sequence[float] = DetectorConfig.model_fields["pixel_std_bgr"].default,
) -> tuple[Tensor, float]:
    """BGR uint8 [H, W, 3] -> (normalised float [1, 3, H', W'] tensor, scale = H' / H).

    The tensor is a view of the normalised [H', W', 3] array: channels-last strides.

    The shorter side becomes input_size (aspect kept), the longer side at most max_size
    (see `resize_scale`); channels stay in BGR order, the order the camera driver and the
    reference (Caffe) model use.
    """
    img = image_bgr_uint8
    if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(
            "preprocess: expected a BGR uint8 [H, W, 3] image, got "
            f"{img.dtype} {img.shape}"
        )
    h, w = img.shape[:2]
    if h < 1 or w < 1:
        raise ValueError(f"preprocess: an image of {w}x{h} px has no pixels")
    scale = resize_scale(h, w, input_size, max_size)
    new_w, new_h = max(1, round(w * scale)), max(1, round(h * scale))
    resized = cv2.resize(img, (new_w, new_h), interpolation=cv2.INTER_LINEAR)
    mean = np.asarray(mean_bgr, dtype=np.float32)
    std = np.asarray(std_bgr, dtype=np.float32)
    norm = np.subtract(resized, mean, dtype=np.float32)  # (x - mean) / std in float32
    np.divide(norm, std, out=norm)
    # [1, 3, H', W'] over the HWC array, no copy: channels-last strides, the layout the
    # inference backbone takes (`.contiguous()` gives the NCHW layout where one needs it)
    return torch.from_numpy(norm).permute(2, 0, 1)[None], scale


def boxes_to_original(boxes: Tensor, scale: float, original_size: tuple[int, int]) -> Tensor:
    """Boxes in network-input pixels -> pixels of the original (height, width) image."""
    return clip_boxes(boxes / scale, original_size[0], original_size[1])


# ---------------------------------------------------------------------- checkpoints
def save_checkpoint(
    path: str | Path, model: FasterRCNN, cfg: DetectorConfig, extra: dict[str, Any] | None = None
) -> None:
    """Write state_dict + config (as plain JSON types) + `extra` (plain types only).

    Everything is a tensor, str, number, list or dict, so `torch.load(weights_only=True)`
    reads it back without unpickling code.
    """
    payload = {
        "format": CHECKPOINT_FORMAT,
        "config": cfg.model_dump(mode="json"),
        "state_dict": model.state_dict(),
        "extra": dict(extra or {}),
    }
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(payload, tmp)
    tmp.replace(path)  # a crash mid-write never leaves a half checkpoint under the real name


class CheckpointError(ValueError):
    """A weights file that is not a usable detector checkpoint. The message is one line: the
    file, then why (not found, a directory, empty, no torch.save archive, corrupt, another
    format, weights that do not fit)."""


class CheckpointNotFoundError(CheckpointError, FileNotFoundError):
    """No file at the checkpoint's path (a FileNotFoundError too, as it always was)."""


def load_checkpoint(
    path: str | Path, map_location: str | torch.device = "cpu"
) -> tuple[FasterRCNN, DetectorConfig, dict[str, Any]]:
    """(model in eval mode, its config, the extra dict) from a `save_checkpoint` file.

    Raises CheckpointError for anything else: whatever torch.load, the config's validation or
    load_state_dict would raise (RuntimeError, UnpicklingError, EOFError, KeyError, ...) is
    turned into one, with a one-line message naming the file."""
    path = Path(path)
    payload = read_checkpoint_payload(path, map_location)
    try:
        cfg = DetectorConfig.model_validate(payload.get("config"))
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first["loc"]) or "config"
        raise CheckpointError(f"{path}: a detector checkpoint whose own [detector] config is "
                              f"missing or not valid ({where}: {first['msg']})") from None
    state = payload.get("state_dict")
    if not isinstance(state, Mapping) or not state or not all(
            isinstance(k, str) and isinstance(v, Tensor) for k, v in state.items()):
        raise CheckpointError(f"{path}: a detector checkpoint without its weights (state_dict)")
    extra = payload.get("extra", {})
    if not isinstance(extra, dict):
        raise CheckpointError(f"{path}: a detector checkpoint whose 'extra' is not a table")
    # Shapes first, on a model without storage: a config that describes a huge network
    # allocates nothing before its weights are known to be that network's.
    with torch.device("meta"):
        expected = FasterRCNN(cfg).state_dict()
    mismatch = _state_dict_mismatch(expected, state)
    if mismatch:
        raise CheckpointError(f"{path}: its weights do not fit its own [detector] config "
                              f"({mismatch})")
    model = FasterRCNN(cfg)
    try:
        model.load_state_dict(state)
    except (RuntimeError, TypeError, ValueError) as exc:
        raise CheckpointError(f"{path}: its weights cannot be loaded ({_first_sentence(exc)})"
                              ) from None
    model.eval()
    return model, cfg, extra


def read_checkpoint_payload(path: str | Path,
                            map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """The dict a `save_checkpoint` (or a trainer's `last.pt`) file holds, its format
    checked. Raises CheckpointError (one line naming the file) for a missing, empty,
    truncated, corrupt or foreign file: whatever torch.load would raise for it."""
    path = Path(path)
    _check_checkpoint_file(path)
    try:
        with warnings.catch_warnings():  # a crafted file's pickle-protocol notes: its error
            warnings.simplefilter("ignore", UserWarning)  # (if any) is what we report
            payload = torch.load(path, map_location=map_location, weights_only=True)
    except PermissionError as exc:
        raise CheckpointError(f"{path}: cannot read it ({exc.strerror})") from None
    except pickle.UnpicklingError:
        raise CheckpointError(f"{path}: not a detector checkpoint (it holds objects other than "
                              "tensors and plain data, which weights-only loading refuses)"
                              ) from None
    except Exception as exc:  # noqa: BLE001 - whatever a damaged file makes torch.load raise
        raise CheckpointError(f"{path}: not a detector checkpoint (truncated or corrupt: "
                              f"{_first_sentence(exc)})") from None
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(
            f"{path}: not a detector checkpoint (want format {CHECKPOINT_FORMAT!r})")
    return payload


def _check_checkpoint_file(path: Path) -> None:
    """The checks torch.load makes badly or not at all: a regular, non-empty file holding
    an intact zip archive (what torch.save writes; its CRCs are checked because torch does
    not check them: a damaged file would load wrong weights without complaint). torch's
    legacy non-zip format, which save_checkpoint never wrote, is refused with the rest."""
    try:
        info = path.stat()
    except FileNotFoundError:
        raise CheckpointNotFoundError(f"{path}: detector checkpoint not found") from None
    except OSError as exc:
        raise CheckpointError(f"{path}: cannot read it ({exc.strerror or exc})") from None
    except ValueError as exc:  # a NUL byte in the path
        raise CheckpointError(f"{path}: not a usable path ({exc})") from None
    if stat.S_ISDIR(info.st_mode):
        raise CheckpointError(f"{path}: is a directory, not a detector checkpoint")
    if not stat.S_ISREG(info.st_mode):  # a FIFO or a device: torch.load could wait forever
        raise CheckpointError(f"{path}: not a regular file, not a detector checkpoint")
    if info.st_size == 0:
        raise CheckpointError(f"{path}: empty file, not a detector checkpoint")
    try:
        if not zipfile.is_zipfile(path):
            raise CheckpointError(  # (check-config's words for the same problems)
                f"{path}: not a torch.save checkpoint (no zip archive in it: truncated, "
                "corrupt or another kind of file)")
        with zipfile.ZipFile(path) as archive:
            damaged = archive.testzip()  # every member's CRC: ~1 ms per MB
    except CheckpointError:
        raise
    except PermissionError as exc:
        raise CheckpointError(f"{path}: cannot read it ({exc.strerror})") from None
    except Exception as exc:  # noqa: BLE001 - BadZipFile, EOFError, NotImplementedError, ...
        raise CheckpointError(f"{path}: not a detector checkpoint (corrupt archive: "
                              f"{_first_sentence(exc)})") from None
    if damaged is not None:
        raise CheckpointError(f"{path}: corrupt: {damaged} in it fails its CRC check")


def _state_dict_mismatch(expected: Mapping[str, Tensor], got: Mapping[str, Tensor]) -> str:
    """How `got` differs from `expected` in names and shapes, briefly ("" when it fits)."""
    missing = [k for k in expected if k not in got]
    unexpected = [k for k in got if k not in expected]
    wrong = [k for k in expected if k in got and tuple(got[k].shape) != tuple(expected[k].shape)]
    parts = []
    if missing:
        parts.append(f"{len(missing)} missing, e.g. {missing[0]}")
    if unexpected:
        parts.append(f"{len(unexpected)} unexpected, e.g. {unexpected[0]}")
    if wrong:
        k = wrong[0]
        parts.append(f"{len(wrong)} of the wrong shape, e.g. {k}: {list(got[k].shape)} where "
                     f"the network has {list(expected[k].shape)}")
    return "; ".join(parts)


_ANSI = re.compile(r"\x1b\[[0-9;]*m")
_ENFORCE = re.compile(r"^\[enforce fail at [^\]]*\][\s.]*")  # c10's "[enforce fail at f.cc:1] . "


def _first_sentence(exc: BaseException, limit: int = 100) -> str:
    """The start of an exception's message, one line (torch's run to paragraphs)."""
    text = _ENFORCE.sub("", _ANSI.sub("", str(exc)).strip())
    line = (text.splitlines() or [""])[0].strip()
    line = line.split(". ")[0].rstrip(".") or type(exc).__name__
    return line if len(line) <= limit else line[: limit - 3] + "..."


def load_model(
    path: str | Path, map_location: str | torch.device = "cpu"
) -> tuple[FasterRCNN, DetectorConfig]:
    """(model in eval mode, its config) from a `save_checkpoint` file."""
    model, cfg, _ = load_checkpoint(path, map_location)
    return model, cfg


#: `DetectorConfig.weights` value that names the model shipped inside the package
BUILTIN_WEIGHTS = "builtin"


def builtin_weights_path() -> Path:
    """The packaged model file (`alpha_n_daemon/models/detector.pt`)."""
    return Path(__file__).resolve().parent.parent / "models" / "detector.pt"


def resolve_weights(weights: str | Path | None) -> Path | None:
    """The checkpoint file a `weights` setting names: None stays None (untrained),
    "builtin" is the packaged model, anything else is a path."""
    if weights is None:
        return None
    if str(weights) == BUILTIN_WEIGHTS:
        return builtin_weights_path()
    return Path(weights)


def build_model(cfg: DetectorConfig) -> FasterRCNN:
    """The model `cfg` describes: its `weights` loaded if set (see `resolve_weights`),
    else freshly initialised.

    Shape-defining fields must agree with the checkpoint's (else CheckpointError); the rest
    (thresholds, top-N) come from `cfg`, so post-processing can be tuned without retraining.
    """
    path = resolve_weights(cfg.weights)
    if path is None:
        return FasterRCNN(cfg)
    loaded, ckpt_cfg = load_model(path)  # CheckpointError for a file that is not one
    mismatched = [
        f for f in ARCHITECTURE_FIELDS if getattr(cfg, f) != getattr(ckpt_cfg, f)
    ]
    if mismatched:
        detail = ", ".join(
            f"{f}: config {getattr(cfg, f)!r} vs checkpoint {getattr(ckpt_cfg, f)!r}"
            for f in mismatched
        )
        raise CheckpointError(f"{path}: does not fit the [detector] config ({detail})")
    model = FasterRCNN(cfg)
    model.load_state_dict(loaded.state_dict())
    model.eval()
    return model


def count_parameters(model: nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad)
