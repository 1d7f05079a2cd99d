"""Region Proposal Network: the head, the proposal layer, and anchor target assignment.

Objectness is one sigmoid logit per anchor (k outputs), not the Caffe model's 2k softmax:
a two-way softmax over (background, object) is exactly a sigmoid of the logit difference, so
the k-output form learns the same function with half the parameters and no reshape dance.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from alpha_n_daemon.detection.boxes import (
    box_iou,
    clip_boxes,
    decode_boxes,
    encode_boxes,
    nms,
    remove_small_boxes,
)


class RPNHead(nn.Module):
    """3x3 conv + ReLU, then 1x1 convs to k objectness logits and 4k box deltas per cell."""

    def __init__(self, in_channels: int, mid_channels: int, num_anchors: int):
        super().__init__()
        self.conv = nn.Conv2d(in_channels, mid_channels, 3, padding=1)
        self.relu = nn.ReLU(inplace=True)
        self.cls_logits = nn.Conv2d(mid_channels, num_anchors, 1)
        self.bbox_pred = nn.Conv2d(mid_channels, 4 * num_anchors, 1)
        for layer in (self.conv, self.cls_logits, self.bbox_pred):
            nn.init.normal_(layer.weight, std=0.01)  # the reference design's init
            assert layer.bias is not None  # each conv is made with a bias
            nn.init.zeros_(layer.bias)

    def forward(self, features: Tensor) -> tuple[Tensor, Tensor]:
        """[N, C, H, W] -> objectness [N, H W k], deltas [N, H W k, 4] in anchor order."""
        t = self.relu(self.conv(features))
        logits = self.cls_logits(t)  # [N, k, H, W]
        deltas = self.bbox_pred(t)  # [N, 4k, H, W]
        n, k, h, w = logits.shape
        logits = logits.permute(0, 2, 3, 1).reshape(n, h * w * k)
        deltas = deltas.view(n, k, 4, h, w).permute(0, 3, 4, 1, 2).reshape(n, h * w * k, 4)
        return logits, deltas

    def inference_copy(self) -> RPNHead:
        """A copy with channels-last weights, for channels-last features (the inference
        backbone's): the same function, without reordering the 3x3 conv's weights on every
        call. No gradients; rebuild it after the weights change (FasterRCNN does)."""
        out = copy.deepcopy(self).eval().requires_grad_(False)
        for layer in (out.conv, out.cls_logits, out.bbox_pred):
            layer.weight = nn.Parameter(
                layer.weight.detach().contiguous(memory_format=torch.channels_last),
                requires_grad=False)
        return out


def generate_proposals(
    anchors: Tensor,
    objectness: Tensor,
    deltas: Tensor,
    image_size: tuple[int, int],
    pre_nms_top_n: int,
    post_nms_top_n: int,
    nms_iou: float,
    min_size: float,
) -> tuple[Tensor, Tensor]:
    """The proposal layer for one image: (boxes [P, 4], objectness logits [P]).

    decode -> clip to the image -> drop boxes smaller than min_size -> keep the
    pre_nms_top_n best -> NMS at nms_iou -> keep the post_nms_top_n best.
    Runs without gradients: proposals are inputs to the second stage, not outputs trained
    through it (the reference design's approximate joint training).
    """
    with torch.no_grad():
        height, width = image_size
        boxes = clip_boxes(decode_boxes(anchors, deltas), height, width)
        keep = remove_small_boxes(boxes, min_size)
        boxes, scores = boxes[keep], objectness[keep]
        if scores.numel() > pre_nms_top_n:
            top = torch.topk(scores, pre_nms_top_n, sorted=True).indices
            boxes, scores = boxes[top], scores[top]
        keep = nms(boxes, scores, nms_iou, max_output=post_nms_top_n)
        return boxes[keep], scores[keep]


@dataclass(frozen=True, slots=True)
class AnchorTargets:
    """Training targets of the RPN for one image."""

    #: [A] 1 = object, 0 = background, -1 = ignored (not sampled, or crossing the border)
    labels: Tensor
    #: [A, 4] deltas from each anchor to its best-matching ground-truth box (0 where no gt)
    box_targets: Tensor


def assign_anchor_targets(
    anchors: Tensor,
    gt_boxes: Tensor,
    image_size: tuple[int, int],
    *,
    positive_iou: float,
    negative_iou: float,
    batch_size: int,
    fg_fraction: float,
    border_margin: float,
) -> AnchorTargets:
    """Label anchors as in the reference design and sample a minibatch of them.

    Anchors crossing the image border by more than `border_margin` are ignored. Of the rest:
    IoU < negative_iou with every gt -> background; each gt's best anchor(s) -> object (so
    every gt gets at least one, even a small one no anchor covers at 0.7); IoU >=
    positive_iou -> object. Then at most fg_fraction x batch_size objects are kept at
    random and the batch is filled with random backgrounds; the others become -1.
    A gt box that no anchor touches at all (best IoU 0) gets no positive: the reference code
    would mark every zero-overlap anchor positive in that case.
    """
    device = anchors.device
    num_anchors = anchors.shape[0]
    height, width = image_size
    labels = torch.full((num_anchors,), -1, dtype=torch.long, device=device)
    box_targets = torch.zeros((num_anchors, 4), dtype=anchors.dtype, device=device)

    m = border_margin
    inside = (
        (anchors[:, 0] >= -m)
        & (anchors[:, 1] >= -m)
        & (anchors[:, 2] <= width + m)
        & (anchors[:, 3] <= height + m)
    )
    inside_idx = torch.nonzero(inside).flatten()
    if inside_idx.numel() == 0:
        return AnchorTargets(labels, box_targets)
    inside_anchors = anchors[inside_idx]

    if gt_boxes.numel() == 0:
        labels[inside_idx] = 0
    else:
        iou = box_iou(inside_anchors, gt_boxes)  # [Ai, G]
        best_iou, best_gt = iou.max(dim=1)
        sub = torch.full((inside_idx.numel(),), -1, dtype=torch.long, device=device)
        sub[best_iou < negative_iou] = 0
        gt_best = iou.max(dim=0).values  # [G]
        is_gt_best = ((iou == gt_best[None, :]) & (gt_best[None, :] > 0)).any(dim=1)
        sub[is_gt_best] = 1
        sub[best_iou >= positive_iou] = 1
        labels[inside_idx] = sub
        box_targets[inside_idx] = encode_boxes(inside_anchors, gt_boxes[best_gt])

    _subsample(labels, batch_size, fg_fraction)
    return AnchorTargets(labels, box_targets)


def _subsample(labels: Tensor, batch_size: int, fg_fraction: float) -> None:
    """In place: keep <= fg_fraction x batch_size random positives, fill with negatives."""
    fg = torch.nonzero(labels == 1).flatten()
    max_fg = int(fg_fraction * batch_size)
    if fg.numel() > max_fg:
        drop = fg[torch.randperm(fg.numel(), device=labels.device)[max_fg:]]
        labels[drop] = -1
    num_fg = int((labels == 1).sum())
    bg = torch.nonzero(labels == 0).flatten()
    max_bg = batch_size - num_fg
    if bg.numel() > max_bg:
        drop = bg[torch.randperm(bg.numel(), device=labels.device)[max_bg:]]
        labels[drop] = -1
