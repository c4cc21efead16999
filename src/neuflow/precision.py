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

import contextlib
import copy
import functools

import torch

from .errors import InputError
from .options import COMPUTE_PRECISIONS, DTYPES, PRECISIONS, ComputePrecision, Precision, check_choice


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
    check_choice("precision", precision, PRECISIONS)
    device = torch.device(device)
    if precision == "auto":
        if device.type == "cuda":
            return "fp16"
        return "bf16" if device.type == "cpu" and cpu_has_native_bf16() else "fp32"
    if precision == "int8":
        raise InputError("precision 'int8' runs on the OpenVINO backend (CPU, post-training quantization): "
                         "pass backend='openvino' (--backend openvino), or use 'bf16' or 'fp32' with PyTorch")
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
    dtype = DTYPES[resolve_precision(precision, device)]
    fast = copy.deepcopy(model).eval().to(device=device, dtype=dtype)
    # the normalisation constants stay float32 buffers; _prepare casts them
    if channels_last:
        fast = fast.to(memory_format=torch.channels_last)
    for p in fast.parameters():
        p.requires_grad_(False)
    return fast


def autocast(precision: ComputePrecision, device: torch.device | str) -> contextlib.AbstractContextManager:
    """Context for running an fp32 model in ``precision``: nothing for fp32, else ``torch.autocast``.

    Used by evaluation, training and the ``eager`` benchmark backend (weights stay float32).
    """
    check_choice("precision", precision, COMPUTE_PRECISIONS)
    if precision == "fp32":
        return contextlib.nullcontext()
    return torch.autocast(device_type=torch.device(device).type, dtype=DTYPES[precision])
