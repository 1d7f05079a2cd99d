"""RoI max pooling, the Fast R-CNN way, differentiable with respect to the features.

For a RoI (x1, y1, x2, y2) in image pixels and a feature map at `spatial_scale` (1/16):
the corners are rounded to feature cells (round half away from zero, like C's `round`), the
RoI spans cells [x1', x2'] inclusive (at least one cell), and bin (i, j) of an S x S output
covers rows y1' + [floor(i h / S), ceil((i + 1) h / S)), columns likewise, clipped to the
map. Each bin takes the max of its cells; a bin left empty by the clipping gives 0.

Those bin bounds are exactly PyTorch's adaptive max pooling over the RoI's crop, so each RoI
is one crop + one `adaptive_max_pool2d`, and RoIs with the same crop size share the call.
Cells of a crop that fall outside the map are -inf, so they never win a max, and an all-inf
bin (empty) becomes 0. Gradients flow through the gather and the max to the winning cells.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

# Gathered crops are [G, C, h, w]; groups are split so one chunk holds at most this many
# floats (about 32 MB), which bounds memory when many large RoIs share a size.
_MAX_CHUNK_ELEMENTS = 8_000_000


def _round_half_away(x: Tensor) -> Tensor:
    return torch.where(x >= 0, torch.floor(x + 0.5), torch.ceil(x - 0.5))


def roi_pool(
    features: Tensor, rois: Tensor, output_size: int, spatial_scale: float = 1.0 / 16
) -> Tensor:
    """[N, C, H, W] features, [R, 5] rois (batch index, x1, y1, x2, y2) -> [R, C, S, S]."""
    if features.dim() != 4:
        raise ValueError(f"roi_pool: features must be [N, C, H, W], got {tuple(features.shape)}")
    if rois.dim() != 2 or rois.shape[1] != 5:
        raise ValueError(f"roi_pool: rois must be [R, 5], got {tuple(rois.shape)}")
    if output_size < 1:
        raise ValueError(f"roi_pool: output_size must be >= 1, got {output_size}")
    n, c, height, width = features.shape
    r = rois.shape[0]
    if r == 0:
        return features.new_zeros((0, c, output_size, output_size))

    with torch.no_grad():
        batch = rois[:, 0].long()
        if bool((batch < 0).any() or (batch >= n).any()):
            raise ValueError(f"roi_pool: batch index outside 0..{n - 1}")
        corners = _round_half_away(rois[:, 1:] * spatial_scale).long()
        x1, y1, x2, y2 = corners.unbind(dim=1)
        roi_w = (x2 - x1 + 1).clamp(min=1)
        roi_h = (y2 - y1 + 1).clamp(min=1)
        sizes = torch.stack((roi_h, roi_w), dim=1)
        unique_sizes, group_of = torch.unique(sizes, dim=0, return_inverse=True)

    pieces: list[Tensor] = []
    order: list[Tensor] = []
    neg_inf = torch.tensor(float("-inf"), dtype=features.dtype, device=features.device)
    for g, (h, w) in enumerate(unique_sizes.tolist()):
        members = torch.nonzero(group_of == g).flatten()
        chunk = max(1, _MAX_CHUNK_ELEMENTS // (c * h * w))
        for start in range(0, members.numel(), chunk):
            idx = members[start : start + chunk]
            rows = y1[idx, None] + torch.arange(h, device=features.device)  # [G, h]
            cols = x1[idx, None] + torch.arange(w, device=features.device)  # [G, w]
            valid = ((rows >= 0) & (rows < height))[:, :, None] & (
                (cols >= 0) & (cols < width)
            )[:, None, :]  # [G, h, w]
            crop = features[
                batch[idx, None, None],
                :,
                rows.clamp(0, height - 1)[:, :, None],
                cols.clamp(0, width - 1)[:, None, :],
            ]  # advanced indices around a slice: [G, h, w, C]
            crop = crop.permute(0, 3, 1, 2)
            crop = torch.where(valid[:, None, :, :], crop, neg_inf)
            pooled = F.adaptive_max_pool2d(crop, output_size)
            pooled = torch.where(torch.isneginf(pooled), torch.zeros_like(pooled), pooled)
            pieces.append(pooled)
            order.append(idx)
    out = torch.cat(pieces)
    inverse = torch.empty_like(batch)
    inverse[torch.cat(order)] = torch.arange(r, device=batch.device)
    return out[inverse]
