"""Paper eq. 5/6 (Caffe output sizes) against what the built PyTorch network really produces."""

from __future__ import annotations

import math

import pytest
import torch
from torch import nn

from alpha_n_daemon.detection.caffe_sizes import (
    VGG16_LAYERS,
    conv_output_size,
    pool_output_size,
    vgg16_feature_size,
)
from alpha_n_daemon.detection.vgg import VGG16Backbone, scaled_width

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_eq5_hand_values() -> None:
    # floor((224 + 2 - 3) / 1) + 1 = 224: VGG's 3x3 pad-1 conv keeps the size
    assert conv_output_size(224, 3, 1, 1) == 224
    # floor((227 - 11) / 4) + 1 = 55: AlexNet conv1
    assert conv_output_size(227, 11, 4, 0) == 55
    # dilation 2 makes a 3x3 kernel span 5: floor((10 - 5) / 1) + 1 = 6
    assert conv_output_size(10, 3, 1, 0, dilation=2) == 6
    # floor((8 - 3) / 2) + 1 = 3 (floor drops the half step)
    assert conv_output_size(8, 3, 2) == 3


def test_eq6_hand_values() -> None:
    # ceil((223 - 2) / 2) + 1 = 112, where floor would give 111
    assert pool_output_size(223, 2, 2) == 112
    assert pool_output_size(224, 2, 2) == 112
    # ceil((13 - 3) / 2) + 1 = 6 (AlexNet pool)
    assert pool_output_size(13, 3, 2) == 6
    # the clip: ceil((5 + 2 - 2) / 2) + 1 = 4, but the 4th window would start at padded
    # position 6 >= 5 + 1, wholly in the right padding, so 3
    assert pool_output_size(5, 2, 2, pad=1) == 3


@pytest.mark.parametrize("size", range(1, 40))
@pytest.mark.parametrize(
    ("kernel", "stride", "pad"), [(3, 1, 1), (3, 2, 1), (5, 2, 2), (7, 3, 0), (3, 1, 0)]
)
def test_conv_formula_matches_torch(size: int, kernel: int, stride: int, pad: int) -> None:
    conv = nn.Conv2d(1, 1, kernel, stride=stride, padding=pad, bias=False)
    if size + 2 * pad < kernel:
        with pytest.raises(ValueError):
            conv_output_size(size, kernel, stride, pad)
        return
    with torch.no_grad():
        out = conv(torch.zeros(1, 1, size, size))
    assert conv_output_size(size, kernel, stride, pad) == out.shape[-1]


@pytest.mark.parametrize("size", range(2, 40))
@pytest.mark.parametrize(
    ("kernel", "stride", "pad"), [(2, 2, 0), (3, 2, 0), (3, 2, 1), (2, 2, 1), (3, 3, 1), (5, 3, 2)]
)
def test_pool_formula_matches_torch_ceil_mode(
    size: int, kernel: int, stride: int, pad: int
) -> None:
    pool = nn.MaxPool2d(kernel, stride=stride, padding=pad, ceil_mode=True)
    if size + 2 * pad < kernel:
        with pytest.raises(ValueError):
            pool_output_size(size, kernel, stride, pad)
        return
    out = pool(torch.zeros(1, 1, size, size))
    assert pool_output_size(size, kernel, stride, pad) == out.shape[-1]


def test_pool_is_ceil_not_floor_for_odd_sizes() -> None:
    # guard against someone "fixing" eq. 6 to floor: the two differ for every odd size
    for size in range(3, 60, 2):
        floor_size = (size - 2) // 2 + 1
        assert pool_output_size(size, 2, 2) == floor_size + 1 == math.ceil(size / 2)


def test_layer_list_is_vgg16() -> None:
    convs = [layer for layer in VGG16_LAYERS if layer.kind == "conv"]
    pools = [layer for layer in VGG16_LAYERS if layer.kind == "pool"]
    assert len(convs) == 13 and len(pools) == 4
    assert convs[-1].name == "conv5_3"
    assert [c.channels for c in convs] == [64] * 2 + [128] * 2 + [256] * 3 + [512] * 6


@pytest.mark.parametrize("hw", [(600, 1000), (223, 301), (224, 298), (17, 17), (37, 45), (129, 97)])
def test_every_layer_size_matches_the_built_network(hw: tuple[int, int]) -> None:
    backbone = VGG16Backbone(width_multiplier=0.125).eval()
    seen: dict[str, tuple[int, int]] = {}
    for name, module in backbone.body.named_children():
        if name.startswith(("conv", "pool")):
            module.register_forward_hook(
                lambda _m, _i, out, name=name: seen.__setitem__(name, tuple(out.shape[-2:]))
            )
    with torch.inference_mode():
        feat = backbone(torch.zeros(1, 3, *hw))
    h, w = hw
    for layer in VGG16_LAYERS:
        h, w = layer.output_size(h), layer.output_size(w)
        assert seen[layer.name] == (h, w), layer.name
    assert tuple(feat.shape[-2:]) == vgg16_feature_size(*hw) == (h, w)


def test_feature_size_is_ceil_of_sixteenth() -> None:
    # four ceil-mode 2x2 pools compose to ceil(n / 16)
    for n in (16, 17, 31, 32, 33, 223, 224, 600, 1000):
        assert vgg16_feature_size(n, n) == (math.ceil(n / 16),) * 2


def test_width_multiplier_channels() -> None:
    assert VGG16Backbone(1.0).out_channels == 512
    assert VGG16Backbone(0.25).out_channels == 128
    assert scaled_width(64, 0.125) == 8
    assert scaled_width(64, 0.01) == 8  # floor of 8 channels
    assert scaled_width(512, 0.3) == 152  # 153.6 -> nearest multiple of 8
    with pytest.raises(ValueError, match="width_multiplier"):
        scaled_width(64, 0.0)
