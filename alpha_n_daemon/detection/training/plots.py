"""PNG figures of training and evaluation (paper Fig. 3 and Fig. 4), with matplotlib's Agg
backend (no display needed; safe in a headless daemon or CI).

`plot_training_curves` draws Fig. 3: accuracy (left) and loss (right) per epoch, train and
validation. `plot_pr_curves` draws the per-class precision/recall curves behind the mAP,
`plot_roc` the path-blocked ROC curve of Fig. 4.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import matplotlib

matplotlib.use("Agg")  # before pyplot: never try to open a window
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from numpy.typing import ArrayLike  # noqa: E402

from alpha_n_daemon.detection.training.evaluate import MapResult, roc_curve  # noqa: E402

if TYPE_CHECKING:
    from alpha_n_daemon.detection.training.train import EpochStats


def _save(fig: plt.Figure, path: str | Path) -> Path:
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.stem + ".tmp.png")
    fig.savefig(tmp, dpi=100)
    plt.close(fig)
    tmp.replace(out)  # a reader never sees a half-written PNG
    return out


def plot_training_curves(history: Sequence[EpochStats], path: str | Path) -> Path:
    """Fig. 3: [left] accuracy (path-blocked accuracy, and mAP@0.5 dashed) and [right] the
    summed loss, train and validation, against the epoch."""
    if not history:
        raise ValueError("plot_training_curves: empty history")
    ep = [h.epoch for h in history]
    fig, (ax_acc, ax_loss) = plt.subplots(1, 2, figsize=(10, 4))
    has_acc = any(h.val_accuracy is not None for h in history)
    if has_acc:
        ax_acc.plot(ep, [np.nan if h.train_accuracy is None else h.train_accuracy
                         for h in history], "o-", color="C0", label="train accuracy")
        ax_acc.plot(ep, [np.nan if h.val_accuracy is None else h.val_accuracy
                         for h in history], "o-", color="C1", label="validation accuracy")
    ax_acc.plot(ep, [h.train_map50 for h in history], "s--", color="C0", alpha=0.6,
                label="train mAP@0.5")
    ax_acc.plot(ep, [h.val_map50 for h in history], "s--", color="C1", alpha=0.6,
                label="validation mAP@0.5")
    ax_acc.set_title("Model accuracy")
    ax_acc.set_xlabel("epoch")
    ax_acc.set_ylabel("accuracy / mAP")
    ax_acc.set_ylim(0, 1.02)
    ax_acc.grid(alpha=0.3)
    ax_acc.legend(loc="lower right", fontsize=8)
    ax_loss.plot(ep, [h.train_loss for h in history], "o-", color="C0", label="train")
    ax_loss.plot(ep, [h.val_loss for h in history], "o-", color="C1", label="validation")
    ax_loss.set_title("Model loss")
    ax_loss.set_xlabel("epoch")
    ax_loss.set_ylabel("loss (RPN + RoI, cls + box)")
    ax_loss.grid(alpha=0.3)
    ax_loss.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    return _save(fig, path)


def plot_pr_curves(result: MapResult, path: str | Path) -> Path:
    """Precision against recall per class (interpolated envelope), AP in the legend."""
    fig, ax = plt.subplots(figsize=(6, 5))
    for c in result.per_class:
        if not c.n_gt:
            continue
        r = np.concatenate(([0.0], c.recall))
        p = np.concatenate(([1.0], c.precision))
        envelope = np.maximum.accumulate(p[::-1])[::-1]
        ax.step(r, envelope, where="post", label=f"{c.name} (AP {c.ap:.3f})")
    ax.set_title(f"Precision / recall, mAP@{result.iou_threshold:g} = {result.map:.3f}")
    ax.set_xlabel("recall")
    ax.set_ylabel("precision")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower left", fontsize=8)
    fig.tight_layout()
    return _save(fig, path)


def plot_roc(truth: ArrayLike, scores: ArrayLike, auc: float,
             path: str | Path) -> Path:
    """Fig. 4: ROC of the path-blocked decision (score = best in-path detection)."""
    fpr, tpr = roc_curve(truth, scores)
    fpr, tpr = np.append(fpr, 1.0), np.append(tpr, 1.0)
    fig, ax = plt.subplots(figsize=(5, 5))
    ax.plot(fpr, tpr, "-", color="C3", label=f"empiric ROC (area {auc:.3f})")
    ax.plot([0, 1], [0, 1], ":", color="grey", label="chance")
    ax.set_title("Path blocked: ROC")
    ax.set_xlabel("1 - specificity (false-positive rate)")
    ax.set_ylabel("sensitivity (true-positive rate)")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    return _save(fig, path)
