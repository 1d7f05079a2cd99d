"""Object detection module (paper §5): Faster R-CNN with a VGG16 backbone, in PyTorch.

This package is the inference side, what the robot runs: the model (`model`) and its parts
(`anchors`, `rpn`, `head`, `roi_pool`, `boxes`, `losses`, the `vgg` backbone and its
`caffe_sizes` rules), the `camera_model`, the `live_detector`, the `[detector]` `config`,
the class vocabulary (`classes`) and torch's thread count (`threads`). The synthetic scene
generator, the dataset readers, training, evaluation and plots are in `training/`, which
nothing here imports (tests/test_detection_import_graph.py).

Exports are resolved lazily (PEP 562) so that importing a torch-free submodule of this
package, or just the config, does not pay for importing torch.
"""

from __future__ import annotations

import importlib
from typing import Any

from alpha_n_daemon.detection.config import DetectorConfig

_LAZY = {
    "FasterRCNN": "alpha_n_daemon.detection.model",
    "Detections": "alpha_n_daemon.detection.model",
    "preprocess": "alpha_n_daemon.detection.model",
    "boxes_to_original": "alpha_n_daemon.detection.model",
    "save_checkpoint": "alpha_n_daemon.detection.model",
    "load_checkpoint": "alpha_n_daemon.detection.model",
    "load_model": "alpha_n_daemon.detection.model",
    "build_model": "alpha_n_daemon.detection.model",
    "set_torch_threads": "alpha_n_daemon.detection.threads",
}

__all__ = ["DetectorConfig", *_LAZY]


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(module), name)
