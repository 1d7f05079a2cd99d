"""VGG16 backbone (conv1_1 .. conv5_3) as Faster R-CNN uses it: features at stride 16.

Plain conv + ReLU as in the reference design (no BatchNorm), built from
`caffe_sizes.VGG16_LAYERS` so the size arithmetic and the network cannot drift apart.
`batch_norm=True` puts a BatchNorm after every conv (the VGG16-BN variant): the paper starts
from ImageNet weights, which are not available here, and a narrow plain VGG16 trained from
scratch on two CPU cores does not converge in the time we have; BN does. At inference it is
a per-channel affine (foldable into the conv), so it costs the Pi almost nothing.
Max-pooling uses `ceil_mode=True`, which is Caffe's rounding (eq. 6). Channel widths are
scaled by `width_multiplier` for the Raspberry Pi; 1.0 is the paper's 64..512.
"""

from __future__ import annotations

import copy
from collections import OrderedDict

import torch
from torch import Tensor, nn

from alpha_n_daemon.detection.caffe_sizes import VGG16_FEATURE_STRIDE, VGG16_LAYERS


def scaled_width(channels: int, width_multiplier: float) -> int:
    """channels x multiplier, rounded to a multiple of 8 (SIMD-friendly), at least 8."""
    if width_multiplier <= 0:
        raise ValueError(f"width_multiplier must be > 0, got {width_multiplier}")
    return max(8, int(round(channels * width_multiplier / 8.0)) * 8)


class VGG16Backbone(nn.Module):
    """[N, 3, H, W] image -> [N, C, H', W'] conv5_3 features (after ReLU), H' ~ H / 16."""

    stride: int = VGG16_FEATURE_STRIDE

    def __init__(self, width_multiplier: float = 1.0, batch_norm: bool = False):
        super().__init__()
        layers: OrderedDict[str, nn.Module] = OrderedDict()
        in_ch = 3
        for spec in VGG16_LAYERS:
            if spec.kind == "conv":
                out_ch = scaled_width(spec.channels, width_multiplier)
                layers[spec.name] = nn.Conv2d(
                    in_ch, out_ch, spec.kernel, stride=spec.stride, padding=spec.pad,
                    bias=not batch_norm,  # BN's shift makes a conv bias redundant
                )
                if batch_norm:
                    layers["bn" + spec.name[4:]] = nn.BatchNorm2d(out_ch)
                layers["relu" + spec.name[4:]] = nn.ReLU(inplace=True)
                in_ch = out_ch
            else:
                layers[spec.name] = nn.MaxPool2d(
                    spec.kernel, stride=spec.stride, padding=spec.pad, ceil_mode=True
                )
        self.body = nn.Sequential(layers)
        self.out_channels = in_ch
        self._init_weights()

    def _init_weights(self) -> None:
        # Without BatchNorm and without ImageNet weights, Kaiming (fan_out, ReLU) keeps the
        # activations' scale roughly constant through 13 layers, so training from scratch
        # does not start with vanishing features.
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
                if m.bias is not None:
                    nn.init.zeros_(m.bias)

    def forward(self, images: Tensor) -> Tensor:
        return self.body(images)

    def inference_copy(self) -> nn.Sequential:
        """A copy for inference that computes the same function (to float rounding), faster
        on a CPU: each BatchNorm (its running statistics, as in eval mode) folded into the
        convolution before it (w' = w g / sqrt(var + eps), b' = (b - mean) g / sqrt(var +
        eps) + beta: one layer and one pass over the activations fewer per conv), and every
        weight in channels-last memory format, so oneDNN's convolutions and the max-pools run
        on NHWC activations without reordering them at each layer. Feed it a channels-last
        image (`x.contiguous(memory_format=torch.channels_last)`); its output is
        channels-last too. It shares no storage with this module: rebuild it after the
        weights change (FasterRCNN does, see `FasterRCNN.inference_backbone`)."""
        layers: list[nn.Module] = []
        modules = list(self.body.children())
        with torch.no_grad():
            for i, m in enumerate(modules):
                if isinstance(m, nn.BatchNorm2d):
                    continue  # folded into the conv before it
                if isinstance(m, nn.Conv2d):
                    nxt = modules[i + 1] if i + 1 < len(modules) else None
                    layers.append(_folded_conv(m, nxt if isinstance(nxt, nn.BatchNorm2d)
                                               else None))
                elif isinstance(m, nn.ReLU):
                    layers.append(nn.ReLU(inplace=True))
                else:
                    layers.append(m)
        return nn.Sequential(*layers).eval().requires_grad_(False)


def _folded_conv(conv: nn.Conv2d, bn: nn.BatchNorm2d | None) -> nn.Conv2d:
    """A new Conv2d with a bias computing bn(conv(x)) in BN's eval mode (conv alone if no
    BN), in float32 arithmetic from the float64 fold of the parameters."""
    weight = conv.weight.detach().double()
    bias = (conv.bias.detach().double() if conv.bias is not None
            else torch.zeros(conv.out_channels, dtype=torch.float64, device=weight.device))
    if bn is not None:
        assert bn.running_mean is not None and bn.running_var is not None
        gamma = (bn.weight.detach().double() if bn.weight is not None
                 else torch.ones_like(bias))
        beta = bn.bias.detach().double() if bn.bias is not None else torch.zeros_like(bias)
        scale = gamma / torch.sqrt(bn.running_var.double() + bn.eps)
        weight = weight * scale[:, None, None, None]
        bias = (bias - bn.running_mean.double()) * scale + beta
    out = copy.deepcopy(conv)  # same kernel, stride, padding, ...; then the folded weights
    dtype = conv.weight.dtype
    out.weight = nn.Parameter(weight.to(dtype).contiguous(memory_format=torch.channels_last),
                              requires_grad=False)
    out.bias = nn.Parameter(bias.to(dtype), requires_grad=False)
    return out
