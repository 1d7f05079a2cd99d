"""Output sizes of Caffe layers (paper eq. 5 and 6) and of the VGG16 backbone built from them.

Convolutions round down (eq. 5); pooling rounds up (eq. 6), which is why a 223 px side gives
a 14-cell feature map and not 13. The backbone's layer list lives here, free of torch, so the
network in `vgg.py` and the size arithmetic use one and the same description.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal


def conv_output_size(
    input_size: int, kernel: int, stride: int = 1, pad: int = 0, dilation: int = 1
) -> int:
    """Eq. 5: floor((in + 2 pad - (dilation (k - 1) + 1)) / stride) + 1."""
    _check_positive(input_size=input_size, kernel=kernel, stride=stride, dilation=dilation)
    if pad < 0:
        raise ValueError(f"pad must be >= 0, got {pad}")
    extent = dilation * (kernel - 1) + 1
    if input_size + 2 * pad < extent:
        raise ValueError(
            f"conv kernel extent {extent} larger than padded input {input_size + 2 * pad}"
        )
    return (input_size + 2 * pad - extent) // stride + 1


def pool_output_size(input_size: int, kernel: int, stride: int, pad: int = 0) -> int:
    """Eq. 6: ceil((in + 2 pad - k) / stride) + 1, then Caffe's clip.

    The clip: the last pooling window must start inside the input or its left/top padding,
    never wholly in the right/bottom padding, else one output is dropped. Caffe checks this
    only when pad > 0; PyTorch's `ceil_mode` always does. The two agree except for kernel <
    stride with pad 0, where Caffe would emit a window over nothing; we follow PyTorch.
    """
    _check_positive(input_size=input_size, kernel=kernel, stride=stride)
    if pad < 0:
        raise ValueError(f"pad must be >= 0, got {pad}")
    if input_size + 2 * pad < kernel:
        raise ValueError(f"pool kernel {kernel} larger than padded input {input_size + 2 * pad}")
    out = math.ceil((input_size + 2 * pad - kernel) / stride) + 1
    if (out - 1) * stride >= input_size + pad:
        out -= 1
    return out


def _check_positive(**values: int) -> None:
    for name, value in values.items():
        if value < 1:
            raise ValueError(f"{name} must be >= 1, got {value}")


@dataclass(frozen=True, slots=True)
class LayerSpec:
    """One size-changing (or size-keeping) layer of the backbone."""

    kind: Literal["conv", "pool"]
    name: str
    kernel: int
    stride: int
    pad: int
    #: output channels at width multiplier 1.0 (conv only; 0 for pooling)
    channels: int = 0

    def output_size(self, size: int) -> int:
        """This layer's output side for an input side `size` (eq. 5 or eq. 6)."""
        if self.kind == "conv":
            return conv_output_size(size, self.kernel, self.stride, self.pad)
        return pool_output_size(size, self.kernel, self.stride, self.pad)


def _vgg16_layers() -> tuple[LayerSpec, ...]:
    # VGG16 "D": blocks of (2, 2, 3, 3, 3) 3x3 convs; Faster R-CNN keeps pool1..pool4 and
    # takes features from conv5_3 (stride 16), dropping pool5.
    blocks = ((64, 2), (128, 2), (256, 3), (512, 3), (512, 3))
    layers: list[LayerSpec] = []
    for b, (channels, n) in enumerate(blocks, start=1):
        for i in range(1, n + 1):
            layers.append(LayerSpec("conv", f"conv{b}_{i}", 3, 1, 1, channels))
        if b < len(blocks):
            layers.append(LayerSpec("pool", f"pool{b}", 2, 2, 0))
    return tuple(layers)


#: the backbone from conv1_1 to conv5_3, in order
VGG16_LAYERS: tuple[LayerSpec, ...] = _vgg16_layers()

#: product of the pooling strides: one feature cell per 16 input pixels
VGG16_FEATURE_STRIDE = 16


def vgg16_feature_size(height: int, width: int) -> tuple[int, int]:
    """(H', W') of conv5_3 for an input of (height, width), composing eq. 5/6 layer by layer."""
    h, w = height, width
    for layer in VGG16_LAYERS:
        h, w = layer.output_size(h), layer.output_size(w)
    return h, w
