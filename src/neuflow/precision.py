"""Inference precision and memory layout: the fast paths of the model.

``prepare_for_inference`` returns a copy of a model set up for one device and precision:

* ``"fp32"``: float32 weights. Exact (within 1e-4 px of the reference model).
* ``"bf16"``: bfloat16 weights and activations; the flows themselves, global matching, flow
  self-attention, the warp's sampling grid and the convex combination stay in float32. On CPUs
  with AMX (Intel Sapphire Rapids and newer) this runs the convolutions on the matrix units.
* ``"fp16"``: float16 weights, for CUDA GPUs.
* ``"auto"``: the fastest measured choice for the device: ``"bf16"`` on CPUs that support
  bfloat16 natively (AMX or AVX512-BF16), ``"fp32"`` on other CPUs, ``"fp16"`` on CUDA.

On every device the convolutions use the channels-last layout, which oneDNN (CPU) and cuDNN
(tensor cores) run faster; the numbers are the same.
"""

from __future__ import annotations

import copy
import functools
from typing import Literal

import torch

from .errors import InputError

Precision = Literal["auto", "fp32", "bf16", "fp16"]
PRECISIONS = ("auto", "fp32", "bf16", "fp16")
_DTYPES = {"fp32": torch.float32, "bf16": torch.bfloat16, "fp16": torch.float16}


@functools.lru_cache(maxsize=None)
def cpu_has_native_bf16() -> bool:
    """True if this CPU computes bfloat16 natively (AMX-BF16 or AVX512-BF16)."""
    try:
        with open("/proc/cpuinfo", encoding="ascii", errors="replace") as fh:
            flags = next((line for line in fh if line.startswith("flags")), "")
    except OSError:
        return False
    return any(f in flags.split() for f in ("amx_bf16", "avx512_bf16"))


def resolve_precision(precision: str, device: str | torch.device) -> str:
    """Turn ``"auto"`` into a concrete precision for ``device``; check the name."""
    if precision not in PRECISIONS:
        raise InputError(f"precision must be one of {', '.join(PRECISIONS)}, got {precision!r}")
    device = torch.device(device)
    if precision == "auto":
        if device.type == "cuda":
            return "fp16"
        return "bf16" if device.type == "cpu" and cpu_has_native_bf16() else "fp32"
    if precision == "fp16" and device.type == "cpu":
        raise InputError("precision 'fp16' needs a CUDA device; on CPU use 'bf16' or 'fp32'")
    return precision


def resolve_device(device: str | torch.device | None) -> torch.device:
    """``None`` -> CUDA if available, else CPU; a CUDA request without a GPU is an error."""
    if device is None:
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        device = torch.device(device)
    except RuntimeError as exc:
        raise InputError(f"unknown device {device!r}: expected 'cpu', 'cuda' or 'cuda:N'") from exc
    if device.type == "cuda" and not torch.cuda.is_available():
        raise InputError(f"device {str(device)!r} requested but no CUDA GPU is available; use --device cpu")
    return device


def prepare_for_inference(model: torch.nn.Module, *, precision: Precision = "auto",
                          device: str | torch.device | None = None, channels_last: bool = True) -> torch.nn.Module:
    """A copy of ``model`` in eval mode on ``device``, with weights in ``precision``.

    The model's inputs stay float RGB 0..255 in any float dtype; outputs are float32 flows.

    Example:
        >>> fast = prepare_for_inference(NeuFlow(), precision="bf16", device="cpu")  # doctest: +SKIP
    """
    device = resolve_device(device)
    dtype = _DTYPES[resolve_precision(precision, device)]
    fast = copy.deepcopy(model).eval().to(device=device, dtype=dtype)
    # the normalisation constants stay float32 buffers; _prepare casts them
    if channels_last:
        fast = fast.to(memory_format=torch.channels_last)
    for p in fast.parameters():
        p.requires_grad_(False)
    return fast
