"""Shallow multi-scale CNN backbone (paper Fig. 4).

The image pyramid 1/1, 1/2, 1/4, 1/8 is encoded by four single-conv blocks that
all land on the 1/8 grid; their concatenation is fused into one 1/8 feature,
which is downsampled and fused with an encoding of the 1/16 image.
"""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F
from torch import Tensor

from .geometry import append_coordinate_channels


class ConvBlock(nn.Module):
    """``BN(a + lrelu(conv3x3(a)))`` with ``a = lrelu(conv_k(x))``; BN has no affine part.

    Shape:
        ``[B, in, H, W] -> [B, out, (H + 2p - k) / s + 1, ...]``
    """

    def __init__(self, in_planes: int, out_planes: int, *, kernel_size: int, stride: int, padding: int,
                 negative_slope: float = 0.1) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(in_planes, out_planes, kernel_size, stride=stride, padding=padding, bias=False)
        self.conv2 = nn.Conv2d(out_planes, out_planes, 3, stride=1, padding=1, bias=False)
        self.norm = nn.BatchNorm2d(out_planes, eps=1e-6, affine=False)
        self.negative_slope = negative_slope

    def forward(self, x: Tensor) -> Tensor:
        a = F.leaky_relu(self.conv1(x), self.negative_slope)
        b = F.leaky_relu(self.conv2(a), self.negative_slope)
        return self.norm(a + b)


class DownDimBlock(nn.Module):
    """LeakyReLU then a 1x1 :class:`ConvBlock`: fuses concatenated feature maps."""

    def __init__(self, in_planes: int, out_planes: int, *, negative_slope: float = 0.1) -> None:
        super().__init__()
        self.conv_block = ConvBlock(in_planes, out_planes, kernel_size=1, stride=1, padding=0,
                                    negative_slope=negative_slope)
        self.negative_slope = negative_slope

    def forward(self, x: Tensor) -> Tensor:
        return self.conv_block(F.leaky_relu(x, self.negative_slope))


class Backbone(nn.Module):
    """Features at 1/8 and 1/16 with two normalised coordinate channels appended.

    Args:
        feature_dim: width of both feature maps before the coordinate channels.

    Shape:
        image ``[B, 3, H, W]`` (normalised, H and W multiples of 16) ->
        ``([B, C + 2, H/8, W/8], [B, C + 2, H/16, W/16])``
    """

    def __init__(self, *, feature_dim: int = 90) -> None:
        super().__init__()
        c = feature_dim
        self.block1_1 = ConvBlock(3, c, kernel_size=8, stride=8, padding=0)  # 1/1 image -> 1/8
        self.block1_2 = ConvBlock(3, c, kernel_size=8, stride=4, padding=2)  # 1/2 image -> 1/8
        self.block1_3 = ConvBlock(3, c, kernel_size=8, stride=2, padding=3)  # 1/4 image -> 1/8
        self.block1_4 = ConvBlock(3, c, kernel_size=7, stride=1, padding=3)  # 1/8 image -> 1/8
        self.block1_dd = DownDimBlock(4 * c, c)
        self.block1_ds = ConvBlock(c, c, kernel_size=2, stride=2, padding=0)  # 1/8 feature -> 1/16
        self.block2 = ConvBlock(3, c, kernel_size=7, stride=1, padding=3)  # 1/16 image -> 1/16
        self.block2_dd = DownDimBlock(2 * c, c)

    def forward(self, img: Tensor) -> tuple[Tensor, Tensor]:
        # image pyramid 1/1 .. 1/16, computed in float32 and cast for the convolutions
        pyramid = [img.float()]
        for _ in range(4):
            pyramid.append(half_size(pyramid[-1]))
        img1, img2, img4, img8, img16 = (as_conv_input(x, self.block1_1.conv1) for x in pyramid)

        x1_1 = self.block1_1(img1)
        x1_2 = self.block1_2(img2)
        x1_3 = self.block1_3(img4)
        x1_4 = self.block1_4(img8)
        x_s8 = self.block1_dd(torch.cat((x1_1, x1_2, x1_3, x1_4), dim=1))  # [B, C, H/8, W/8]

        x_s16 = self.block2(img16)
        x_s16 = self.block2_dd(torch.cat((self.block1_ds(x_s8), x_s16), dim=1))  # [B, C, H/16, W/16]

        return append_coordinate_channels(x_s8), append_coordinate_channels(x_s16)


def half_size(img: Tensor) -> Tensor:
    """2x2 average pooling (``F.avg_pool2d(img, 2, 2)``, which floors odd sides).

    For even sides it is written as four strided slices, several times faster on CPU than
    ``avg_pool2d`` for 3-channel images.

    Shape:
        ``[B, C, H, W] -> [B, C, H // 2, W // 2]``
    """
    h, w = img.shape[-2:]
    if h % 2 or w % 2:
        return F.avg_pool2d(img, 2, 2)
    return (img[..., ::2, ::2] + img[..., 1::2, ::2] + img[..., ::2, 1::2] + img[..., 1::2, 1::2]) * 0.25


def as_conv_input(x: Tensor, conv: nn.Conv2d) -> Tensor:
    """``x`` in the dtype and memory layout of ``conv``'s weights (a no-op for a float32 model)."""
    weight = conv.weight
    x = x.to(weight.dtype)
    if weight.is_contiguous(memory_format=torch.channels_last) and not weight.is_contiguous():
        x = x.contiguous(memory_format=torch.channels_last)
    return x
