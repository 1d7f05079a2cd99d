"""The detector's training loop: SGD lowers the loss, checkpoints resume exactly, early
stopping stops, the Fig. 3 curve is written, and VOC samples feed the same loop."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from alpha_n_daemon.detection.config import DetectorConfig
from alpha_n_daemon.detection.model import FasterRCNN, load_checkpoint
from alpha_n_daemon.detection.training.datasets import load_voc
from alpha_n_daemon.detection.training.synth import SyntheticDataset
from alpha_n_daemon.detection.training.train import (
    EarlyStopping,
    Trainer,
    TrainOptions,
    collate,
    mean_losses,
    prepare_sample,
    prepare_samples,
)

VOC_SAMPLE = Path(__file__).parent / "data" / "voc_sample"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def tiny_cfg(**kw: object) -> DetectorConfig:
    values: dict[str, object] = dict(
        classes=("box", "cone", "bin"), width_multiplier=0.125, batch_norm=True,
        input_size=72, roi_output_size=3, fc_width=64, dropout=0.0,
        rpn_batch_size=64, rpn_pre_nms_top_n_train=400, rpn_post_nms_top_n_train=64,
        rpn_pre_nms_top_n_test=400, rpn_post_nms_top_n_test=32, roi_batch_size=32,
        weights=None,
    )
    values.update(kw)
    return DetectorConfig(**values)


@pytest.fixture(scope="module")
def data() -> tuple[list, list]:
    cfg = tiny_cfg()
    ds = SyntheticDataset(6, seed=3, classes=cfg.classes, image_size=(96, 72), p_empty=0.0)
    samples = prepare_samples(ds, cfg)
    return samples[:4], samples[4:]


def quick_options(**kw: object) -> TrainOptions:
    values: dict[str, object] = dict(
        epochs=3, batch_size=2, lr=0.01, warmup_steps=0, lr_schedule="constant",
        steps_per_epoch=2, patience=10, train_eval_images=2, seed=5,
    )
    values.update(kw)
    return TrainOptions(**values)  # type: ignore[arg-type]


def test_prepared_samples_are_resized_with_their_boxes(data: tuple[list, list]) -> None:
    cfg = tiny_cfg()
    ds = SyntheticDataset(6, seed=3, classes=cfg.classes, image_size=(96, 72), p_empty=0.0)
    s, raw = data[0][0], ds[0]
    assert s.image.shape == (72, 96, 3) and s.scale == pytest.approx(1.0)
    assert np.allclose(s.boxes, raw.boxes) and s.path_blocked == raw.meta["path_blocked"]
    assert [cfg.classes[i - 1] for i in s.labels] == raw.labels
    # mirroring moves boxes to the other side and keeps their size
    images, targets, sizes = collate([s], cfg, flip=[True])
    assert sizes == [(72, 96)]
    b = targets[0]["boxes"].numpy()
    assert np.allclose(b[:, 0], 96 - s.boxes[:, 2]) and np.allclose(b[:, 2], 96 - s.boxes[:, 0])
    plain, _, _ = collate([s], cfg)
    assert torch.equal(images[0], plain[0].flip(-1))


def test_a_few_sgd_steps_reduce_the_loss(data: tuple[list, list], tmp_path: Path) -> None:
    torch.manual_seed(0)
    train, val = data
    model = FasterRCNN(tiny_cfg())
    before = sum(mean_losses(model, train, 2).values())
    trainer = Trainer(model, train, val, quick_options(epochs=1, steps_per_epoch=8, flip=False),
                      tmp_path, progress=False, log=lambda _: None)
    trainer.train_epoch(1, None)
    after = sum(mean_losses(model, train, 2).values())
    assert after < 0.7 * before, (before, after)


def test_resume_continues_at_the_right_epoch_with_the_same_state(
        data: tuple[list, list], tmp_path: Path) -> None:
    train, val = data
    # uninterrupted: 2 epochs
    torch.manual_seed(1)
    straight = Trainer(FasterRCNN(tiny_cfg()), train, val, quick_options(epochs=2),
                       tmp_path / "a", progress=False, log=lambda _: None)
    res_a = straight.run()
    assert [h.epoch for h in res_a.history] == [1, 2] and res_a.stop_reason == "max epochs"

    # interrupted after 1 epoch, then resumed by a fresh trainer (as a new process would)
    torch.manual_seed(1)
    first = Trainer(FasterRCNN(tiny_cfg()), train, val, quick_options(epochs=1),
                    tmp_path / "b", progress=False, log=lambda _: None)
    first.run()
    momentum = {k: v["momentum_buffer"].clone() for k, v in first.optimizer.state_dict()[
        "state"].items()}
    torch.manual_seed(999)  # the resumed run must not depend on the new process's RNG
    lines: list[str] = []
    second = Trainer(FasterRCNN(tiny_cfg()), train, val, quick_options(epochs=2),
                     tmp_path / "b", progress=False, log=lines.append)
    second.load_state()
    assert second.epoch == 1 and second.global_step == 2
    loaded = second.optimizer.state_dict()["state"]
    assert all(torch.equal(loaded[k]["momentum_buffer"], m) for k, m in momentum.items())
    second.epoch, second.history = 0, []  # run(resume=True) must load them again
    res_b = second.run(resume=True)
    assert lines[0].startswith("resumed") and "after epoch 1" in lines[0]
    assert [h.epoch for h in res_b.history] == [1, 2]
    # same data order, same RNG, same optimizer state: the same weights as the straight run
    wa, wb = straight.model.state_dict(), second.model.state_dict()
    assert all(torch.allclose(wa[k].float(), wb[k].float(), atol=1e-5) for k in wa)
    assert res_b.history[-1].train_loss == pytest.approx(res_a.history[-1].train_loss, rel=1e-4)
    # last.pt doubles as a model checkpoint
    model, cfg, extra = load_checkpoint(tmp_path / "b" / "last.pt")
    assert extra["epoch"] == 2 and cfg.classes == tiny_cfg().classes


def test_early_stopping_rule() -> None:
    es = EarlyStopping(patience=2, min_delta=0.01)
    assert es.update(1, 0.5) and not es.should_stop
    assert es.update(2, 0.52)  # +0.02 > min_delta: improvement
    assert not es.update(3, 0.525)  # +0.005: within the threshold, not an improvement
    assert not es.should_stop
    assert not es.update(4, 0.40)
    assert es.should_stop and es.best_epoch == 2 and es.best == pytest.approx(0.52)
    restored = EarlyStopping(2, 0.01)
    restored.load_state_dict(es.state_dict())
    assert restored.should_stop and restored.best_epoch == 2


def test_trainer_stops_early_and_writes_curves(data: tuple[list, list], tmp_path: Path) -> None:
    torch.manual_seed(2)
    train, val = data
    # a learning rate this small cannot move mAP: no epoch beats the first one
    trainer = Trainer(FasterRCNN(tiny_cfg()), train, val,
                      quick_options(epochs=10, lr=1e-9, patience=1, min_delta=0.01),
                      tmp_path, progress=False, log=lambda _: None)
    result = trainer.run()
    assert result.stop_reason == "early stopping"
    assert len(result.history) == 2 and result.best_epoch == 1
    assert result.best_path.is_file() and load_checkpoint(result.best_path)[2]["epoch"] == 1
    assert result.curve_path is not None
    assert result.curve_path.read_bytes()[:8] == PNG_MAGIC
    assert result.curve_path.stat().st_size > 5000
    h = result.history[0]
    assert h.val_accuracy is not None and 0.0 <= h.val_accuracy <= 1.0
    assert set(h.train_losses) == {"rpn_objectness", "rpn_box", "roi_class", "roi_box"}


def test_voc_samples_feed_the_training_loop(tmp_path: Path) -> None:
    cfg = tiny_cfg(classes=("box", "chair", "person"), input_size=64)
    samples = load_voc(VOC_SAMPLE, classes=cfg.classes)
    prepared = prepare_samples(samples, cfg)
    assert [p.image_id for p in prepared] == ["img_a", "img_b"]
    a = prepared[0]
    assert a.image.shape[0] == 64 and a.scale == pytest.approx(64 / 30)
    assert np.allclose(a.boxes, samples[0].boxes * a.scale)
    assert a.difficult.tolist() == [False, True] and a.path_blocked is None
    torch.manual_seed(3)
    trainer = Trainer(FasterRCNN(cfg), prepared, prepared[:1],
                      quick_options(epochs=1, steps_per_epoch=1), tmp_path,
                      progress=False, log=lambda _: None)
    result = trainer.run()
    assert result.history[0].val_accuracy is None  # real images carry no path flags
    # a class outside the detector's list is an error unless skipped
    narrow = tiny_cfg(classes=("box", "chair"))
    with pytest.raises(ValueError, match="person"):
        prepare_sample(samples[1], narrow)
    assert len(prepare_sample(samples[1], narrow, unknown="skip").labels) == 0


def test_options_are_validated() -> None:
    with pytest.raises(ValueError, match="lr must be > 0"):
        TrainOptions(lr=0)
    with pytest.raises(ValueError, match="monitor"):
        TrainOptions(monitor="loss")  # type: ignore[arg-type]


@pytest.mark.parametrize("damage", ["truncated", "empty", "random", "model only"])
def test_resuming_from_a_damaged_last_pt_is_one_clear_error(
        data: tuple[list, list], tmp_path: Path, damage: str) -> None:
    from alpha_n_daemon.detection.model import CheckpointError, save_checkpoint

    train, val = data
    out = tmp_path / "run"
    first = Trainer(FasterRCNN(tiny_cfg()), train, val, quick_options(epochs=1), out,
                    progress=False, log=lambda _: None)
    first.run()
    last = out / "last.pt"
    whole = last.read_bytes()
    if damage == "truncated":
        last.write_bytes(whole[: len(whole) // 2])
    elif damage == "empty":
        last.write_bytes(b"")
    elif damage == "random":
        last.write_bytes(np.random.default_rng(0).bytes(4096))
    else:  # a model checkpoint, not a training one
        save_checkpoint(last, FasterRCNN(tiny_cfg()), tiny_cfg())
    again = Trainer(FasterRCNN(tiny_cfg()), train, val, quick_options(epochs=2), out,
                    progress=False, log=lambda _: None)
    with pytest.raises(CheckpointError) as caught:
        again.run(resume=True)
    message = str(caught.value)
    assert str(last) in message and "\n" not in message
