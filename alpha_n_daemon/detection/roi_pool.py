"""RoI max pooling, the Fast R-CNN way, differentiable with respect to the features.

For a RoI (x1, y1, x2, y2) in image pixels and a feature map at `spatial_scale` (1/16):
the corners are rounded to feature cells (round half away from zero, like C's `round`), the
RoI spans cells [x1', x2'] inclusive (at least one cell), and bin (i, j) of an S x S output
covers rows y1' + [floor(i h / S), ceil((i + 1) h / S)), columns likewise, clipped to the
map. Each bin takes the max of its cells; a bin left empty by the clipping gives 0.

Two implementations of that one definition, with equal values (a max is exact):

- `roi_pool_crops`, the path gradients take: those bin bounds are exactly PyTorch's
  adaptive max pooling over the RoI's crop, so each RoI is one crop + one
  `adaptive_max_pool2d`, and RoIs with the same crop size share the call. Cells of a crop
  that fall outside the map are -inf, so they never win a max, and an all-inf bin (empty)
  becomes 0. Gradients flow through the gather and the max to the winning cells (one cell
  per bin, as in the reference design).
- `roi_pool_table`, for inference (no gradient wanted): one call for all RoIs, whatever
  their sizes. A 2-D sparse table of the feature map (the max over every 2^a x 2^b block of
  cells, for the block sizes the bins need) answers each bin's max with four table lookups:
  a bin of L rows is covered by two overlapping runs of 2^floor(log2 L) rows, its columns
  likewise, and a max does not mind counting a cell twice. The lookups are one
  `index_select` of channel vectors from the channels-last table. The crop path loops over
  the distinct crop sizes (about 60 calls for the RPN's 100 proposals on a 14 x 19 map);
  this is a handful of tensor operations.

`roi_pool` takes the table when no gradient is wanted (inference mode, no_grad, or features
that do not require grad), else the crops.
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
    """[N, C, H, W] features, [R, 5] rois (batch index, x1, y1, x2, y2) -> [R, C, S, S].

    The sparse-table path when no gradient is wanted, else the crop path (see the module
    doc; the two give equal values)."""
    if torch.is_grad_enabled() and (features.requires_grad or rois.requires_grad):
        return roi_pool_crops(features, rois, output_size, spatial_scale)
    return roi_pool_table(features, rois, output_size, spatial_scale)


def _check_inputs(features: Tensor, rois: Tensor, output_size: int) -> None:
    if features.dim() != 4:
        raise ValueError(f"roi_pool: features must be [N, C, H, W], got {tuple(features.shape)}")
    if rois.dim() != 2 or rois.shape[1] != 5:
        raise ValueError(f"roi_pool: rois must be [R, 5], got {tuple(rois.shape)}")
    if output_size < 1:
        raise ValueError(f"roi_pool: output_size must be >= 1, got {output_size}")


def _roi_cells(rois: Tensor, num_images: int, spatial_scale: float
               ) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
    """(batch index, first column x1', first row y1', width, height) in cells, int64 [R]."""
    with torch.no_grad():
        batch = rois[:, 0].long()
        if bool((batch < 0).any() or (batch >= num_images).any()):
            raise ValueError(f"roi_pool: batch index outside 0..{num_images - 1}")
        corners = _round_half_away(rois[:, 1:] * spatial_scale).long()
        x1, y1, x2, y2 = corners.unbind(dim=1)
        roi_w = (x2 - x1 + 1).clamp(min=1)
        roi_h = (y2 - y1 + 1).clamp(min=1)
    return batch, x1, y1, roi_w, roi_h


def roi_pool_crops(
    features: Tensor, rois: Tensor, output_size: int, spatial_scale: float = 1.0 / 16
) -> Tensor:
    """RoI pooling by crops and adaptive max pooling, one call per distinct crop size: the
    path with gradients (to the winning cell of each bin). Same arguments as `roi_pool`."""
    _check_inputs(features, rois, output_size)
    n, c, height, width = features.shape
    r = rois.shape[0]
    if r == 0:
        return features.new_zeros((0, c, output_size, output_size))
    batch, x1, y1, roi_w, roi_h = _roi_cells(rois, n, spatial_scale)
    with torch.no_grad():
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


def _bin_bounds(start: Tensor, length: Tensor, output_size: int, limit: int
                ) -> tuple[Tensor, Tensor]:
    """[R, S] first and one-past-last cell of each bin along one axis, clipped to 0..limit:
    start + floor(i L / S) and start + ceil((i + 1) L / S) (adaptive pooling's bounds)."""
    i = torch.arange(output_size, device=start.device)
    lo = start[:, None] + torch.div(i * length[:, None], output_size, rounding_mode="floor")
    hi = start[:, None] + torch.div((i + 1) * length[:, None] + output_size - 1, output_size,
                                    rounding_mode="floor")
    return lo.clamp(0, limit), hi.clamp(0, limit)


#: An axis whose bins are at most this many cells long gets a table entry for every length
#: 1..max (one lookup per bin along it); a longer one gets the powers of two (two lookups).
_EXACT_WINDOWS = 4


class _Windows:
    """The window lengths of the table along one axis, and which window each bin takes.

    Either every length 1..longest (`exact`: a bin of L cells is one window of L) or the
    powers of two up to the longest (a bin of L cells is two windows of 2^floor(log2 L),
    one from each end, overlapping). `build[k]` = (i, j): window k's max is the max of
    window i's at x and window j's at x + length_i (i, j < k)."""

    def __init__(self, longest: int):
        self.exact = longest <= _EXACT_WINDOWS
        if self.exact:
            self.lengths = list(range(1, longest + 1))
            self.build = [(k - 1, 0) for k in range(1, longest)]
            of_length = [max(0, v - 1) for v in range(longest + 1)]
        else:
            self.lengths = [1 << k for k in range(longest.bit_length())]
            self.build = [(k - 1, k - 1) for k in range(1, len(self.lengths))]
            of_length = [max(0, v.bit_length() - 1) for v in range(longest + 1)]
        self._of_length = of_length

    def window_of(self, cells: Tensor) -> tuple[Tensor, Tensor]:
        """(window index, its length) for int64 bin lengths 1..longest."""
        index = torch.tensor(self._of_length, dtype=torch.long, device=cells.device)[cells]
        lengths = torch.tensor(self.lengths, dtype=torch.long, device=cells.device)
        return index, lengths[index]


def roi_pool_table(
    features: Tensor, rois: Tensor, output_size: int, spatial_scale: float = 1.0 / 16
) -> Tensor:
    """RoI pooling by a table of window maxima of the feature map: every bin of every RoI in
    one gather (no gradient path: use `roi_pool_crops` to train through it). Same arguments
    and values as `roi_pool`; the [R, C, S, S] result is in channels-last memory (the
    gather's order; `RoIHead.inference_copy` reads it so, `.contiguous()` gives NCHW).

    table[a, b, n, y, x] is the max of features[n, :, y : y + rows_a, x : x + cols_b]
    (channels last); a bin of rows [lo, hi) is one window of its length where the table has
    every length (`_Windows.exact`, the short bins of the RPN's proposals: one lookup), else
    the two power-of-two windows [lo, lo + 2^k) and [hi - 2^k, hi) (a 2-D sparse table: a max
    does not mind counting a cell twice); columns likewise: one, two or four lookups."""
    _check_inputs(features, rois, output_size)
    n, c, height, width = features.shape
    r, s = rois.shape[0], output_size
    if r == 0:
        return features.new_zeros((0, c, s, s))
    with torch.no_grad():
        batch, x1, y1, roi_w, roi_h = _roi_cells(rois, n, spatial_scale)
        row_lo, row_hi = _bin_bounds(y1, roi_h, s, height)  # [R, S]
        col_lo, col_hi = _bin_bounds(x1, roi_w, s, width)
        rows, cols = row_hi - row_lo, col_hi - col_lo  # cells per bin; <= 0: clipped away
        empty = (rows <= 0)[:, :, None] | (cols <= 0)[:, None, :]  # [R, S, S]
        rows, cols = rows.clamp(min=1), cols.clamp(min=1)
        win_r, win_c = _Windows(int(rows.max())), _Windows(int(cols.max()))
        num_r, num_c = len(win_r.lengths), len(win_c.lengths)

        # the table, one more row of zeros at the end (what an empty bin looks up); entries
        # whose window would leave the map are never looked up (left as they are)
        cells = num_r * num_c * n * height * width
        flat = features.new_empty((cells + 1, c))
        flat[cells] = 0.0
        table = flat[:cells].view(num_r, num_c, n, height, width, c)
        table[0, 0] = features.permute(0, 2, 3, 1)
        for k, (i, j) in enumerate(win_c.build, start=1):
            shift, span = win_c.lengths[i], width - win_c.lengths[k] + 1
            torch.maximum(table[0, i, :, :, :span], table[0, j, :, :, shift : shift + span],
                          out=table[0, k, :, :, :span])
        for k, (i, j) in enumerate(win_r.build, start=1):
            shift, span = win_r.lengths[i], height - win_r.lengths[k] + 1
            torch.maximum(table[i, :, :, :span], table[j, :, :, shift : shift + span],
                          out=table[k, :, :, :span])

        level_r, length_r = win_r.window_of(rows)
        level_c, length_c = win_c.window_of(cols)
        tops = [row_lo.clamp(max=height - 1)]  # (an empty bin's are replaced below)
        if not win_r.exact:
            tops.append((row_lo + rows - length_r).clamp(0, height - 1))
        lefts = [col_lo.clamp(max=width - 1)]
        if not win_c.exact:
            lefts.append((col_lo + cols - length_c).clamp(0, width - 1))
        plane = ((level_r[:, :, None] * num_c + level_c[:, None, :]) * n
                 + batch[:, None, None]) * (height * width)  # [R, S, S]
        ys = torch.stack(tops)[:, :, :, None] * width  # [1 or 2, R, S, 1]
        xs = torch.stack(lefts)[:, :, None, :]  # [1 or 2, R, 1, S]
        index = (plane + (ys[:, None] + xs[None, :])).masked_fill_(empty, cells)
        looked_up = flat.index_select(0, index.view(-1)).view(-1, r * s * s, c)
        pooled = (looked_up[0] if looked_up.shape[0] == 1 else looked_up.amax(dim=0))
        pooled = pooled.view(r, s, s, c)
        if bool(torch.isneginf(features).any()):  # a bin of -inf cells is 0, as an empty one
            pooled = pooled.masked_fill_(torch.isneginf(pooled), 0.0)
        return pooled.permute(0, 3, 1, 2)  # [R, C, S, S] in channels-last memory
