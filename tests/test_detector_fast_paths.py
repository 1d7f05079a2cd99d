"""The detector's inference fast paths give what the straightforward implementations give.

- `nms` (chunked, lazy, numpy) keeps exactly the boxes a plain greedy loop over `box_iou`
  keeps, in the same order, on random, clustered, tied, degenerate and chained boxes;
- `roi_pool_table` (the sparse table, inference) equals `roi_pool_crops` (crops and
  adaptive max pooling, the training path) value for value;
- the fused channels-last backbone, RPN head and RoI head (`inference_modules`) compute
  the eval-mode modules to float rounding, and are made again when the weights change;
- the shipped model on rendered scenes: the fast path's detections equal the reference
  path's (plain backbone, crop pooling, the greedy loop): exactly from the same features,
  within float rounding (boxes 1e-4 px plus 1e-6 of the coordinate) through the fused
  backbone.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest
import torch

from alpha_n_daemon.detection import boxes as boxes_module
from alpha_n_daemon.detection import rpn as rpn_module
from alpha_n_daemon.detection.boxes import batched_nms, box_iou, nms
from alpha_n_daemon.detection.config import DetectorConfig
from alpha_n_daemon.detection.model import FasterRCNN, build_model, preprocess
from alpha_n_daemon.detection.roi_pool import roi_pool, roi_pool_crops, roi_pool_table

pytestmark = pytest.mark.usefixtures("one_torch_thread")


# ---------------------------------------------------------------------- NMS
def greedy_nms(boxes: torch.Tensor, scores: torch.Tensor, thr: float,
               max_output: int | None = None) -> list[int]:
    """The plain greedy loop, one box at a time, with `box_iou` itself."""
    order = torch.argsort(scores, descending=True, stable=True).tolist()
    keep: list[int] = []
    for i in order:
        if max_output is not None and len(keep) >= max_output:
            break
        if not keep or not bool((box_iou(boxes[i : i + 1], boxes[keep]) > thr).any()):
            keep.append(i)
    return keep


def _clustered(n: int, seed: int, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """RPN-like: boxes jittered around a few objects, plus scattered ones."""
    g = torch.Generator().manual_seed(seed)
    centres = torch.rand(6, 2, generator=g) * 250
    sizes = torch.rand(6, 2, generator=g) * 100 + 20
    which = torch.randint(0, 6, (n,), generator=g)
    c = centres[which] + torch.randn(n, 2, generator=g) * 8
    s = sizes[which] * (1 + 0.2 * torch.randn(n, 2, generator=g)).clamp(min=0.2)
    out = torch.cat((c - s / 2, c + s / 2), dim=1)
    scatter = torch.rand(n // 5, 4, generator=g) * 300
    scatter[:, 2:] = scatter[:, :2] + scatter[:, 2:] / 3 + 1
    return torch.cat((out, scatter)).to(dtype)


@pytest.mark.parametrize(("n", "thr", "max_output", "seed"), [
    (1, 0.5, None, 0), (2, 0.5, None, 1), (15, 0.3, None, 2), (16, 0.5, None, 3),
    (17, 0.7, None, 4), (65, 0.5, None, 5), (300, 0.7, 100, 6), (1000, 0.7, 100, 7),
    (1000, 0.7, None, 8), (2000, 0.7, 600, 9), (700, 0.3, 100, 10), (500, 0.0, None, 11),
    (400, 1.0, None, 12), (800, 0.5, 1, 13),
])
def test_nms_is_the_greedy_loop_on_clustered_boxes(n: int, thr: float, max_output: int | None,
                                                    seed: int) -> None:
    boxes = _clustered(n, seed)
    scores = torch.rand(boxes.shape[0], generator=torch.Generator().manual_seed(seed + 50))
    got = nms(boxes, scores, thr, max_output)
    assert got.dtype == torch.long
    assert got.tolist() == greedy_nms(boxes, scores, thr, max_output)


def test_nms_ties_degenerate_float64_and_long_runs() -> None:
    g = torch.Generator().manual_seed(3)
    boxes = _clustered(400, 3, torch.float64)
    boxes[::7, 2:] = boxes[::7, :2]  # zero-area boxes: IoU 0 with everything
    scores = torch.randint(0, 5, (boxes.shape[0],), generator=g).double()  # many ties
    assert nms(boxes, scores, 0.5).tolist() == greedy_nms(boxes, scores, 0.5)
    # one big box first, then 300 boxes it suppresses (many windows with nothing alive),
    # then boxes far away that survive
    inside = torch.tensor([[10.0, 10.0, 110.0, 110.0]]).repeat(300, 1) + torch.rand(300, 1) * 2
    far = torch.tensor([[500.0, 500.0, 520.0, 520.0]]) + torch.arange(40.0)[:, None] * 30
    b = torch.cat((torch.tensor([[10.0, 10.0, 110.0, 110.0]]), inside, far))
    s = torch.linspace(1.0, 0.0, b.shape[0])
    assert nms(b, s, 0.5).tolist() == greedy_nms(b, s, 0.5) == [0, *range(301, 341)]
    # IoU exactly at the threshold is not suppressed (> threshold suppresses), in float32
    pair = torch.tensor([[0.0, 0.0, 10.0, 10.0], [5.0, 0.0, 15.0, 10.0]])  # IoU 1/3
    iou = float(box_iou(pair[:1], pair[1:]))
    assert nms(pair, torch.tensor([0.9, 0.8]), iou).tolist() == [0, 1]
    assert nms(pair, torch.tensor([0.9, 0.8]), iou - 1e-6).tolist() == [0]


def test_batched_nms_is_the_greedy_loop_per_class() -> None:
    boxes = _clustered(600, 21)
    g = torch.Generator().manual_seed(22)
    scores = torch.rand(boxes.shape[0], generator=g)
    labels = torch.randint(1, 8, (boxes.shape[0],), generator=g)
    got = batched_nms(boxes, scores, labels, 0.3, 100)
    offset = boxes.max() - boxes.min() + 1
    shifted = boxes - boxes.min() + labels.to(boxes.dtype)[:, None] * offset
    assert got.tolist() == greedy_nms(shifted, scores, 0.3, 100)


# ---------------------------------------------------------------------- RoI pooling
def _random_rois(g: torch.Generator, n: int, r: int, height: int, width: int) -> torch.Tensor:
    xy = torch.rand(r, 2, generator=g) * torch.tensor([width * 16 + 60.0, height * 16 + 60.0]) - 30
    wh = torch.rand(r, 2, generator=g) * torch.tensor([width * 20.0, height * 20.0])
    batch = torch.randint(0, n, (r, 1), generator=g).float()
    return torch.cat((batch, xy, xy + wh), dim=1)


@pytest.mark.parametrize("seed", range(6))
def test_roi_pool_table_equals_the_crop_path(seed: int) -> None:
    g = torch.Generator().manual_seed(seed)
    for _ in range(25):
        n = int(torch.randint(1, 3, (1,), generator=g))
        c = int(torch.randint(1, 6, (1,), generator=g))
        height = int(torch.randint(1, 20, (1,), generator=g))
        width = int(torch.randint(1, 30, (1,), generator=g))
        size = int(torch.randint(1, 9, (1,), generator=g))
        features = torch.randn(n, c, height, width, generator=g)
        rois = _random_rois(g, n, int(torch.randint(1, 40, (1,), generator=g)), height, width)
        expected = roi_pool_crops(features, rois, size)
        assert torch.equal(roi_pool_table(features, rois, size), expected)
        channels_last = features.contiguous(memory_format=torch.channels_last)
        assert torch.equal(roi_pool_table(channels_last, rois, size), expected)


def test_roi_pool_table_edge_values_and_dispatch() -> None:
    g = torch.Generator().manual_seed(9)
    features = torch.randn(1, 3, 6, 9, generator=g, dtype=torch.float64)
    features[0, 1, :3, :4] = float("-inf")  # a bin of -inf cells is 0 on both paths
    rois = torch.tensor([[0, 0.0, 0.0, 60.0, 40.0], [0, -90.0, -90.0, -40.0, -40.0],
                         [0, 0.0, 0.0, 143.0, 95.0], [0, 130.0, 80.0, 400.0, 300.0]],
                        dtype=torch.float64)
    for size in (1, 3, 7):
        expected = roi_pool_crops(features, rois, size)
        got = roi_pool_table(features, rois, size)
        assert got.dtype == torch.float64 and torch.equal(got, expected)
    assert roi_pool_table(features, rois[:0], 7).shape == (0, 3, 7, 7)
    # roi_pool: the table without gradients, the crops (and their gradient) with them
    leaf = features.clone().requires_grad_(True)
    out = roi_pool(leaf, rois, 3)
    assert out.requires_grad and torch.equal(out.detach(), roi_pool_table(features, rois, 3))
    with torch.no_grad():
        assert not roi_pool(leaf, rois, 3).requires_grad
    with pytest.raises(ValueError, match="batch index"):
        roi_pool_table(features, torch.tensor([[1, 0.0, 0.0, 8.0, 8.0]]), 2)


# ---------------------------------------------------------------------- the fused backbone
def test_inference_backbone_matches_the_eval_backbone_and_follows_weight_changes() -> None:
    torch.manual_seed(0)
    model = FasterRCNN(DetectorConfig(width_multiplier=0.125, input_size=96, fc_width=32,
                                      weights=None)).eval()
    for m in model.backbone.modules():  # BN statistics that are not the identity
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.uniform_(-0.5, 0.5)
            m.running_var.uniform_(0.5, 2.0)
            m.weight.data.uniform_(0.5, 1.5)
            m.bias.data.uniform_(-0.2, 0.2)
    x = torch.randn(2, 3, 96, 131)
    fused = model.inference_backbone()
    with torch.inference_mode():
        ref = model.backbone(x)
        got = fused(x.contiguous(memory_format=torch.channels_last))
    assert got.is_contiguous(memory_format=torch.channels_last)
    torch.testing.assert_close(got, ref, rtol=1e-4, atol=1e-5)
    assert model.inference_backbone() is fused  # unchanged weights: the same copy
    backbone_copy, rpn_copy, head_copy = model.inference_modules()
    assert backbone_copy is fused and rpn_copy is not model.rpn
    with torch.inference_mode():
        for a, b in zip(rpn_copy(got), model.rpn(ref)):
            torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)
        rois = torch.tensor([[0, 0.0, 0.0, 64.0, 48.0], [1, 16.0, 8.0, 120.0, 90.0]])
        pooled = roi_pool_table(ref, rois, model.cfg.roi_output_size)
        assert pooled.is_contiguous(memory_format=torch.channels_last)
        for a, b in zip(head_copy(pooled), model.roi_head(pooled.contiguous())):
            torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)
    assert set(model.state_dict()) == set(FasterRCNN(model.cfg).state_dict())  # no copy in it
    # a BN statistic changed in place, an optimiser step, a load_state_dict: a new copy
    model.backbone.body.bn1_1.running_var.mul_(2.0)
    again = model.inference_backbone()
    assert again is not fused
    with torch.inference_mode():
        torch.testing.assert_close(again(x.contiguous(memory_format=torch.channels_last)),
                                   model.backbone(x), rtol=1e-4, atol=1e-5)
    model.train()
    opt = torch.optim.SGD(model.parameters(), lr=0.1)
    model.backbone(x).sum().backward()
    opt.step()
    model.eval()
    stepped = model.inference_backbone()
    assert stepped is not again
    model.load_state_dict(FasterRCNN(model.cfg).state_dict())
    loaded = model.inference_backbone()
    assert loaded is not stepped
    # .to() swaps each parameter's data (same Parameter object, same version): a new copy
    model.double()
    as_double = model.inference_backbone()
    assert as_double is not loaded
    with torch.inference_mode():
        xd = x.double().contiguous(memory_format=torch.channels_last)
        torch.testing.assert_close(as_double(xd), model.backbone(x.double()))
    # a layer replaced: a new copy
    model.backbone.body.relu5_3 = torch.nn.ReLU()
    assert model.inference_backbone() is not as_double


# ---------------------------------------------------------------------- the whole model
@pytest.fixture(scope="module")
def shipped() -> Iterator[tuple[FasterRCNN, list[np.ndarray]]]:
    from alpha_n_daemon.detection.training.synth import SyntheticDataset

    model = build_model(DetectorConfig(weights="builtin")).eval()
    ds = SyntheticDataset(6, seed=11)
    yield model, [ds.frame(i).image for i in range(6)]


def _plain_modules(model: FasterRCNN):
    """A stand-in for `inference_modules` that gives the plain (eval-mode) modules."""
    return lambda: (model.backbone, model.rpn, model.roi_head)


def _reference_detect(model: FasterRCNN, x: torch.Tensor, monkeypatch: pytest.MonkeyPatch
                      ) -> list:
    """The straightforward path: plain backbone (eval BN), crop RoI pooling (grad enabled
    makes `forward` and `roi_pool` take them) and the greedy loop for every NMS."""
    def loop_nms(boxes, scores, thr, max_output=None):
        return torch.tensor(greedy_nms(boxes, scores, thr, max_output), dtype=torch.long)

    with monkeypatch.context() as m:
        m.setattr(rpn_module, "nms", loop_nms)
        m.setattr(boxes_module, "nms", loop_nms)  # batched_nms's
        with torch.enable_grad():
            dets = model(x)
    return [type(d)(d.boxes.detach(), d.scores.detach(), d.labels) for d in dets]


def test_preprocess_values_and_layout() -> None:
    img = np.random.default_rng(0).integers(0, 255, (240, 320, 3), dtype=np.uint8)
    cfg = DetectorConfig()
    x, _ = preprocess(img, 224, None, cfg.pixel_mean_bgr, cfg.pixel_std_bgr)
    import cv2

    resized = cv2.resize(img, (299, 224), interpolation=cv2.INTER_LINEAR)
    mean = np.asarray(cfg.pixel_mean_bgr, np.float32)
    std = np.asarray(cfg.pixel_std_bgr, np.float32)
    expected = ((resized.astype(np.float32) - mean) / std).transpose(2, 0, 1)[None]
    assert np.array_equal(x.numpy(), expected)
    assert x.is_contiguous(memory_format=torch.channels_last)


def test_shipped_model_fast_path_equals_reference_on_rendered_scenes(
        shipped, monkeypatch: pytest.MonkeyPatch) -> None:
    model, frames = shipped
    cfg = model.cfg
    found = 0
    for frame in frames:
        x, _ = preprocess(frame, cfg.input_size, cfg.max_input_size, cfg.pixel_mean_bgr,
                          cfg.pixel_std_bgr)
        ref = _reference_detect(model, x, monkeypatch)[0]
        with torch.inference_mode():
            fast = model(x)[0]
            # the same features (the plain backbone): everything after them is exact
            with monkeypatch.context() as m:
                m.setattr(model, "inference_modules", _plain_modules(model))
                exact = model(x)[0]
        assert torch.equal(exact.labels, ref.labels)
        assert torch.equal(exact.boxes, ref.boxes) and torch.equal(exact.scores, ref.scores)
        # through the fused backbone: float rounding only
        assert fast.labels.tolist() == ref.labels.tolist()
        torch.testing.assert_close(fast.boxes, ref.boxes, rtol=1e-6, atol=1e-4)
        torch.testing.assert_close(fast.scores, ref.scores, rtol=0, atol=1e-5)
        found += len(ref)
    assert found >= 5  # the scenes do have obstacles


def test_untrained_model_low_threshold_fast_equals_reference(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """Hundreds of (proposal, class) pairs over the threshold: post-processing's pair-wise
    decoding and the batched NMS at full load, on two images of a batch."""
    torch.manual_seed(4)
    cfg = DetectorConfig(width_multiplier=0.125, input_size=96, fc_width=32, weights=None,
                         score_threshold=0.05, rpn_post_nms_top_n_test=60)
    model = FasterRCNN(cfg).eval()
    # channels-last, as preprocess gives it and the fast path feeds it to the backbone: the
    # same layout, the same convolution kernels, the same features on both paths
    x = torch.randn(2, 3, 96, 128).contiguous(memory_format=torch.channels_last)
    ref = _reference_detect(model, x, monkeypatch)
    with torch.inference_mode(), monkeypatch.context() as m:
        m.setattr(model, "inference_modules", _plain_modules(model))
        fast = model(x)
    for a, b in zip(fast, ref):
        assert len(b) > 20
        assert torch.equal(a.labels, b.labels) and torch.equal(a.boxes, b.boxes)
        assert torch.equal(a.scores, b.scores)


# ---------------------------------------------------------------------- the benchmark
@pytest.mark.slow
def test_bench_detector_runs_and_reports_its_figures() -> None:
    """scripts/bench_detector.py (in its own process: it wraps the model's stages) gives
    frame times, the stages, the convolutions' share and the live phase's loop lag."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parents[1] / "scripts" / "bench_detector.py"
    done = subprocess.run([sys.executable, str(script), "--json", "--frames", "2", "--threads",
                           "1", "--lag-s", "0.3", "--weights", "none"],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    r = json.loads(done.stdout.strip().splitlines()[-1])
    assert r["frame"]["p50"] > 0 and r["frame"]["fps"] > 0
    parts = r["parts_ms"]
    assert {"preprocess", "backbone", "rpn", "proposals", "nms", "roi_pool", "roi_head",
            "postprocess", "sightings", "other"} <= set(parts)
    assert parts["backbone"] > 0 and parts["nms"] <= parts["proposals"]
    assert 0 < r["conv_share"] < 1
    live = r["live"]
    assert live["frames"] >= 1 and live["fps"] > 0
    assert live["lag_ms"]["inference"]["ticks"] > 0 and live["lag_ms"]["idle"]["p99"] >= 0
