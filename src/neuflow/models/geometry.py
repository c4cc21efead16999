"""Pixel grids, coordinate channels and bilinear warping.

Pure functions. Device and dtype come from the inputs; nothing is cached.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor


def coords_grid(batch: int, height: int, width: int, *, device=None, dtype=torch.float32) -> Tensor:
    """Pixel-coordinate grid.

    Returns:
        ``[B, 2, H, W]`` where channel 0 is the column index (x) and channel 1 the row index (y).
    """
    ys, xs = torch.meshgrid(
        torch.arange(height, device=device, dtype=dtype),
        torch.arange(width, device=device, dtype=dtype),
        indexing="ij",
    )
    return torch.stack((xs, ys), dim=0).unsqueeze(0).expand(batch, 2, height, width)


def append_coordinate_channels(feature: Tensor) -> Tensor:
    """Append the normalised (y, x) position of every cell as two extra channels.

    This is NeuFlow v1's only positional information: row / (h - 1) and
    column / (w - 1), both in [0, 1], y first.

    Shape:
        ``[B, C, h, w] -> [B, C + 2, h, w]``
    """
    b, _, h, w = feature.shape
    ys = torch.arange(h, device=feature.device, dtype=feature.dtype) / max(h - 1, 1)
    xs = torch.arange(w, device=feature.device, dtype=feature.dtype) / max(w - 1, 1)
    pos = torch.stack(
        (ys.view(h, 1).expand(h, w), xs.view(1, w).expand(h, w)), dim=0
    )  # [2, h, w]
    return torch.cat((feature, pos.unsqueeze(0).expand(b, 2, h, w)), dim=1)


def bilinear_warp(feature: Tensor, flow: Tensor) -> Tensor:
    """Sample ``feature`` at ``p + flow(p)`` for every pixel ``p``.

    Bilinear, zero outside the map, ``align_corners=True`` (as the official
    code). The sampling grid is always built in float32: in bf16 a normalised
    coordinate would carry an error of about one cell.

    Shape:
        feature ``[B, C, H, W]``, flow ``[B, 2, H, W]`` (x, y in pixels) -> ``[B, C, H, W]``
    """
    b, _, h, w = feature.shape
    grid = coords_grid(b, h, w, device=flow.device, dtype=torch.float32) + flow.float()  # [B, 2, H, W]
    gx = 2.0 * grid[:, 0] / max(w - 1, 1) - 1.0
    gy = 2.0 * grid[:, 1] / max(h - 1, 1) - 1.0
    grid = torch.stack((gx, gy), dim=-1)  # [B, H, W, 2]
    if feature.dtype in (torch.float16, torch.bfloat16):
        return F.grid_sample(feature.float(), grid, mode="bilinear", padding_mode="zeros",
                             align_corners=True).to(feature.dtype)
    return F.grid_sample(feature, grid.to(feature.dtype), mode="bilinear", padding_mode="zeros",
                         align_corners=True)
