"""Box arithmetic on (x1, y1, x2, y2) float tensors: IoU, delta coding, clipping, NMS.

Coordinates are continuous: a box spans [x1, x2) x [y1, y2), width = x2 - x1 (no "+1 pixel"
convention of the Caffe code), so a box covering a W x H image is (0, 0, W, H).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

#: dw, dh are clamped to this before exp() so a wild regression cannot overflow
#: (the reference design's log(1000 / 16): a box may grow at most 62.5x)
BBOX_XFORM_CLIP = math.log(1000.0 / 16.0)


def box_area(boxes: Tensor) -> Tensor:
    """[N] areas of [N, 4] boxes (0 for degenerate boxes)."""
    w = (boxes[:, 2] - boxes[:, 0]).clamp(min=0)
    h = (boxes[:, 3] - boxes[:, 1]).clamp(min=0)
    return w * h


def box_iou(a: Tensor, b: Tensor) -> Tensor:
    """[N, M] intersection over union of every box in `a` [N, 4] with every box in `b` [M, 4].

    Pairs whose union is empty (two degenerate boxes) get IoU 0.
    """
    area_a = box_area(a)
    area_b = box_area(b)
    lt = torch.maximum(a[:, None, :2], b[None, :, :2])
    rb = torch.minimum(a[:, None, 2:], b[None, :, 2:])
    wh = (rb - lt).clamp(min=0)
    inter = wh[..., 0] * wh[..., 1]
    union = area_a[:, None] + area_b[None, :] - inter
    return torch.where(union > 0, inter / union.clamp(min=1e-12), torch.zeros_like(inter))


def _centres(boxes: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    w = boxes[:, 2] - boxes[:, 0]
    h = boxes[:, 3] - boxes[:, 1]
    return boxes[:, 0] + 0.5 * w, boxes[:, 1] + 0.5 * h, w, h


def encode_boxes(reference: Tensor, target: Tensor) -> Tensor:
    """[N, 4] deltas (dx, dy, dw, dh) that move each `reference` box onto its `target` box.

    dx = (x_t - x_r) / w_r, dy likewise, dw = log(w_t / w_r), dh likewise (Fast R-CNN).
    Reference boxes must have positive width and height.
    """
    if reference.shape != target.shape:
        raise ValueError(
            f"encode_boxes: shapes differ {tuple(reference.shape)} vs {tuple(target.shape)}"
        )
    rx, ry, rw, rh = _centres(reference)
    tx, ty, tw, th = _centres(target)
    return torch.stack(
        ((tx - rx) / rw, (ty - ry) / rh, torch.log(tw / rw), torch.log(th / rh)), dim=1
    )


def decode_boxes(reference: Tensor, deltas: Tensor) -> Tensor:
    """Inverse of `encode_boxes`: apply [N, 4] (or [N, 4 C]) deltas to [N, 4] reference boxes.

    With 4 C columns each group of four is decoded independently (per-class regression),
    giving [N, 4 C] boxes.
    """
    if deltas.shape[0] != reference.shape[0] or deltas.shape[1] % 4:
        raise ValueError(
            f"decode_boxes: deltas {tuple(deltas.shape)} do not fit references "
            f"{tuple(reference.shape)}"
        )
    rx, ry, rw, rh = (t[:, None] for t in _centres(reference))
    dx, dy = deltas[:, 0::4], deltas[:, 1::4]
    dw = deltas[:, 2::4].clamp(max=BBOX_XFORM_CLIP)
    dh = deltas[:, 3::4].clamp(max=BBOX_XFORM_CLIP)
    cx = dx * rw + rx
    cy = dy * rh + ry
    w = torch.exp(dw) * rw
    h = torch.exp(dh) * rh
    out = torch.stack((cx - 0.5 * w, cy - 0.5 * h, cx + 0.5 * w, cy + 0.5 * h), dim=2)
    return out.reshape(deltas.shape)


def clip_boxes(boxes: Tensor, height: float, width: float) -> Tensor:
    """Clamp [N, 4 C] boxes into the image [0, width] x [0, height]."""
    x = boxes[:, 0::2].clamp(0, width)
    y = boxes[:, 1::2].clamp(0, height)
    return torch.stack((x, y), dim=2).reshape(boxes.shape)


def remove_small_boxes(boxes: Tensor, min_size: float) -> Tensor:
    """Indices of boxes whose width and height are both >= min_size."""
    w = boxes[:, 2] - boxes[:, 0]
    h = boxes[:, 3] - boxes[:, 1]
    return torch.nonzero((w >= min_size) & (h >= min_size)).flatten()


# Boxes per block in `nms`: a block's IoU matrix is this squared (256k bools at 512).
_NMS_BLOCK = 512


def nms(
    boxes: Tensor, scores: Tensor, iou_threshold: float, max_output: int | None = None
) -> Tensor:
    """Greedy non-maximum suppression; returns kept indices, highest score first.

    The result is exactly the plain greedy loop's (walk boxes by descending score, keep a box
    unless a kept box overlaps it with IoU > iou_threshold), computed block by block so the
    Python loop runs per block of 512 boxes rather than per box:

    1. boxes of the block that a box kept in earlier blocks overlaps are dropped (one
       [kept, block] IoU matrix);
    2. inside the block, keep[j] = alive[j] and no kept i < j with IoU(i, j) > threshold.
       keep[j] depends only on earlier entries, so iterating that rule from "all alive"
       fixes one more leading entry per pass and stops at the greedy answer; it takes as
       many passes as the longest chain of suppressions (a handful in practice).

    `max_output` stops once that many boxes are kept (the greedy prefix is unaffected).
    """
    if boxes.shape[0] != scores.shape[0]:
        raise ValueError(f"nms: {boxes.shape[0]} boxes but {scores.shape[0]} scores")
    limit = boxes.shape[0] if max_output is None else max_output
    order = torch.argsort(scores, descending=True, stable=True)
    sorted_boxes = boxes[order]
    kept_idx: list[Tensor] = []
    kept_boxes = boxes.new_zeros((0, 4))
    num_kept = 0
    for start in range(0, boxes.shape[0], _NMS_BLOCK):
        if num_kept >= limit:
            break
        block = sorted_boxes[start : start + _NMS_BLOCK]
        alive = torch.ones(block.shape[0], dtype=torch.bool, device=boxes.device)
        if num_kept:
            alive &= ~(box_iou(kept_boxes, block) > iou_threshold).any(dim=0)
        overlaps = torch.triu(box_iou(block, block) > iou_threshold, diagonal=1)
        keep = alive
        while True:
            suppressed = (overlaps & keep[:, None]).any(dim=0)
            new_keep = alive & ~suppressed
            if torch.equal(new_keep, keep):
                break
            keep = new_keep
        idx = torch.nonzero(keep).flatten()
        kept_idx.append(order[start + idx])
        kept_boxes = torch.cat((kept_boxes, block[idx]))
        num_kept += idx.numel()
    if not kept_idx:
        return torch.empty(0, dtype=torch.long, device=boxes.device)
    return torch.cat(kept_idx)[:limit]


def batched_nms(
    boxes: Tensor,
    scores: Tensor,
    labels: Tensor,
    iou_threshold: float,
    max_output: int | None = None,
) -> Tensor:
    """NMS within each label only; returns kept indices, highest score first.

    The offset trick: shift each label's boxes by label x (largest coordinate + 1), so boxes
    of different labels never overlap and one NMS pass does the per-class work.
    """
    if boxes.numel() == 0:
        return torch.empty(0, dtype=torch.long, device=boxes.device)
    offset = boxes.max() - boxes.min() + 1
    shifted = boxes - boxes.min() + labels.to(boxes.dtype)[:, None] * offset
    return nms(shifted, scores, iou_threshold, max_output)
