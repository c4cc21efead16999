"""The all-pairs correlation volume and its radius-r lookup (RAFT, used by NeuFlow v2 at 1/16 and 1/8).

Pure functions: no parameters, nothing cached; device and dtype come from the inputs. The volume
is computed once per pair and scale; each refinement iteration looks up a (2r+1)^2 window of it
around the position the current flow points to.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor

from .geometry import coords_grid


def correlation_volume(feat0: Tensor, feat1: Tensor) -> Tensor:
    """Dot products of every pixel of ``feat0`` with every pixel of ``feat1``, over ``sqrt(C)``,
    in float32, arranged as one ``h x w`` map per pixel of image 0 (the lookup's input).

    ``volume[b*h*w + (y*w + x), 0, v, u] = <feat0[b, :, y, x], feat1[b, :, v, u]> / sqrt(C)``

    Shape:
        feat0, feat1 ``[B, C, h, w]`` -> ``[B*h*w, 1, h, w]``

    Example:
        >>> correlation_volume(torch.randn(2, 8, 3, 4), torch.randn(2, 8, 3, 4)).shape
        torch.Size([24, 1, 3, 4])
    """
    b, c, h, w = feat0.shape
    f0 = feat0.float().flatten(2).transpose(1, 2)  # [B, h*w, C]
    f1 = feat1.float().flatten(2)  # [B, C, h*w]
    corr = torch.bmm(f0, f1).div_(math.sqrt(c))  # [B, h*w, h*w]; in place: one volume in memory, not two
    return corr.reshape(b * h * w, 1, h, w)


def lookup_offsets(radius: int, *, device=None) -> Tensor:
    """The window's offsets ``[2r+1, 2r+1, 2]`` in pixels as the official code orders them:
    ``offsets[i, j] = (x: i - r, y: j - r)``, so channel ``i * (2r+1) + j`` of a lookup is the
    sample at ``(x + i - r, y + j - r)`` (the first index moves along x; RAFT's order)."""
    d = torch.arange(-radius, radius + 1, device=device, dtype=torch.float32)  # [2r+1]
    return torch.stack(torch.meshgrid(d, d, indexing="ij"), dim=-1)  # [2r+1, 2r+1, 2]


def lookup_correlation(volume: Tensor, flow: Tensor, radius: int) -> Tensor:
    """Sample each pixel's correlation map of ``volume`` on a (2r+1)^2 window around ``p + flow(p)``.

    Bilinear, zero outside the map, ``align_corners=True``; the coordinates are float32. The
    channel order is that of :func:`lookup_offsets`.

    Shape:
        volume ``[B*h*w, 1, h, w]`` (:func:`correlation_volume`), flow ``[B, 2, h, w]`` (x, y, pixels
        of the h x w grid) -> ``[B, (2r+1)^2, h, w]`` in the volume's dtype

    Example:
        >>> f = torch.randn(1, 8, 5, 6)
        >>> lookup_correlation(correlation_volume(f, f), torch.zeros(1, 2, 5, 6), 4).shape
        torch.Size([1, 81, 5, 6])
    """
    b, _, h, w = flow.shape
    k = 2 * radius + 1
    centre = (coords_grid(b, h, w, device=flow.device) + flow.float()).permute(0, 2, 3, 1)  # [B, h, w, 2]
    coords = centre.reshape(b * h * w, 1, 1, 2) + lookup_offsets(radius, device=flow.device)  # [B*h*w, k, k, 2]
    gx = 2.0 * coords[..., 0] / max(w - 1, 1) - 1.0
    gy = 2.0 * coords[..., 1] / max(h - 1, 1) - 1.0
    grid = torch.stack((gx, gy), dim=-1)  # [B*h*w, k, k, 2]
    sampled = F.grid_sample(volume.float(), grid, mode="bilinear", padding_mode="zeros",
                            align_corners=True)  # [B*h*w, 1, k, k]
    return sampled.reshape(b, h, w, k * k).permute(0, 3, 1, 2).to(volume.dtype)  # [B, k*k, h, w]
