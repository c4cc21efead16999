"""The official NeuFlow v1 training loss (``loss.py`` of the reference code, spec section 7.1)."""

from __future__ import annotations

from typing import Sequence

import torch
from torch import Tensor

from ..errors import InputError


def flow_loss(preds: Sequence[Tensor], flow_gt: Tensor, valid: Tensor, *, weights: Sequence[float] = (0.2, 1.0),
              max_flow: float = 400.0) -> tuple[Tensor, dict[str, float]]:
    """Weighted L1 over the model's train-mode outputs, exactly as the official code.

    For each prediction ``i``: ``mean(valid * |pred_i - gt|)`` over **all** ``B*2*H*W`` elements
    (invalid pixels count in the denominator), weighted by ``weights[i]`` and summed.
    ``valid = (valid >= 0.5) & (|gt| < max_flow)`` with ``|gt|`` the per-pixel flow magnitude.

    Args:
        preds: ``[bilinear-upsampled 1/8 flow, convex flow]``, each ``[B, 2, H, W]``.
        flow_gt: ``[B, 2, H, W]``.
        valid: ``[B, H, W]`` (any values; >= 0.5 means valid).

    Returns:
        ``(loss, metrics)``: the scalar loss (float32, differentiable) and plain floats
        ``epe`` (end-point error of the last prediction over valid pixels, as the official log),
        ``mag`` (mean GT magnitude over valid pixels) and ``valid`` (fraction of valid pixels).

    Example:
        >>> gt = torch.zeros(1, 2, 8, 8); valid = torch.ones(1, 8, 8)
        >>> loss, m = flow_loss([gt + 1, gt + 2], gt, valid)
        >>> round(float(loss), 4)  # 0.2 * 1 + 1.0 * 2
        2.2
    """
    if len(preds) != len(weights):
        raise InputError(f"flow_loss got {len(preds)} predictions but {len(weights)} weights; the model in train "
                         f"mode returns [bilinear 1/8 flow, convex flow]")
    if flow_gt.dim() != 4 or flow_gt.shape[1] != 2:
        raise InputError(f"flow_gt must be [B, 2, H, W], got {list(flow_gt.shape)}")
    if valid.shape != (flow_gt.shape[0], *flow_gt.shape[2:]):
        raise InputError(f"valid must be [B, H, W] = {[flow_gt.shape[0], *flow_gt.shape[2:]]}, got {list(valid.shape)}")
    flow_gt = flow_gt.float()
    mag = torch.sum(flow_gt ** 2, dim=1).sqrt()  # [B, H, W]
    mask = (valid >= 0.5) & (mag < max_flow)  # [B, H, W]
    mask_f = mask[:, None].float()  # [B, 1, H, W]
    loss = flow_gt.new_zeros(())
    for weight, pred in zip(weights, preds):
        if pred.shape != flow_gt.shape:
            raise InputError(f"prediction {list(pred.shape)} and flow_gt {list(flow_gt.shape)} differ in shape")
        loss = loss + weight * (mask_f * (pred.float() - flow_gt).abs()).mean()
    with torch.no_grad():
        epe = torch.sum((preds[-1].float() - flow_gt) ** 2, dim=1).sqrt()[mask]
        metrics = {"epe": float(epe.mean()) if epe.numel() else float("nan"),
                   "mag": float(mag[mask].mean()) if epe.numel() else float("nan"),
                   "valid": float(mask.float().mean())}
    return loss, metrics
