"""Anchor boxes: k = len(ratios) x len(scales) reference boxes at every feature-map cell.

Order matters and is shared with the RPN head's output layout: anchors are enumerated
(row y, column x, anchor a) with a = ratio_index * len(scales) + scale_index, which is how the
RPN's [N, k, H, W] outputs read after a permute to [N, H, W, k].
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import Tensor


def base_anchors(
    scales: Sequence[float], ratios: Sequence[float], stride: int = 16
) -> Tensor:
    """[k, 4] anchors centred on the first feature cell's centre (stride / 2, stride / 2).

    A ratio r is height / width; an anchor of scale s has area s^2: w = s / sqrt(r),
    h = s sqrt(r). No rounding to whole pixels, so the areas are exact.
    """
    if not scales or not ratios:
        raise ValueError("base_anchors: need at least one scale and one ratio")
    c = stride / 2.0
    rows = []
    for r in ratios:
        for s in scales:
            w = s / math.sqrt(r)
            h = s * math.sqrt(r)
            rows.append((c - w / 2, c - h / 2, c + w / 2, c + h / 2))
    return torch.tensor(rows, dtype=torch.float32)


def grid_anchors(
    base: Tensor,
    feature_height: int,
    feature_width: int,
    stride: int = 16,
    device: torch.device | None = None,
) -> Tensor:
    """[H' W' k, 4] anchors: `base` shifted to every cell of an H' x W' map at `stride`."""
    device = base.device if device is None else device
    ys = torch.arange(feature_height, dtype=torch.float32, device=device) * stride
    xs = torch.arange(feature_width, dtype=torch.float32, device=device) * stride
    sy, sx = torch.meshgrid(ys, xs, indexing="ij")
    shifts = torch.stack((sx, sy, sx, sy), dim=-1).reshape(-1, 1, 4)
    return (shifts + base.to(device)[None, :, :]).reshape(-1, 4)


class AnchorGenerator:
    """Caches the grid anchors per feature-map size (a camera stream has one size)."""

    def __init__(self, scales: Sequence[float], ratios: Sequence[float], stride: int = 16):
        self.stride = stride
        self.base = base_anchors(scales, ratios, stride)
        self._cache: dict[tuple[int, int, str], Tensor] = {}

    @property
    def num_anchors(self) -> int:
        """Anchors per location (k)."""
        return self.base.shape[0]

    def __call__(self, feature_height: int, feature_width: int, device: torch.device) -> Tensor:
        key = (feature_height, feature_width, str(device))
        anchors = self._cache.get(key)
        if anchors is None:
            anchors = grid_anchors(self.base, feature_height, feature_width, self.stride, device)
            if len(self._cache) > 16:  # odd sizes during training would grow it without bound
                self._cache.clear()
            self._cache[key] = anchors
        return anchors
