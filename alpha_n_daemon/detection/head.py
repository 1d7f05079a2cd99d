"""The Fast R-CNN detection head and its training-target sampler.

Head: pooled RoI features -> flatten -> fc6 -> ReLU -> dropout -> fc7 -> ReLU -> dropout ->
(class scores over num_classes + 1 with background at 0, per-class box deltas 4 (C + 1)).
Box deltas are learnt in units of `bbox_target_stds` (0.1, 0.1, 0.2, 0.2): targets are
divided by them in training and predictions multiplied back at inference, which evens out
the four coordinates' loss scales.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from alpha_n_daemon.detection.boxes import box_iou, encode_boxes


class RoIHead(nn.Module):
    """[R, C, S, S] pooled features -> (class logits [R, K + 1], box deltas [R, 4 (K + 1)])."""

    def __init__(
        self,
        in_channels: int,
        roi_size: int,
        fc_width: int,
        num_classes: int,
        dropout: float = 0.5,
    ):
        super().__init__()
        self.num_classes = num_classes
        self.in_channels = in_channels
        self.roi_size = roi_size
        #: fc6's weight columns in (y, x, channel) order, for pooled features in
        #: channels-last memory (`inference_copy`); (channel, y, x) otherwise
        self.channels_last_input = False
        self.fc6 = nn.Linear(in_channels * roi_size * roi_size, fc_width)
        self.fc7 = nn.Linear(fc_width, fc_width)
        self.relu = nn.ReLU(inplace=True)
        self.drop = nn.Dropout(dropout)
        self.cls_score = nn.Linear(fc_width, num_classes + 1)
        self.bbox_pred = nn.Linear(fc_width, 4 * (num_classes + 1))
        for fc in (self.fc6, self.fc7):
            nn.init.kaiming_uniform_(fc.weight, nonlinearity="relu")
            nn.init.zeros_(fc.bias)
        # The reference design's output inits: small scores, even smaller deltas, so the
        # first steps start from "every class equally likely, boxes = proposals".
        nn.init.normal_(self.cls_score.weight, std=0.01)
        nn.init.zeros_(self.cls_score.bias)
        nn.init.normal_(self.bbox_pred.weight, std=0.001)
        nn.init.zeros_(self.bbox_pred.bias)

    def forward(self, pooled: Tensor) -> tuple[Tensor, Tensor]:
        """[R, C, S, S] pooled features (any memory layout) -> (logits, deltas)."""
        if self.channels_last_input:  # a view, no copy, for channels-last `pooled`
            x = pooled.permute(0, 2, 3, 1).flatten(start_dim=1)
        else:
            x = pooled.flatten(start_dim=1)
        x = self.drop(self.relu(self.fc6(x)))
        x = self.drop(self.relu(self.fc7(x)))
        return self.cls_score(x), self.bbox_pred(x)

    def inference_copy(self) -> RoIHead:
        """A copy for pooled features in channels-last memory (`roi_pool_table`'s output): fc6
        reads them in their memory order, (y, x, channel), its weight's columns permuted to
        match, so no transpose of the [R, C, S, S] features comes first. The same function
        (fc6 sums the same products in another order: float rounding). No dropout, no
        gradients; rebuild it after the weights change (FasterRCNN does)."""
        out = copy.deepcopy(self).eval().requires_grad_(False)
        c, s = self.in_channels, self.roi_size
        weight = self.fc6.weight.detach()
        out.fc6.weight = nn.Parameter(
            weight.view(-1, c, s, s).permute(0, 2, 3, 1).reshape(weight.shape[0], -1)
            .contiguous(), requires_grad=False)
        out.channels_last_input = True
        return out


@dataclass(frozen=True, slots=True)
class ProposalTargets:
    """The sampled RoIs of one image and what the head should predict for them."""

    #: [R, 4] sampled RoIs (proposals plus the gt boxes themselves), image pixels
    rois: Tensor
    #: [R] class labels: 1..K for foreground, 0 for background
    labels: Tensor
    #: [R, 4] normalised deltas from each RoI to its matched gt (meaningful for fg only)
    box_targets: Tensor


def sample_proposal_targets(
    proposals: Tensor,
    gt_boxes: Tensor,
    gt_labels: Tensor,
    *,
    batch_size: int,
    fg_fraction: float,
    fg_iou: float,
    bg_iou_low: float,
    bg_iou_high: float,
    target_stds: Sequence[float],
) -> ProposalTargets:
    """Pick the head's training RoIs for one image, as the reference design does.

    The gt boxes join the proposals (so the head always sees perfect positives). RoIs with
    IoU >= fg_iou to some gt are foreground (up to fg_fraction x batch_size, at random);
    those with IoU in [bg_iou_low, bg_iou_high) are background and fill the batch. With
    bg_iou_low > 0 (py-faster-rcnn's 0.1) RoIs touching no object are never sampled, so an
    image without objects gives the head nothing to learn from; 0 keeps them.
    """
    device = proposals.device
    if gt_boxes.numel():
        rois = torch.cat((proposals, gt_boxes.to(proposals.dtype)), dim=0)
        iou = box_iou(rois, gt_boxes)
        max_iou, matched = iou.max(dim=1)
    else:
        rois = proposals
        max_iou = torch.zeros(rois.shape[0], dtype=rois.dtype, device=device)
        matched = torch.zeros(rois.shape[0], dtype=torch.long, device=device)

    fg = torch.nonzero(max_iou >= fg_iou).flatten()
    bg = torch.nonzero((max_iou < bg_iou_high) & (max_iou >= bg_iou_low)).flatten()
    num_fg = min(int(round(fg_fraction * batch_size)), fg.numel())
    fg = fg[torch.randperm(fg.numel(), device=device)[:num_fg]]
    num_bg = min(batch_size - num_fg, bg.numel())
    bg = bg[torch.randperm(bg.numel(), device=device)[:num_bg]]

    keep = torch.cat((fg, bg))
    labels = torch.zeros(keep.numel(), dtype=torch.long, device=device)
    box_targets = torch.zeros((keep.numel(), 4), dtype=rois.dtype, device=device)
    if num_fg:
        labels[:num_fg] = gt_labels[matched[fg]]
        stds = torch.tensor(target_stds, dtype=rois.dtype, device=device)
        box_targets[:num_fg] = encode_boxes(rois[fg], gt_boxes[matched[fg]].to(rois.dtype)) / stds
    return ProposalTargets(rois[keep], labels, box_targets)
