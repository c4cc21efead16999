"""Local refinement at 1/8 (paper Sec. III-D): 7x7 correlation and a plain CNN."""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F
from torch import Tensor


def local_correlation(feat0: Tensor, feat1: Tensor, radius: int = 3) -> Tensor:
    """Raw dot products of each pixel of ``feat0`` with a (2r+1)^2 window of ``feat1``.

    ``corr[(dy + r) * (2r + 1) + (dx + r), y, x] = sum_c feat0[c, y, x] * feat1[c, y + dy, x + dx]``,
    zero outside the map; no normalisation (as the official model).

    Shape:
        feat0, feat1 ``[B, C, H, W]`` -> ``[B, (2r+1)^2, H, W]``

    Example:
        >>> f = torch.randn(1, 4, 6, 6)
        >>> local_correlation(f, f).shape
        torch.Size([1, 49, 6, 6])
    """
    _, _, h, w = feat0.shape
    k = 2 * radius + 1
    padded = F.pad(feat1, (radius, radius, radius, radius))  # [B, C, H + 2r, W + 2r]
    costs = [
        (feat0 * padded[:, :, dy:dy + h, dx:dx + w]).sum(dim=1)  # [B, H, W]
        for dy in range(k)
        for dx in range(k)
    ]
    return torch.stack(costs, dim=1)


class _ConvLReLU(nn.Module):
    """3x3 conv with bias, then LeakyReLU 0.1."""

    def __init__(self, in_planes: int, out_planes: int) -> None:
        super().__init__()
        self.conv = nn.Conv2d(in_planes, out_planes, 3, stride=1, padding=1)

    def forward(self, x: Tensor) -> Tensor:
        return F.leaky_relu(self.conv(x), 0.1)


class Refine(nn.Module):
    """Predicts a flow correction from the local correlation, image-0 features and the flow.

    Args:
        feature_dim: channels of the 1/8 features.
        radius: correlation radius (3 gives the paper's 7x7 window).
        width: channels of the hidden layers.
        num_layers: number of hidden width-to-width layers.

    Shape:
        feat0, warped_feat1 ``[B, C, h, w]``, flow ``[B, 2, h, w]`` -> delta flow ``[B, 2, h, w]``
    """

    def __init__(self, *, feature_dim: int = 90, radius: int = 3, width: int = 96, num_layers: int = 6) -> None:
        super().__init__()
        self.radius = radius
        in_planes = (2 * radius + 1) ** 2 + feature_dim + 2
        self.conv1 = _ConvLReLU(in_planes, width)
        self.conv_layers = nn.Sequential(*(_ConvLReLU(width, width) for _ in range(num_layers)))
        self.conv2 = _ConvLReLU(width, 64)
        self.conv3 = _ConvLReLU(64, 32)
        self.conv4 = nn.Conv2d(32, 2, 3, stride=1, padding=1)

    def forward(self, feat0: Tensor, warped_feat1: Tensor, flow: Tensor) -> Tensor:
        corr = local_correlation(feat0, warped_feat1, self.radius)  # [B, 49, h, w]
        x = torch.cat((corr, feat0, flow.to(feat0.dtype)), dim=1)  # [B, 141, h, w]
        x = self.conv3(self.conv2(self.conv_layers(self.conv1(x))))
        return self.conv4(x)
