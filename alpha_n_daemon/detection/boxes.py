"""Box arithmetic on (x1, y1, x2, y2) float tensors: IoU, delta coding, clipping, NMS.

Coordinates are continuous: a box spans [x1, x2) x [y1, y2), width = x2 - x1 (no "+1 pixel"
convention of the Caffe code), so a box covering a W x H image is (0, 0, W, H).
"""

from __future__ import annotations

import math

import numpy as np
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


#: Boxes whose suppression rows `nms` computes in one vector operation: the next this many
#: boxes not yet suppressed (one box's row alone is op overhead; too many, and rows of boxes
#: that an earlier one of them suppresses are wasted).
_NMS_CHUNK = 16


def nms(
    boxes: Tensor, scores: Tensor, iou_threshold: float, max_output: int | None = None
) -> Tensor:
    """Greedy non-maximum suppression; returns kept indices, highest score first.

    Exactly the plain greedy loop (walk boxes by descending score, ties in input order; keep
    a box unless a kept box overlaps it with IoU > iou_threshold), computed lazily on a CPU
    copy with numpy: the next `_NMS_CHUNK` boxes not yet suppressed get their IoU with every
    box after them in one [chunk, N] operation; walking them in order, a box still not
    suppressed is kept and its row marks what it suppresses. A suppressed box costs nothing
    more, so the work is O(kept x N) rather than an N x N matrix, and `max_output` ends the
    walk as soon as that many are kept (the RPN keeps 100 of 1000 at test time, having
    walked about 730). The IoU is `box_iou`'s arithmetic operation for operation in the
    boxes' own dtype, and the threshold is compared in that dtype as torch compares it, so
    the keep set is the one a loop over `box_iou` gives, bit for bit.
    """
    if boxes.shape[0] != scores.shape[0]:
        raise ValueError(f"nms: {boxes.shape[0]} boxes but {scores.shape[0]} scores")
    n = boxes.shape[0]
    limit = n if max_output is None else max(0, max_output)
    if n == 0 or limit == 0:
        return torch.empty(0, dtype=torch.long, device=boxes.device)
    order = torch.argsort(scores.detach(), descending=True, stable=True)
    sorted_boxes = boxes.detach()[order].cpu().numpy()
    lo = np.ascontiguousarray(sorted_boxes[:, :2].T)  # [2, N]: x1, y1
    hi = np.ascontiguousarray(sorted_boxes[:, 2:].T)  # [2, N]: x2, y2
    kind = sorted_boxes.dtype.type
    zero, tiny = kind(0), kind(1e-12)  # (as box_iou's clamp(min=1e-12) in this dtype)
    threshold = kind(iou_threshold)  # torch compares a float32 tensor in float32
    sides = np.maximum(hi - lo, zero)
    area = sides[0] * sides[1]  # = box_area
    suppressed = np.zeros(n, dtype=bool)
    kept: list[int] = []
    i = 0
    while i < n and len(kept) < limit:
        window = np.flatnonzero(~suppressed[i : i + 4 * _NMS_CHUNK])
        if window.size == 0:
            i += 4 * _NMS_CHUNK
            continue
        chunk = window[:_NMS_CHUNK] + i  # every box from i to chunk[-1] not yet suppressed
        after = slice(int(chunk[0]) + 1, n)
        # box_iou(chunk, boxes after the first of it): [chunk, M]
        wh = np.minimum(hi[:, chunk, None], hi[:, None, after])
        wh -= np.maximum(lo[:, chunk, None], lo[:, None, after])
        np.maximum(wh, zero, out=wh)
        inter = wh[0] * wh[1]
        union = area[chunk, None] + area[None, after] - inter
        iou = np.where(union > zero, inter / np.maximum(union, tiny), zero)
        overlaps = iou > threshold
        for row, j in enumerate(chunk.tolist()):
            if suppressed[j]:  # by a box kept earlier in this chunk
                continue
            kept.append(j)
            if len(kept) >= limit:
                break
            suppressed[after] |= overlaps[row]  # (boxes before j: passed already, harmless)
        i = int(chunk[-1]) + 1
    return order[torch.from_numpy(np.asarray(kept, dtype=np.int64)).to(order.device)]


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
