"""Box arithmetic and anchors of the detector, against plain-Python reference loops."""

from __future__ import annotations

import math

import pytest
import torch

from alpha_n_daemon.detection.anchors import AnchorGenerator, base_anchors, grid_anchors
from alpha_n_daemon.detection.boxes import (
    BBOX_XFORM_CLIP,
    batched_nms,
    box_iou,
    clip_boxes,
    decode_boxes,
    encode_boxes,
    nms,
    remove_small_boxes,
)

pytestmark = pytest.mark.usefixtures("one_torch_thread")


# ---------------------------------------------------------------------- references
def ref_iou(a: list[float], b: list[float]) -> float:
    iw = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    ih = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = iw * ih
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


def ref_nms(boxes: list[list[float]], scores: list[float], thr: float) -> list[int]:
    order = sorted(range(len(scores)), key=lambda i: -scores[i])
    keep: list[int] = []
    for i in order:
        if all(ref_iou(boxes[i], boxes[k]) <= thr for k in keep):
            keep.append(i)
    return keep


def random_boxes(n: int, seed: int, size: float = 200.0, max_side: float = 80.0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    xy = torch.rand(n, 2, generator=g) * size
    wh = torch.rand(n, 2, generator=g) * max_side + 1.0
    return torch.cat((xy, xy + wh), dim=1)


# ---------------------------------------------------------------------- IoU
def test_iou_matches_reference_loop() -> None:
    a = random_boxes(17, 1)
    b = random_boxes(11, 2)
    got = box_iou(a, b)
    assert got.shape == (17, 11)
    for i in range(17):
        for j in range(11):
            expected = ref_iou(a[i].tolist(), b[j].tolist())
            assert got[i, j].item() == pytest.approx(expected, abs=1e-6)


def test_iou_hand_values() -> None:
    a = torch.tensor([[0.0, 0.0, 10.0, 10.0]])
    b = torch.tensor([[5.0, 0.0, 15.0, 10.0], [10.0, 10.0, 20.0, 20.0], [0.0, 0.0, 10.0, 10.0]])
    # half overlap: 50 / 150; touching corners: 0; identical: 1
    assert box_iou(a, b).flatten().tolist() == pytest.approx([1 / 3, 0.0, 1.0])
    degenerate = torch.tensor([[3.0, 3.0, 3.0, 3.0]])
    assert box_iou(degenerate, degenerate).item() == 0.0


# ---------------------------------------------------------------------- coding
def test_encode_decode_round_trip() -> None:
    ref = random_boxes(50, 3)
    tgt = random_boxes(50, 4)
    deltas = encode_boxes(ref, tgt)
    assert torch.allclose(decode_boxes(ref, deltas), tgt, atol=1e-3)


def test_encode_hand_values() -> None:
    ref = torch.tensor([[0.0, 0.0, 10.0, 20.0]])  # centre (5, 10), 10 x 20
    tgt = torch.tensor([[5.0, 0.0, 25.0, 20.0]])  # centre (15, 10), 20 x 20
    assert encode_boxes(ref, tgt)[0].tolist() == pytest.approx([1.0, 0.0, math.log(2.0), 0.0])


def test_decode_per_class_columns_and_clamp() -> None:
    ref = torch.tensor([[0.0, 0.0, 10.0, 10.0]])
    deltas = torch.tensor([[0.0, 0.0, 0.0, 0.0, 0.5, 0.0, 100.0, 0.0]])
    out = decode_boxes(ref, deltas)
    assert out.shape == (1, 8)
    assert out[0, :4].tolist() == pytest.approx([0.0, 0.0, 10.0, 10.0])
    # second class: shifted by half a width, width clamped to exp(log(1000/16)) x 10 = 625
    w = math.exp(BBOX_XFORM_CLIP) * 10
    assert out[0, 4:].tolist() == pytest.approx([10 - w / 2, 0.0, 10 + w / 2, 10.0], rel=1e-5)


def test_clip_and_remove_small() -> None:
    b = torch.tensor([[-5.0, -5.0, 50.0, 30.0], [10.0, 10.0, 12.0, 40.0], [90.0, 5.0, 130.0, 70.0]])
    clipped = clip_boxes(b, height=60, width=100)
    assert clipped.tolist() == [
        [0.0, 0.0, 50.0, 30.0],
        [10.0, 10.0, 12.0, 40.0],
        [90.0, 5.0, 100.0, 60.0],
    ]
    assert remove_small_boxes(clipped, 5.0).tolist() == [0, 2]


# ---------------------------------------------------------------------- NMS
@pytest.mark.parametrize(
    ("n", "thr", "seed"), [(1, 0.5, 0), (40, 0.3, 1), (300, 0.5, 2), (1300, 0.7, 3), (700, 0.1, 4)]
)
def test_nms_matches_plain_greedy(n: int, thr: float, seed: int) -> None:
    boxes = random_boxes(n, seed)
    scores = torch.rand(n, generator=torch.Generator().manual_seed(seed + 100))
    assert nms(boxes, scores, thr).tolist() == ref_nms(boxes.tolist(), scores.tolist(), thr)


def test_nms_long_suppression_chain() -> None:
    # Boxes slid by a small step: each overlaps its neighbour above the threshold but not the
    # one after, so greedy keeps every other box; crosses a 512-box block boundary.
    n = 1200
    x = torch.arange(n, dtype=torch.float32) * 3.0
    boxes = torch.stack((x, torch.zeros(n), x + 10.0, torch.full((n,), 10.0)), dim=1)
    scores = torch.linspace(1.0, 0.0, n)
    got = nms(boxes, scores, 0.5)
    assert got.tolist() == ref_nms(boxes.tolist(), scores.tolist(), 0.5)
    assert got.tolist()[:3] == [0, 2, 4]


def test_nms_max_output_is_greedy_prefix() -> None:
    boxes = random_boxes(800, 9)
    scores = torch.rand(800, generator=torch.Generator().manual_seed(9))
    full = nms(boxes, scores, 0.5)
    assert nms(boxes, scores, 0.5, max_output=37).tolist() == full[:37].tolist()
    assert nms(boxes[:0], scores[:0], 0.5).numel() == 0


def test_batched_nms_is_per_class() -> None:
    boxes = random_boxes(200, 5)
    scores = torch.rand(200, generator=torch.Generator().manual_seed(6))
    labels = torch.randint(1, 4, (200,), generator=torch.Generator().manual_seed(7))
    got = batched_nms(boxes, scores, labels, 0.4)
    expected: list[int] = []
    for c in (1, 2, 3):
        idx = torch.nonzero(labels == c).flatten().tolist()
        kept = ref_nms([boxes[i].tolist() for i in idx], [scores[i].item() for i in idx], 0.4)
        expected.extend(idx[k] for k in kept)
    assert sorted(got.tolist()) == sorted(expected)
    # highest score first
    assert torch.all(scores[got][:-1] >= scores[got][1:])
    # identical boxes of different classes both survive
    same = torch.tensor([[0.0, 0.0, 10.0, 10.0]] * 2)
    assert batched_nms(same, torch.tensor([0.9, 0.8]), torch.tensor([1, 2]), 0.3).tolist() == [0, 1]


# ---------------------------------------------------------------------- anchors
def test_base_anchors_scales_ratios_and_centre() -> None:
    scales, ratios = (128.0, 256.0, 512.0), (0.5, 1.0, 2.0)
    base = base_anchors(scales, ratios, stride=16)
    assert base.shape == (9, 4)
    w = base[:, 2] - base[:, 0]
    h = base[:, 3] - base[:, 1]
    for a, (r, s) in enumerate((r, s) for r in ratios for s in scales):
        assert (w[a] * h[a]).item() == pytest.approx(s * s, rel=1e-5)
        assert (h[a] / w[a]).item() == pytest.approx(r, rel=1e-5)
    centres = torch.stack(((base[:, 0] + base[:, 2]) / 2, (base[:, 1] + base[:, 3]) / 2), dim=1)
    assert torch.allclose(centres, torch.full((9, 2), 8.0))


@pytest.mark.parametrize(("fh", "fw"), [(1, 1), (3, 5), (38, 63)])
def test_grid_anchor_count_and_layout(fh: int, fw: int) -> None:
    base = base_anchors((32.0, 64.0, 128.0), (0.5, 1.0, 2.0))
    anchors = grid_anchors(base, fh, fw, stride=16)
    assert anchors.shape == (fh * fw * 9, 4)
    # layout (y, x, a): anchor a of cell (y, x) is base[a] shifted by (16 x, 16 y)
    grid = anchors.view(fh, fw, 9, 4)
    y, x = fh - 1, fw - 1
    shift = torch.tensor([16.0 * x, 16.0 * y, 16.0 * x, 16.0 * y])
    assert torch.allclose(grid[y, x], base + shift)
    gen = AnchorGenerator((32.0, 64.0, 128.0), (0.5, 1.0, 2.0))
    assert gen.num_anchors == 9
    assert torch.equal(gen(fh, fw, torch.device("cpu")), anchors)


def test_anchor_scales_follow_input_size() -> None:
    from alpha_n_daemon.detection.config import DetectorConfig

    # the paper's 128/256/512 at its 600 px input, scaled to a 300 px input
    cfg = DetectorConfig(input_size=300, anchor_scales=(128.0, 256.0, 512.0))
    assert cfg.scaled_anchor_scales == pytest.approx((64.0, 128.0, 256.0))
    assert cfg.num_anchors == 9

