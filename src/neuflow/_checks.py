"""Checks at the public boundary. Each raises :class:`~neuflow.errors.InputError`
with a message that says what was expected and what arrived."""

from __future__ import annotations

import torch
from torch import Tensor

from .errors import InputError

#: Smallest image side the model accepts (before padding to a multiple of 16).
MIN_SIDE = 32


def check_image_pair(img0: object, img1: object, *, min_side: int = MIN_SIDE) -> None:
    """Check a model input pair: float tensors ``[B, 3, H, W]``, same shape, finite, large enough."""
    for name, img in (("img0", img0), ("img1", img1)):
        if not isinstance(img, Tensor):
            raise InputError(f"{name} must be a torch.Tensor of shape [B, 3, H, W], got {type(img).__name__}")
        if img.dim() != 4:
            raise InputError(f"{name} must have shape [B, 3, H, W] (4 dimensions), got shape {list(img.shape)}")
        if img.shape[1] != 3:
            raise InputError(f"{name} must have 3 (RGB) channels in dim 1, shape [B, 3, H, W]; "
                             f"got {img.shape[1]} channels (shape {list(img.shape)})")
        if img.numel() == 0:
            raise InputError(f"{name} is empty (shape {list(img.shape)})")
        if not img.is_floating_point():
            raise InputError(f"{name} must be a floating-point tensor with values 0..255, got dtype {img.dtype}; "
                             "convert with img.float()")
    assert isinstance(img0, Tensor) and isinstance(img1, Tensor)
    if img0.shape != img1.shape:
        raise InputError(f"img0 and img1 must have the same shape, got {list(img0.shape)} and {list(img1.shape)}")
    h, w = img0.shape[-2:]
    if h < min_side or w < min_side:
        raise InputError(f"images must be at least {min_side}x{min_side} pixels (H x W), got {h}x{w}")
    for name, img in (("img0", img0), ("img1", img1)):
        # One reduction instead of an elementwise test: NaN and inf propagate into the sum
        # (pixel values 0..255 cannot overflow it).
        if not bool(torch.isfinite(img.sum(dtype=torch.float32))):
            raise InputError(f"{name} contains NaN or infinite values")
