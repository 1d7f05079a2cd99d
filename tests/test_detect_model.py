"""RoI pooling, losses, targets, the assembled Faster R-CNN, checkpoints, and an overfit run."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch
from pydantic import ValidationError

from alpha_n_daemon.detection.boxes import box_iou, encode_boxes
from alpha_n_daemon.detection.config import DetectorConfig
from alpha_n_daemon.detection.head import sample_proposal_targets
from alpha_n_daemon.detection.losses import box_regression_loss, smooth_l1
from alpha_n_daemon.detection.model import (
    Detections,
    FasterRCNN,
    boxes_to_original,
    build_model,
    load_checkpoint,
    load_model,
    preprocess,
    save_checkpoint,
)
from alpha_n_daemon.detection.roi_pool import roi_pool
from alpha_n_daemon.detection.rpn import assign_anchor_targets

pytestmark = pytest.mark.usefixtures("one_torch_thread")


# ---------------------------------------------------------------------- RoI pooling
def _c_round(v: float) -> int:
    return math.floor(v + 0.5) if v >= 0 else math.ceil(v - 0.5)


def ref_roi_pool(feat: np.ndarray, roi: list[float], size: int, scale: float):
    """The Fast R-CNN (Caffe) RoI pooling loop, literally: values and argmax cells."""
    channels, height, width = feat.shape
    x1, y1, x2, y2 = (_c_round(v * scale) for v in roi)
    roi_w, roi_h = max(x2 - x1 + 1, 1), max(y2 - y1 + 1, 1)
    bin_h, bin_w = roi_h / size, roi_w / size
    out = np.zeros((channels, size, size))
    arg: dict[tuple[int, int, int], tuple[int, int]] = {}
    for ph in range(size):
        for pw in range(size):
            hs = min(max(math.floor(ph * bin_h) + y1, 0), height)
            he = min(max(math.ceil((ph + 1) * bin_h) + y1, 0), height)
            ws = min(max(math.floor(pw * bin_w) + x1, 0), width)
            we = min(max(math.ceil((pw + 1) * bin_w) + x1, 0), width)
            if he <= hs or we <= ws:
                continue
            for c in range(channels):
                best, where = -np.inf, None
                for h in range(hs, he):
                    for w in range(ws, we):
                        if feat[c, h, w] > best:
                            best, where = feat[c, h, w], (h, w)
                out[c, ph, pw] = best
                arg[(c, ph, pw)] = where  # type: ignore[assignment]
    return out, arg


def _rois() -> torch.Tensor:
    # (batch, x1, y1, x2, y2) in image pixels at scale 1/16 on a 2 x 4 x 6 x 9 map
    # (image ~96 x 144): inside, tiny, the whole map, crossing the border (empty bins),
    # rounding at .5 cells, two of the same size (shared call), the other image.
    return torch.tensor(
        [
            [0, 16.0, 16.0, 80.0, 64.0],
            [0, 40.0, 40.0, 44.0, 44.0],
            [0, 0.0, 0.0, 143.0, 95.0],
            [1, 100.0, 60.0, 300.0, 200.0],
            [1, 8.0, 24.0, 56.0, 88.0],
            [1, 24.0, 8.0, 72.0, 72.0],
            [0, 17.0, 33.0, 81.0, 81.0],
            [1, -30.0, -30.0, 20.0, 20.0],
        ]
    )


@pytest.mark.parametrize("size", [1, 2, 3, 7])
def test_roi_pool_matches_fast_rcnn_loop(size: int) -> None:
    g = torch.Generator().manual_seed(size)
    feat = torch.randn(2, 4, 6, 9, generator=g)
    rois = _rois()
    got = roi_pool(feat, rois, size, 1 / 16)
    assert got.shape == (rois.shape[0], 4, size, size)
    for r, roi in enumerate(rois.tolist()):
        ref, _ = ref_roi_pool(feat[int(roi[0])].numpy(), roi[1:], size, 1 / 16)
        np.testing.assert_allclose(got[r].numpy(), ref, atol=1e-6, err_msg=f"roi {r}")


def test_roi_pool_empty_bins_are_zero() -> None:
    feat = torch.full((1, 2, 4, 4), 5.0)
    # rounds to cells x 3..6, y 3..6 on a 4 x 4 map: only cell (3, 3) is inside
    out = roi_pool(feat, torch.tensor([[0, 48.0, 48.0, 96.0, 96.0]]), 2, 1 / 16)
    assert out[0, :, 0, 0].tolist() == [5.0, 5.0]
    assert out[0, :, 1, 1].tolist() == [0.0, 0.0]


def test_roi_pool_gradient_goes_to_the_argmax_cells() -> None:
    g = torch.Generator().manual_seed(7)
    feat = torch.randn(2, 3, 6, 9, generator=g, dtype=torch.float64, requires_grad=True)
    rois = _rois().double()
    size = 3
    weights = torch.randn(rois.shape[0], 3, size, size, generator=g, dtype=torch.float64)
    (roi_pool(feat, rois, size, 1 / 16) * weights).sum().backward()
    expected = np.zeros(feat.shape)
    for r, roi in enumerate(rois.tolist()):
        b = int(roi[0])
        _, arg = ref_roi_pool(feat[b].detach().numpy(), roi[1:], size, 1 / 16)
        for (c, ph, pw), (h, w) in arg.items():
            expected[b, c, h, w] += weights[r, c, ph, pw].item()
    assert feat.grad is not None
    np.testing.assert_allclose(feat.grad.numpy(), expected, atol=1e-12)
    assert np.abs(expected).sum() > 0


def test_roi_pool_rejects_bad_input() -> None:
    with pytest.raises(ValueError, match="rois must be"):
        roi_pool(torch.zeros(1, 1, 4, 4), torch.zeros(3, 4), 2)
    with pytest.raises(ValueError, match="batch index"):
        roi_pool(torch.zeros(1, 1, 4, 4), torch.tensor([[1, 0.0, 0.0, 8.0, 8.0]]), 2)


# ---------------------------------------------------------------------- losses
def test_smooth_l1_is_eq8_at_sigma_1() -> None:
    x = torch.tensor([-3.0, -1.0, -0.5, 0.0, 0.25, 0.999, 1.0, 2.5])
    expected = [0.5 * v * v if abs(v) < 1 else abs(v) - 0.5 for v in x.tolist()]
    assert smooth_l1(x, 1.0).tolist() == pytest.approx(expected)
    assert smooth_l1(torch.tensor([2.5]), 1.0).item() == pytest.approx(2.0)
    assert smooth_l1(torch.tensor([0.5]), 1.0).item() == pytest.approx(0.125)


def test_smooth_l1_sigma_3() -> None:
    # quadratic zone |x| < 1/9: 0.5 * 9 x^2; beyond it |x| - 1/18
    assert smooth_l1(torch.tensor([0.1]), 3.0).item() == pytest.approx(0.5 * 9 * 0.01)
    assert smooth_l1(torch.tensor([-0.5]), 3.0).item() == pytest.approx(0.5 - 1 / 18)
    # continuous at the joint
    eps = 1e-4
    lo, hi = smooth_l1(torch.tensor([1 / 9 - eps, 1 / 9 + eps], dtype=torch.float64), 3.0)
    assert abs(lo.item() - hi.item()) < 1e-3


def test_box_loss_is_eq7_sum_over_xywh_normalised() -> None:
    pred = torch.tensor([[0.5, -2.0, 0.0, 1.5], [0.0, 0.0, 0.0, 0.0]])
    target = torch.zeros(2, 4)
    # eq. 7 per box: 0.125 + 1.5 + 0 + 1.0 = 2.625; second box 0; normalised by 4 samples
    assert box_regression_loss(pred, target, 1.0, 4).item() == pytest.approx(2.625 / 4)


# ---------------------------------------------------------------------- targets
def test_anchor_targets_follow_the_reference_rules() -> None:
    anchors = torch.tensor(
        [
            [0.0, 0.0, 10.0, 10.0],  # IoU 1 with gt 0 -> positive
            [1.0, 0.0, 11.0, 10.0],  # IoU 0.818 -> positive
            [5.0, 0.0, 15.0, 10.0],  # IoU 1/3 -> neither (ignored)
            [60.0, 60.0, 70.0, 70.0],  # IoU 0 -> negative
            [40.0, 40.0, 52.0, 52.0],  # best anchor of gt 1 (IoU 0.44 < 0.7) -> positive
            [90.0, 90.0, 110.0, 110.0],  # crosses the 100 x 100 border -> ignored
        ]
    )
    gt = torch.tensor([[0.0, 0.0, 10.0, 10.0], [44.0, 44.0, 52.0, 52.0]])
    t = assign_anchor_targets(
        anchors, gt, (100, 100), positive_iou=0.7, negative_iou=0.3, batch_size=256,
        fg_fraction=0.5, border_margin=0.0,
    )
    assert t.labels.tolist() == [1, 1, -1, 0, 1, -1]
    assert torch.allclose(t.box_targets[1], encode_boxes(anchors[1:2], gt[0:1])[0])
    assert torch.allclose(t.box_targets[4], encode_boxes(anchors[4:5], gt[1:2])[0])


def test_anchor_sampling_caps_positives_and_batch() -> None:
    g = torch.Generator().manual_seed(0)
    xy = torch.rand(2000, 2, generator=g) * 150
    anchors = torch.cat((xy, xy + 40), dim=1)
    gt = torch.tensor([[20.0, 20.0, 60.0, 60.0], [100.0, 100.0, 140.0, 140.0]])
    torch.manual_seed(0)
    t = assign_anchor_targets(
        anchors, gt, (200, 200), positive_iou=0.5, negative_iou=0.3, batch_size=64,
        fg_fraction=0.25, border_margin=0.0,
    )
    iou = box_iou(anchors, gt).max(dim=1).values
    assert int((iou >= 0.5).sum()) > 16  # enough candidates that the cap matters
    assert int((t.labels == 1).sum()) == 16
    assert int((t.labels == 0).sum()) == 48
    assert bool((iou[t.labels == 0] < 0.3).all())
    # no gt: every sampled anchor is background
    t0 = assign_anchor_targets(
        anchors, gt[:0], (200, 200), positive_iou=0.5, negative_iou=0.3, batch_size=64,
        fg_fraction=0.25, border_margin=0.0,
    )
    assert int((t0.labels == 0).sum()) == 64 and int((t0.labels == 1).sum()) == 0


def test_proposal_targets_fg_bg_and_normalised_deltas() -> None:
    gt = torch.tensor([[10.0, 10.0, 50.0, 50.0]])
    proposals = torch.tensor(
        [
            [12.0, 12.0, 52.0, 52.0],  # IoU ~0.82 -> fg
            [30.0, 10.0, 70.0, 50.0],  # IoU 1/3 -> bg
            [200.0, 200.0, 240.0, 240.0],  # IoU 0 -> below bg_iou_low 0.1: dropped
        ]
    )
    pt = sample_proposal_targets(
        proposals, gt, torch.tensor([2]), batch_size=8, fg_fraction=0.5, fg_iou=0.5,
        bg_iou_low=0.1, bg_iou_high=0.5, target_stds=(0.1, 0.1, 0.2, 0.2),
    )
    # fg: the good proposal and the gt box itself; bg: the 1/3 one
    assert pt.labels.tolist() == [2, 2, 0]
    rois = {tuple(r) for r in pt.rois[:2].tolist()}
    assert rois == {(12.0, 12.0, 52.0, 52.0), (10.0, 10.0, 50.0, 50.0)}
    fg_first = pt.rois[0:1]
    raw = encode_boxes(fg_first, gt)[0]
    assert torch.allclose(pt.box_targets[0], raw / torch.tensor([0.1, 0.1, 0.2, 0.2]))


# ---------------------------------------------------------------------- config
def test_config_defaults_and_validation_messages() -> None:
    cfg = DetectorConfig()
    assert cfg.num_classes == len(cfg.classes) and cfg.num_anchors == 9
    assert cfg.label_name(0) == "background" and cfg.label_name(1) == cfg.classes[0]
    with pytest.raises(ValidationError, match="duplicate"):
        DetectorConfig(classes=["box", "box"])
    with pytest.raises(ValidationError, match="implicit"):
        DetectorConfig(classes=["background", "box"])
    with pytest.raises(ValidationError, match="rpn_negative_iou"):
        DetectorConfig(rpn_negative_iou=0.8)
    with pytest.raises(ValidationError, match="rpn_post_nms_top_n_test"):
        DetectorConfig(rpn_post_nms_top_n_test=7000)
    with pytest.raises(ValidationError, match="roi_bg_iou_low"):
        DetectorConfig(roi_bg_iou_low=0.5)
    with pytest.raises(ValidationError, match="anchor_scales"):
        DetectorConfig(anchor_scales=[128, -1])
    with pytest.raises(ValidationError, match="extra"):
        DetectorConfig(anchor_scale=[1.0])  # typo: unknown keys rejected


# ---------------------------------------------------------------------- the model
def tiny_config(**overrides: object) -> DetectorConfig:
    values: dict[str, object] = dict(
        classes=("red", "green"),
        width_multiplier=0.125,
        input_size=128,
        roi_output_size=3,
        fc_width=128,
        dropout=0.0,
        rpn_batch_size=128,
        rpn_pre_nms_top_n_train=600,
        rpn_post_nms_top_n_train=128,
        rpn_pre_nms_top_n_test=600,
        rpn_post_nms_top_n_test=50,
        roi_batch_size=64,
    )
    values.update(overrides)
    return DetectorConfig(**values)


_COLOURS = {1: (40, 40, 220), 2: (40, 200, 40)}  # BGR: red, green


def synthetic_image(rng: np.random.Generator, rects: list[tuple[int, int, int, int, int]]):
    """Noisy grey 128 x 160 BGR image with filled rectangles (x1, y1, x2, y2, label)."""
    img = rng.normal(128, 20, (128, 160, 3)).clip(0, 255).astype(np.uint8)
    for x1, y1, x2, y2, label in rects:
        img[y1:y2, x1:x2] = _COLOURS[label]
    boxes = torch.tensor([r[:4] for r in rects], dtype=torch.float32)
    labels = torch.tensor([r[4] for r in rects])
    return img, {"boxes": boxes, "labels": labels}


def test_training_forward_gives_four_finite_losses_and_gradients() -> None:
    torch.manual_seed(0)
    model = FasterRCNN(tiny_config()).train()
    img, target = synthetic_image(np.random.default_rng(0), [(10, 15, 55, 60, 1)])
    x, _ = preprocess(img, 128)
    losses = model(x, [target])
    assert set(losses) == {"rpn_objectness", "rpn_box", "roi_class", "roi_box"}
    assert all(torch.isfinite(v) for v in losses.values())
    sum(losses.values()).backward()
    assert model.backbone.body.conv1_1.weight.grad is not None
    assert model.backbone.body.conv1_1.weight.grad.abs().sum() > 0
    # an image with no objects still trains (all background)
    empty = {"boxes": torch.zeros(0, 4), "labels": torch.zeros(0, dtype=torch.long)}
    losses = model(x, [empty])
    assert losses["rpn_box"].item() == 0.0 and losses["roi_box"].item() == 0.0
    # with roi_bg_iou_low = 0 (the default) its RoIs still train the head as background
    assert losses["roi_class"].item() > 0.0 and losses["rpn_objectness"].item() > 0.0


def test_bad_targets_are_rejected_with_clear_messages() -> None:
    model = FasterRCNN(tiny_config()).train()
    x = torch.zeros(1, 3, 64, 64)
    with pytest.raises(ValueError, match="one target dict per image"):
        model(x)
    bad_label = {"boxes": torch.tensor([[0.0, 0.0, 10.0, 10.0]]), "labels": torch.tensor([3])}
    with pytest.raises(ValueError, match=r"labels must be in 1\.\.2"):
        model(x, [bad_label])
    flipped = {"boxes": torch.tensor([[10.0, 0.0, 5.0, 10.0]]), "labels": torch.tensor([1])}
    with pytest.raises(ValueError, match="x2 > x1"):
        model(x, [flipped])


def test_eval_returns_detections_per_image() -> None:
    torch.manual_seed(0)
    model = FasterRCNN(tiny_config(score_threshold=0.0, max_detections=7)).eval()
    with torch.inference_mode():
        dets = model(torch.randn(2, 3, 96, 128))
    assert len(dets) == 2
    for d in dets:
        assert isinstance(d, Detections)
        assert 0 < len(d) <= 7
        assert d.boxes.shape == (len(d), 4)
        assert bool((d.boxes[:, 0] >= 0).all() and (d.boxes[:, 2] <= 128).all())
        assert bool((d.labels >= 1).all() and (d.labels <= 2).all())
        assert bool((d.scores[:-1] >= d.scores[1:]).all())


def test_batch_of_two_trains_with_padding_sizes() -> None:
    torch.manual_seed(0)
    model = FasterRCNN(tiny_config()).train()
    target = {"boxes": torch.tensor([[10.0, 10.0, 50.0, 60.0]]), "labels": torch.tensor([2])}
    empty = {"boxes": torch.zeros(0, 4), "labels": torch.zeros(0, dtype=torch.long)}
    losses = model(torch.randn(2, 3, 96, 128), [target, empty], image_sizes=[(96, 128), (80, 100)])
    assert all(torch.isfinite(v) for v in losses.values())
    with pytest.raises(ValueError, match="image_sizes"):
        model(torch.randn(2, 3, 96, 128), [target, empty], image_sizes=[(96, 128)])


def test_detect_on_a_camera_frame_maps_boxes_to_the_frame() -> None:
    torch.manual_seed(0)
    model = FasterRCNN(tiny_config(score_threshold=0.0)).eval()
    frame = np.random.default_rng(1).integers(0, 255, (240, 320, 3), dtype=np.uint8)
    dets = model.detect(frame)
    x, scale = preprocess(frame, 128)
    assert scale == pytest.approx(128 / 240)
    with torch.inference_mode():
        direct = model(x)[0]
    assert len(dets) == len(direct) > 0
    assert torch.allclose(dets.boxes, boxes_to_original(direct.boxes, scale, (240, 320)))
    assert float(dets.boxes[:, 2].max()) > 128  # in frame pixels, not network pixels
    with pytest.raises(RuntimeError, match="eval"):
        model.train().detect(frame)


def test_preprocess_and_mapping_back() -> None:
    img = np.zeros((480, 640, 3), dtype=np.uint8)
    img[..., 0] = 255  # blue in BGR
    x, scale = preprocess(img, 224)
    assert x.shape == (1, 3, 224, 299) and scale == pytest.approx(224 / 480)
    cfg = DetectorConfig()
    blue = (255 - cfg.pixel_mean_bgr[0]) / cfg.pixel_std_bgr[0]
    assert x[0, 0, 0, 0].item() == pytest.approx(blue)
    assert x[0, 2, 0, 0].item() == pytest.approx((0 - cfg.pixel_mean_bgr[2]) / cfg.pixel_std_bgr[2])
    _, capped = preprocess(np.zeros((100, 1000, 3), np.uint8), 600, max_size=1000)
    assert capped == pytest.approx(1.0)  # 6000 px long side capped back to 1000
    net_boxes = torch.tensor([[22.4, 44.8, 112.0, 140.0], [0.0, 0.0, 299.0, 224.0]])
    back = boxes_to_original(net_boxes, scale, (480, 640))
    assert back[0].tolist() == pytest.approx([48.0, 96.0, 240.0, 300.0], rel=1e-5)
    assert back[1].tolist() == pytest.approx([0.0, 0.0, 640.0, 480.0])  # clipped to the frame
    with pytest.raises(ValueError, match="BGR uint8"):
        preprocess(np.zeros((10, 10), np.uint8), 224)


def test_checkpoint_round_trip(tmp_path: Path) -> None:
    torch.manual_seed(0)
    cfg = tiny_config(score_threshold=0.0)
    model = FasterRCNN(cfg).eval()
    path = tmp_path / "det.pt"
    save_checkpoint(path, model, cfg, {"epoch": 3, "note": "test"})
    loaded, loaded_cfg, extra = load_checkpoint(path)
    assert loaded_cfg == cfg and extra == {"epoch": 3, "note": "test"}
    assert not loaded.training
    x = torch.randn(1, 3, 96, 128)
    with torch.inference_mode():
        a, b = model(x)[0], loaded(x)[0]
    assert torch.equal(a.boxes, b.boxes) and torch.equal(a.scores, b.scores)
    # weights_only loading: the file holds nothing but tensors and plain types
    torch.load(path, weights_only=True)
    m2, _ = load_model(path)
    assert isinstance(m2, FasterRCNN)
    # build_model takes thresholds from the config, shape from the checkpoint, or refuses
    tuned = build_model(cfg.model_copy(update={"weights": str(path), "score_threshold": 0.9}))
    assert tuned.cfg.score_threshold == 0.9
    with pytest.raises(ValueError, match="fc_width"):
        build_model(cfg.model_copy(update={"weights": str(path), "fc_width": 64}))
    with pytest.raises(FileNotFoundError, match="not found"):
        load_model(tmp_path / "missing.pt")


def test_tiny_model_overfits_synthetic_rectangles() -> None:
    """A narrow model learns to find coloured rectangles on noise in a bounded number of steps."""
    rng = np.random.default_rng(0)
    scenes = [
        [(10, 15, 55, 60, 1), (90, 40, 140, 110, 2)],
        [(70, 10, 130, 50, 2), (20, 70, 60, 120, 1)],
        [(30, 30, 100, 90, 1)],
    ]
    data = []
    for rects in scenes:
        img, target = synthetic_image(rng, rects)
        x, scale = preprocess(img, 128)
        assert scale == 1.0
        data.append((x, target))

    torch.manual_seed(0)
    model = FasterRCNN(tiny_config(score_threshold=0.5))
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)

    def found() -> tuple[int, int]:
        """(gt boxes matched by a same-class detection at IoU > 0.5, false detections)."""
        model.eval()
        hits = false = 0
        with torch.inference_mode():
            for x, target in data:
                d = model(x)[0]
                same = d.labels[:, None] == target["labels"][None, :]
                iou = box_iou(d.boxes, target["boxes"]) * same
                hits += int((iou.max(dim=0).values > 0.5).sum()) if len(d) else 0
                false += int((iou.max(dim=1).values <= 0.5).sum()) if len(d) else 0
        model.train()
        return hits, false

    total = sum(len(r) for r in scenes)
    assert found()[0] == 0  # untrained: nothing passes the 0.5 score threshold
    model.train()
    for step in range(300):
        x, target = data[step % len(data)]
        loss = sum(model(x, [target]).values())
        opt.zero_grad()
        loss.backward()
        opt.step()
        if step % 25 == 24 and found() == (total, 0):
            break
    assert found() == (total, 0), f"after {step + 1} steps"
