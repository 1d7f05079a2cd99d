"""Training loop of the detector (paper §5.2): SGD, validation each epoch, early stopping.

The pieces, each usable alone:

- `prepare_samples(samples, cfg)`: annotated images -> `TrainSample`s held in memory,
  already resized to the network input (so an epoch spends its time in the network, not
  in decoding or resizing; a few thousand 224 px images fit in a few hundred MB).
- `TrainOptions`: the optimisation settings (paper: SGD, learning rate 0.0075).
- `Trainer(model, train_set, val_set, options, out_dir)`: `.run()` trains epoch by epoch,
  validates after each one, writes `last.pt` (everything needed to resume: model,
  optimizer, scheduler, history, RNG state), `best.pt` (the best epoch's model as a
  `model.save_checkpoint` file) and `training_curves.png` (Fig. 3), and stops early once the
  monitored validation metric has not improved by `min_delta` for `patience` epochs.

Validation metrics per epoch (`EpochStats`), on the validation split and, for the "train"
curves, on a fixed subset of the training split:

- `map50`: VOC mAP at IoU 0.5 (`evaluate.evaluate_map`);
- `accuracy`: the path-blocked zero-one accuracy of `evaluate.path_blocked_decision` at the
  model's `score_threshold` (the paper's "number of mistakes" accuracy); None when the data
  has no path flags (real images);
- `loss`: the summed four Faster R-CNN losses (validation: no dropout, BN frozen).

`monitor` picks which one decides the best epoch and early stopping (default `map50`: it is
finer-grained than a binary accuracy and still moves once the accuracy saturates).
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np
import torch
from pydantic import ValidationError
from torch import Tensor, nn

from alpha_n_daemon.detection.camera_model import CameraModel
from alpha_n_daemon.detection.config import ARCHITECTURE_FIELDS, DetectorConfig
from alpha_n_daemon.detection.model import (
    CHECKPOINT_FORMAT,
    CheckpointError,
    FasterRCNN,
    read_checkpoint_payload,
    save_checkpoint,
)
from alpha_n_daemon.detection.training.datasets import Sample
from alpha_n_daemon.detection.training.evaluate import (
    ImageRecord,
    PathGeometry,
    binary_summary,
    evaluate_map,
    make_record,
    path_scores,
)

TRAIN_STATE_KEY = "train_state"
Monitor = Literal["map50", "accuracy"]


# ---------------------------------------------------------------------------- data
@dataclass(frozen=True, eq=False)
class TrainSample:
    """One image as the network sees it, with its targets.

    `image`: BGR uint8 already resized by `scale` (network-input pixels); `boxes` are in
    those pixels, `orig_boxes` in the original image's. `labels` are 1-based.
    """

    image: np.ndarray
    boxes: np.ndarray  # float32 (G, 4), network-input pixels
    labels: np.ndarray  # int64 (G,)
    difficult: np.ndarray  # bool (G,)
    orig_boxes: np.ndarray  # float32 (G, 4), original pixels
    scale: float
    orig_size: tuple[int, int]  # (height, width)
    path_blocked: bool | None = None
    image_id: str = ""


def prepare_sample(sample: Sample, cfg: DetectorConfig, *,
                   unknown: Literal["error", "skip"] = "error") -> TrainSample:
    """Resize one `Sample` to the network input and map its class names to labels."""
    from alpha_n_daemon.detection.model import resize_scale

    image = sample.load_image()
    h, w = image.shape[:2]
    scale = resize_scale(h, w, cfg.input_size, cfg.max_input_size)
    size = (max(1, round(w * scale)), max(1, round(h * scale)))
    resized = cv2.resize(image, size, interpolation=cv2.INTER_LINEAR)
    index = {name: i + 1 for i, name in enumerate(cfg.classes)}
    keep, labels = [], []
    for k, name in enumerate(sample.labels):
        if name not in index:
            if unknown == "skip":
                continue
            raise ValueError(
                f"sample {sample.image_id!r}: class {name!r} is not one of the detector's "
                f"classes {list(cfg.classes)}"
            )
        keep.append(k)
        labels.append(index[name])
    boxes = sample.boxes[keep].astype(np.float32).reshape(-1, 4)
    blocked = sample.meta.get("path_blocked") if sample.meta else None
    return TrainSample(
        image=resized,
        boxes=boxes * np.float32(scale),
        labels=np.asarray(labels, np.int64),
        difficult=np.asarray(sample.difficult, bool)[keep].reshape(-1),
        orig_boxes=boxes,
        scale=float(scale),
        orig_size=(h, w),
        path_blocked=None if blocked is None else bool(blocked),
        image_id=sample.image_id,
    )


def prepare_samples(samples: Iterable[Sample], cfg: DetectorConfig, *, unknown: Literal[
        "error", "skip"] = "error", progress: bool = False, desc: str = "preparing",
        total: int | None = None) -> list[TrainSample]:
    """`prepare_sample` over an iterable (e.g. a `SyntheticDataset`, rendered here once)."""
    from tqdm import tqdm

    it = tqdm(samples, desc=desc, total=total, disable=not progress, file=sys.stderr,
              mininterval=_tqdm_interval())
    return [prepare_sample(s, cfg, unknown=unknown) for s in it]


def _tqdm_interval() -> float:
    # A log file is not a terminal: fewer, longer-spaced progress lines keep it readable.
    return 0.5 if sys.stderr.isatty() else 30.0


def collate(samples: Sequence[TrainSample], cfg: DetectorConfig,
            flip: Sequence[bool] | np.ndarray | None = None
            ) -> tuple[Tensor, list[dict[str, Tensor]], list[tuple[int, int]]]:
    """Normalise, optionally mirror, and zero-pad a batch (zero = the mean colour after
    normalisation). Returns (images [N, 3, H, W], targets, valid (height, width) per image)."""
    mean = np.asarray(cfg.pixel_mean_bgr, np.float32)
    std = np.asarray(cfg.pixel_std_bgr, np.float32)
    hs = [s.image.shape[0] for s in samples]
    ws = [s.image.shape[1] for s in samples]
    batch = np.zeros((len(samples), 3, max(hs), max(ws)), np.float32)
    targets, sizes = [], []
    for i, s in enumerate(samples):
        img, boxes = s.image, s.boxes.copy()
        h, w = img.shape[:2]
        if flip is not None and flip[i]:
            # Mirroring keeps every label valid: the path rectangle is symmetric.
            img = img[:, ::-1]
            boxes[:, [0, 2]] = w - boxes[:, [2, 0]]
        batch[i, :, :h, :w] = ((img.astype(np.float32) - mean) / std).transpose(2, 0, 1)
        targets.append({"boxes": torch.from_numpy(boxes), "labels": torch.from_numpy(s.labels)})
        sizes.append((h, w))
    return torch.from_numpy(batch), targets, sizes


# ---------------------------------------------------------------------------- options & stats
@dataclass(frozen=True)
class TrainOptions:
    """Optimisation and stopping settings (defaults: the paper's SGD at lr 0.0075)."""

    epochs: int = 30  # at most; early stopping usually ends sooner
    batch_size: int = 4
    lr: float = 0.0075
    momentum: float = 0.9
    weight_decay: float = 5e-4
    warmup_steps: int = 200  # linear ramp from lr / 10: from-scratch nets diverge otherwise
    lr_schedule: Literal["cosine", "constant"] = "cosine"
    min_lr_fraction: float = 0.02  # cosine floor, as a fraction of lr
    clip_grad_norm: float | None = 10.0
    steps_per_epoch: int | None = None  # None: one pass over the training set
    flip: bool = True
    monitor: Monitor = "map50"
    patience: int = 3
    min_delta: float = 0.002
    eval_score_threshold: float = 0.05  # detections kept for mAP (PR curve down to here)
    train_eval_images: int = 100  # training images evaluated each epoch for the train curve
    max_minutes: float | None = None  # wall-clock cap; the run stops cleanly after it
    seed: int = 0

    def __post_init__(self) -> None:
        problems = []
        if self.epochs < 1:
            problems.append(f"epochs must be >= 1, got {self.epochs}")
        if self.batch_size < 1:
            problems.append(f"batch_size must be >= 1, got {self.batch_size}")
        if not self.lr > 0:
            problems.append(f"lr must be > 0, got {self.lr}")
        if not 0 <= self.momentum < 1:
            problems.append(f"momentum must be in [0, 1), got {self.momentum}")
        if self.weight_decay < 0:
            problems.append(f"weight_decay must be >= 0, got {self.weight_decay}")
        if self.patience < 1:
            problems.append(f"patience must be >= 1, got {self.patience}")
        if self.steps_per_epoch is not None and self.steps_per_epoch < 1:
            problems.append(f"steps_per_epoch must be >= 1, got {self.steps_per_epoch}")
        if self.monitor not in ("map50", "accuracy"):
            problems.append(f"monitor must be 'map50' or 'accuracy', got {self.monitor!r}")
        if problems:
            raise ValueError("TrainOptions: " + "; ".join(problems))


@dataclass
class EpochStats:
    """What one epoch did (a row of the history; plain types only, so it checkpoints)."""

    epoch: int
    lr: float
    train_loss: float
    train_losses: dict[str, float]
    val_loss: float
    val_losses: dict[str, float]
    val_map50: float
    val_accuracy: float | None
    train_map50: float
    train_accuracy: float | None
    steps: int
    seconds: float


@dataclass
class TrainResult:
    """How a run ended."""

    history: list[EpochStats]
    best_epoch: int
    best_metric: float
    stop_reason: str  # "early stopping" | "max epochs" | "time limit"
    best_path: Path
    last_path: Path
    curve_path: Path | None
    seconds: float


def metric_of(stats: EpochStats, monitor: Monitor) -> float:
    """The monitored validation metric (accuracy falls back to mAP without path flags)."""
    if monitor == "accuracy" and stats.val_accuracy is not None:
        return stats.val_accuracy
    return stats.val_map50


class EarlyStopping:
    """Stop after `patience` epochs without an improvement of more than `min_delta`."""

    def __init__(self, patience: int, min_delta: float) -> None:
        self.patience = patience
        self.min_delta = min_delta
        self.best = -math.inf
        self.best_epoch = -1
        self.bad_epochs = 0

    def update(self, epoch: int, value: float) -> bool:
        """Record an epoch's metric; True when it is the new best."""
        if value > self.best + self.min_delta or self.best_epoch < 0:
            self.best, self.best_epoch, self.bad_epochs = value, epoch, 0
            return True
        self.bad_epochs += 1
        return False

    @property
    def should_stop(self) -> bool:
        return self.bad_epochs >= self.patience

    def state_dict(self) -> dict[str, Any]:
        return {"best": self.best, "best_epoch": self.best_epoch, "bad_epochs": self.bad_epochs}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.best = float(state["best"])
        self.best_epoch = int(state["best_epoch"])
        self.bad_epochs = int(state["bad_epochs"])


# ---------------------------------------------------------------------------- evaluation
def _eval_mode_losses(model: nn.Module) -> list[nn.Module]:
    """Put dropout and BatchNorm in eval mode while the model computes losses (train
    mode), so a validation loss neither uses dropout nor moves BN's running statistics."""
    changed: list[nn.Module] = []
    for m in model.modules():
        if isinstance(m, (nn.Dropout, nn.modules.batchnorm._BatchNorm)) and m.training:
            m.eval()
            changed.append(m)
    return changed


@torch.no_grad()
def mean_losses(model: FasterRCNN, samples: Sequence[TrainSample], batch_size: int
                ) -> dict[str, float]:
    """Average of each loss over `samples` (dropout off, BatchNorm frozen, no gradients)."""
    was_training = model.training
    model.train()
    changed = _eval_mode_losses(model)
    totals: dict[str, float] = {}
    n = 0
    try:
        for start in range(0, len(samples), batch_size):
            chunk = samples[start : start + batch_size]
            images, targets, sizes = collate(chunk, model.cfg)
            losses = model(images, targets, sizes)
            assert isinstance(losses, dict)
            for k, v in losses.items():
                totals[k] = totals.get(k, 0.0) + float(v) * len(chunk)
            n += len(chunk)
    finally:
        for m in changed:
            m.train()
        model.train(was_training)
    return {k: v / max(n, 1) for k, v in totals.items()}


@torch.inference_mode()
def predict_records(model: FasterRCNN, samples: Sequence[TrainSample],
                    score_threshold: float) -> list[ImageRecord]:
    """Run the model on prepared samples; records in the original images' pixels."""
    was_training = model.training
    cfg = model.cfg
    model.cfg = cfg.model_copy(update={"score_threshold": score_threshold})
    model.eval()
    records = []
    try:
        for s in samples:
            images, _, sizes = collate([s], cfg)
            dets = model(images, image_sizes=sizes)
            assert isinstance(dets, list)
            d = dets[0].to_original(s.scale, s.orig_size)
            records.append(make_record(
                s.orig_boxes, s.labels, d.boxes.numpy(), d.scores.numpy(), d.labels.numpy(),
                s.difficult, image_size=s.orig_size, path_blocked=s.path_blocked,
                image_id=s.image_id,
            ))
    finally:
        model.cfg = cfg
        model.train(was_training)
    return records


def accuracy_of(records: Sequence[ImageRecord], camera: CameraModel, path: PathGeometry,
                score_threshold: float) -> float | None:
    """Path-blocked accuracy at `score_threshold`; None when no record has a path flag."""
    truth, scores = path_scores(records, camera, path)
    if not len(truth):
        return None
    return binary_summary(truth, scores, score_threshold).accuracy


# ---------------------------------------------------------------------------- the trainer
class Trainer:
    """SGD training with per-epoch validation, checkpoints, resume and early stopping.

    `camera` and `path` define the path-blocked accuracy (they must match how the data's
    `path_blocked` flags were made). `log` receives one line per epoch.
    """

    def __init__(
        self,
        model: FasterRCNN,
        train_set: Sequence[TrainSample],
        val_set: Sequence[TrainSample],
        options: TrainOptions,
        out_dir: str | Path,
        *,
        camera: CameraModel | None = None,
        path: PathGeometry | None = None,
        progress: bool = True,
        log: Callable[[str], None] | None = None,
        metadata: dict[str, Any] | None = None,
    ) -> None:
        if not train_set:
            raise ValueError("Trainer: the training set is empty")
        if not val_set:
            raise ValueError("Trainer: the validation set is empty")
        self.model = model
        self.cfg = model.cfg
        self.train_set = list(train_set)
        self.val_set = list(val_set)
        self.opt = options
        self.out_dir = Path(out_dir)
        self.camera = camera if camera is not None else CameraModel.default()
        self.path = path if path is not None else PathGeometry()
        self.progress = progress
        self.log = log if log is not None else (lambda line: print(line, file=sys.stderr))
        self.metadata = dict(metadata or {})
        self.steps_per_epoch = options.steps_per_epoch or math.ceil(
            len(self.train_set) / options.batch_size
        )
        self.total_steps = self.steps_per_epoch * options.epochs
        self.optimizer = self._make_optimizer()
        self.scheduler = torch.optim.lr_scheduler.LambdaLR(self.optimizer, self._lr_factor)
        self.stopper = EarlyStopping(options.patience, options.min_delta)
        self.history: list[EpochStats] = []
        self.epoch = 0  # epochs completed
        self.global_step = 0
        # The "train" curve is measured on a fixed subset, the same every epoch.
        k = min(options.train_eval_images, len(self.train_set))
        picks = np.random.default_rng([options.seed, 7]).choice(len(self.train_set), k, False)
        self.train_eval_set = [self.train_set[i] for i in sorted(picks)]

    @property
    def last_path(self) -> Path:
        return self.out_dir / "last.pt"

    @property
    def best_path(self) -> Path:
        return self.out_dir / "best.pt"

    @property
    def curve_path(self) -> Path:
        return self.out_dir / "training_curves.png"

    # -------------------------------------------------------------- set-up
    def _make_optimizer(self) -> torch.optim.Optimizer:
        # Weight decay on weights only: decaying biases and BN's scale/shift only hurts.
        decay: list[torch.nn.Parameter] = []
        no_decay: list[torch.nn.Parameter] = []
        for _name, p in self.model.named_parameters():
            if not p.requires_grad:
                continue
            (no_decay if p.dim() == 1 else decay).append(p)
        return torch.optim.SGD(
            [{"params": decay, "weight_decay": self.opt.weight_decay},
             {"params": no_decay, "weight_decay": 0.0}],
            lr=self.opt.lr, momentum=self.opt.momentum,
        )

    def _lr_factor(self, step: int) -> float:
        o = self.opt
        if step < o.warmup_steps:
            return 0.1 + 0.9 * step / max(1, o.warmup_steps)
        if o.lr_schedule == "constant":
            return 1.0
        t = min(1.0, (step - o.warmup_steps) / max(1, self.total_steps - o.warmup_steps))
        return o.min_lr_fraction + (1 - o.min_lr_fraction) * 0.5 * (1 + math.cos(math.pi * t))

    # -------------------------------------------------------------- checkpoints
    def save_state(self) -> None:
        """Write `last.pt`: a model checkpoint (`load_checkpoint` reads it) plus the
        training state, atomically."""
        self.out_dir.mkdir(parents=True, exist_ok=True)
        payload = {
            "format": CHECKPOINT_FORMAT,
            "config": self.cfg.model_dump(mode="json"),
            "state_dict": self.model.state_dict(),
            "extra": {"epoch": self.epoch, **self.metadata},
            TRAIN_STATE_KEY: {
                "epoch": self.epoch,
                "global_step": self.global_step,
                "optimizer": self.optimizer.state_dict(),
                "scheduler": self.scheduler.state_dict(),
                "stopper": self.stopper.state_dict(),
                "history": [asdict(h) for h in self.history],
                "torch_rng": torch.get_rng_state(),
                "options": asdict(self.opt),
            },
        }
        tmp = self.last_path.with_name(self.last_path.name + ".tmp")
        torch.save(payload, tmp)
        tmp.replace(self.last_path)

    def load_state(self, path: str | Path | None = None) -> None:
        """Resume from `last.pt` (or `path`): model, optimizer, schedule, history, RNG."""
        path = Path(path) if path is not None else self.last_path
        payload = read_checkpoint_payload(path)  # CheckpointError for a damaged file
        if TRAIN_STATE_KEY not in payload:
            raise CheckpointError(f"{path}: not a training checkpoint (no {TRAIN_STATE_KEY!r})")
        try:
            saved = DetectorConfig.model_validate(payload["config"])
        except (KeyError, ValidationError):
            raise CheckpointError(f"{path}: a training checkpoint without a valid [detector] "
                                  "config") from None
        bad = [f for f in ARCHITECTURE_FIELDS if getattr(saved, f) != getattr(self.cfg, f)]
        if bad:
            raise CheckpointError(
                f"{path}: checkpoint architecture differs from the model's in {bad}")
        try:
            st = payload[TRAIN_STATE_KEY]
            self.model.load_state_dict(payload["state_dict"])
            self.optimizer.load_state_dict(st["optimizer"])
            self.scheduler.load_state_dict(st["scheduler"])
            self.stopper.load_state_dict(st["stopper"])
            names = {f.name for f in fields(EpochStats)}
            self.history = [EpochStats(**{k: v for k, v in h.items() if k in names})
                            for h in st["history"]]
            self.epoch = int(st["epoch"])
            self.global_step = int(st["global_step"])
            torch.set_rng_state(st["torch_rng"])
        except (KeyError, TypeError, ValueError, RuntimeError, AttributeError) as exc:
            # a training state of another shape (an older version, a hand-edited file)
            raise CheckpointError(f"{path}: its training state cannot be restored "
                                  f"({type(exc).__name__}: {str(exc).splitlines()[0][:120]})"
                                  ) from None

    def _save_best(self, stats: EpochStats) -> None:
        self.out_dir.mkdir(parents=True, exist_ok=True)
        extra = {"epoch": stats.epoch, "val_map50": stats.val_map50,
                 "val_accuracy": stats.val_accuracy, "monitor": self.opt.monitor,
                 **self.metadata}
        save_checkpoint(self.best_path, self.model, self.cfg, extra)

    # -------------------------------------------------------------- the loop
    def _epoch_order(self, epoch: int) -> tuple[np.ndarray, np.ndarray]:
        # Order and flips depend only on (seed, epoch): a resumed run sees the same data.
        rng = np.random.default_rng([self.opt.seed, epoch])
        n_needed = self.steps_per_epoch * self.opt.batch_size
        reps = math.ceil(n_needed / len(self.train_set))
        order = np.concatenate([rng.permutation(len(self.train_set)) for _ in range(reps)])
        flips = rng.random(len(order)) < 0.5 if self.opt.flip else np.zeros(len(order), bool)
        return order[:n_needed], flips[:n_needed]

    def train_epoch(self, epoch: int, deadline: float | None) -> tuple[dict[str, float], int]:
        """One epoch of SGD; returns (mean losses, steps done). Stops at `deadline`."""
        from tqdm import tqdm

        self.model.train()
        order, flips = self._epoch_order(epoch)
        bs = self.opt.batch_size
        sums: dict[str, float] = {}
        steps = 0
        bar = tqdm(range(self.steps_per_epoch), desc=f"epoch {epoch}", disable=not self.progress,
                   file=sys.stderr, mininterval=_tqdm_interval(), leave=False)
        for step in bar:
            idx = order[step * bs : (step + 1) * bs]
            images, targets, sizes = collate([self.train_set[i] for i in idx], self.cfg,
                                             flips[step * bs : (step + 1) * bs])
            losses = self.model(images, targets, sizes)
            assert isinstance(losses, dict)
            total = sum(losses.values())
            assert isinstance(total, Tensor)  # the model returns at least one loss
            if not torch.isfinite(total):
                raise FloatingPointError(
                    f"epoch {epoch} step {step}: loss is {float(total)} "
                    f"({ {k: float(v) for k, v in losses.items()} }); lower the learning rate"
                )
            self.optimizer.zero_grad(set_to_none=True)
            total.backward()
            if self.opt.clip_grad_norm is not None:
                nn.utils.clip_grad_norm_(self.model.parameters(), self.opt.clip_grad_norm)
            self.optimizer.step()
            self.scheduler.step()
            self.global_step += 1
            steps += 1
            for k, v in losses.items():
                sums[k] = sums.get(k, 0.0) + float(v.detach())
            sums["total"] = sums.get("total", 0.0) + float(total.detach())
            if steps % 10 == 0:
                bar.set_postfix(loss=f"{sums['total'] / steps:.3f}",
                                lr=f"{self.optimizer.param_groups[0]['lr']:.4g}")
            if deadline is not None and time.monotonic() > deadline:
                break
        bar.close()
        return {k: v / max(steps, 1) for k, v in sums.items()}, steps

    def validate(self) -> tuple[dict[str, float], float, float | None, float, float | None]:
        """(val losses, val mAP, val accuracy, train mAP, train accuracy)."""
        thr, cfg = self.opt.eval_score_threshold, self.cfg
        val_losses = mean_losses(self.model, self.val_set, self.opt.batch_size)
        val_recs = predict_records(self.model, self.val_set, thr)
        tr_recs = predict_records(self.model, self.train_eval_set, thr)
        return (
            val_losses,
            evaluate_map(val_recs, cfg.classes).map,
            accuracy_of(val_recs, self.camera, self.path, cfg.score_threshold),
            evaluate_map(tr_recs, cfg.classes).map,
            accuracy_of(tr_recs, self.camera, self.path, cfg.score_threshold),
        )

    def run(self, resume: bool = False) -> TrainResult:
        """Train until early stopping, the epoch limit or the time limit."""
        start = time.monotonic()
        if resume:
            if not self.last_path.is_file():
                raise FileNotFoundError(f"cannot resume: {self.last_path} does not exist")
            self.load_state()
            self.log(f"resumed from {self.last_path} after epoch {self.epoch}")
        deadline = None if self.opt.max_minutes is None else start + 60 * self.opt.max_minutes
        reason = "max epochs"
        if resume and self.stopper.should_stop:
            reason = "early stopping"
        while self.epoch < self.opt.epochs and reason == "max epochs":
            epoch = self.epoch + 1
            t0 = time.monotonic()
            losses, steps = self.train_epoch(epoch, deadline)
            val_losses, vmap, vacc, tmap, tacc = self.validate()
            stats = EpochStats(
                epoch=epoch, lr=float(self.optimizer.param_groups[0]["lr"]),
                train_loss=losses.get("total", float("nan")),
                train_losses={k: v for k, v in losses.items() if k != "total"},
                val_loss=float(sum(val_losses.values())), val_losses=val_losses,
                val_map50=vmap, val_accuracy=vacc, train_map50=tmap, train_accuracy=tacc,
                steps=steps, seconds=time.monotonic() - t0,
            )
            self.history.append(stats)
            self.epoch = epoch
            improved = self.stopper.update(epoch, metric_of(stats, self.opt.monitor))
            if improved:
                self._save_best(stats)
            if self.stopper.should_stop:
                reason = "early stopping"
            elif deadline is not None and time.monotonic() > deadline:
                reason = "time limit"
            self.save_state()
            self._plot()
            self.log(_epoch_line(stats, improved))
        return TrainResult(
            history=list(self.history), best_epoch=self.stopper.best_epoch,
            best_metric=self.stopper.best, stop_reason=reason, best_path=self.best_path,
            last_path=self.last_path,
            curve_path=self.curve_path if self.curve_path.is_file() else None,
            seconds=time.monotonic() - start,
        )

    def _plot(self) -> None:
        from alpha_n_daemon.detection.training.plots import plot_training_curves

        plot_training_curves(self.history, self.curve_path)


def _fmt(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.4f}"


def _epoch_line(s: EpochStats, improved: bool) -> str:
    return (f"epoch {s.epoch:3d}  lr {s.lr:.5f}  loss train {s.train_loss:.4f} val "
            f"{s.val_loss:.4f}  mAP@0.5 train {s.train_map50:.4f} val {s.val_map50:.4f}  "
            f"accuracy train {_fmt(s.train_accuracy)} val {_fmt(s.val_accuracy)}  "
            f"{s.steps} steps {s.seconds:.0f}s{'  *best*' if improved else ''}")


def history_as_dicts(history: Sequence[EpochStats]) -> list[dict[str, Any]]:
    """The history as JSON-ready dicts."""
    return [asdict(h) for h in history]


__all__ = [
    "EarlyStopping", "EpochStats", "TrainOptions", "TrainResult", "TrainSample", "Trainer",
    "accuracy_of", "collate", "history_as_dicts", "mean_losses", "metric_of",
    "predict_records", "prepare_sample", "prepare_samples",
]
