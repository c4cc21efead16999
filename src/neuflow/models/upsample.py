"""Convex upsampling of the 1/8 flow to full resolution (RAFT, used by NeuFlow Sec. III-E)."""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F
from torch import Tensor


def convex_upsample(flow: Tensor, mask: Tensor, factor: int) -> Tensor:
    """Each full-resolution flow vector is a convex combination of the 3x3 coarse
    neighbours of its cell, with weights ``softmax(mask)``.

    Shape:
        flow ``[B, 2, h, w]`` (coarse pixels), mask ``[B, 9 * f * f, h, w]`` ->
        ``[B, 2, f*h, f*w]`` (full-resolution pixels)
    """
    b, _, h, w = flow.shape
    f = factor
    if mask.is_contiguous(memory_format=torch.channels_last) and not mask.is_contiguous():
        return _convex_upsample_channels_last(flow, mask, factor)
    weights = torch.softmax(mask.float().view(b, 1, 9, f, f, h, w), dim=2)  # [B, 1, 9, f, f, h, w]
    neighbours = F.unfold(f * flow.float(), [3, 3], padding=1).view(b, 2, 9, 1, 1, h, w)
    up = (weights * neighbours).sum(dim=2)  # [B, 2, f, f, h, w]
    return up.permute(0, 1, 4, 2, 5, 3).reshape(b, 2, f * h, f * w)


def _convex_upsample_channels_last(flow: Tensor, mask: Tensor, factor: int) -> Tensor:
    """:func:`convex_upsample` for a channels-last mask: the 9 x f*f weights of a cell are contiguous,
    so the combination is one small matrix product per cell (about twice as fast in that layout)."""
    b, _, h, w = flow.shape
    f = factor
    weights = torch.softmax(mask.permute(0, 2, 3, 1).float().reshape(b, h, w, 9, f * f), dim=3)  # [B, h, w, 9, f*f]
    neighbours = F.unfold(f * flow.float(), [3, 3], padding=1).view(b, 2, 9, h, w).permute(0, 3, 4, 2, 1)
    up = torch.einsum("bhwkp,bhwkc->bhwpc", weights, neighbours.contiguous())  # [B, h, w, f*f, 2]
    return up.reshape(b, h, w, f, f, 2).permute(0, 5, 1, 3, 2, 4).reshape(b, 2, f * h, f * w)


class ConvexUpsampler(nn.Module):
    """Predicts the convex-combination weights from the flow and image-0 features.

    Shape:
        feature ``[B, C, h, w]``, flow ``[B, 2, h, w]`` -> ``[B, 2, f*h, f*w]``
    """

    def __init__(self, *, feature_dim: int = 90, factor: int = 8) -> None:
        super().__init__()
        self.factor = factor
        self.conv1 = nn.Conv2d(2 + feature_dim, 256, 3, padding=1)
        self.conv2 = nn.Conv2d(256, 512, 3, padding=1)
        self.conv3 = nn.Conv2d(512, factor * factor * 9, 1)

    def forward(self, feature: Tensor, flow: Tensor) -> Tensor:
        x = torch.cat((flow.to(feature.dtype), feature), dim=1)  # flow first, as the official model
        mask = self.conv3(F.relu(self.conv2(F.relu(self.conv1(x)))))
        return convex_upsample(flow, mask, self.factor)
