"""Losses of the detector: smooth-L1 (paper eq. 7-8, with Faster R-CNN's sigma) and the
classification terms of the RPN (objectness) and of the detection head (classes).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor


def smooth_l1(x: Tensor, sigma: float = 1.0) -> Tensor:
    """Elementwise 0.5 (sigma x)^2 if |x| < 1 / sigma^2 else |x| - 0.5 / sigma^2.

    sigma = 1 is eq. 8 exactly; a larger sigma (3 in the RPN) narrows the quadratic zone so
    the loss acts like L1 sooner. Both branches meet with equal value and slope.
    """
    if sigma <= 0:
        raise ValueError(f"smooth_l1: sigma must be > 0, got {sigma}")
    s2 = sigma * sigma
    ax = x.abs()
    return torch.where(ax < 1.0 / s2, 0.5 * s2 * x * x, ax - 0.5 / s2)


def box_regression_loss(
    pred: Tensor, target: Tensor, sigma: float, normaliser: float | int | Tensor
) -> Tensor:
    """Eq. 7 summed over (x, y, w, h) and over boxes, divided by `normaliser`.

    `pred` and `target` are [P, 4] for the P boxes that carry a regression target (the
    positives); the normaliser is the number of sampled examples (positives + negatives), as
    in the reference design, so the term does not grow with the share of positives.
    """
    if pred.shape != target.shape:
        raise ValueError(f"box loss: pred {tuple(pred.shape)} vs target {tuple(target.shape)}")
    n = torch.as_tensor(normaliser, dtype=pred.dtype, device=pred.device).clamp(min=1)
    return smooth_l1(pred - target, sigma).sum() / n


def objectness_loss(logits: Tensor, labels: Tensor) -> Tensor:
    """Binary cross-entropy of [A] objectness logits against 0/1 `labels` (mean)."""
    if logits.numel() == 0:
        return logits.sum() * 0.0
    return F.binary_cross_entropy_with_logits(logits, labels.to(logits.dtype))


def classification_loss(logits: Tensor, labels: Tensor) -> Tensor:
    """Softmax cross-entropy of [R, C + 1] class logits against labels in 0..C (mean)."""
    if logits.shape[0] == 0:
        return logits.sum() * 0.0
    return F.cross_entropy(logits, labels)
