"""Checks on an untrusted ``torch.save`` file, around ``torch.load(weights_only=True)``.

Used by every loader (:func:`neuflow.hub.checkpoint.read_checkpoint`) and by the download check of
``neuflow weights fetch`` (:mod:`neuflow.hub.registry`), so that a file the fetch accepts is one
every load accepts:

* :func:`check_archive`, before loading: the sizes a zip checkpoint's entries declare, at most
  :data:`MAX_INFLATION` times the file's size (``torch.save`` stores them uncompressed, so a
  deflated entry is a decompression bomb);
* :func:`check_tensors`, right after loading and before any value is read: every tensor in the
  file (state dicts, optimizer state, RNG states...) a plain strided CPU-readable tensor whose
  elements fit in its storage without overlapping (a stride-0 ``zeros(1).expand(40000, 40000)``
  is 1.6 billion elements over 4 bytes: reading it would materialise gigabytes), not meta,
  sparse, quantised, nested or complex; so every later value check costs at most the file's size;
* :func:`check_state`: every state-dict value a tensor, every floating-point weight finite in
  float32 (the model's dtype: a float64 1e300 becomes inf there), BatchNorm running variances >= 0.

A safetensors file (the Hugging Face Hub's format: a JSON header of names, dtypes, shapes and byte
ranges, then the raw data, nothing executable) is read by :func:`read_safetensors` instead of
``torch.load``; the ``safetensors`` package checks that every range lies in the file and that the
ranges do not overlap, and the same :func:`check_tensors` / :func:`check_state` follow.
"""

from __future__ import annotations

import zipfile
from pathlib import Path
from typing import Any, Mapping

import torch

from ..core.bounded import short_repr
from ..core.errors import CheckpointError

#: Most a zip checkpoint's entries may declare, uncompressed, relative to the file's size.
MAX_INFLATION = 4


def check_archive(path: Path) -> None:
    """Refuse a zip checkpoint whose entries declare more than :data:`MAX_INFLATION` x its size."""
    try:
        if not zipfile.is_zipfile(path):
            return  # the legacy format, or not a checkpoint: torch.load says which
        with zipfile.ZipFile(path) as archive:
            infos = archive.infolist()
    except (OSError, zipfile.BadZipFile, ValueError, EOFError):
        return  # torch.load reports the damage
    size = path.stat().st_size
    declared = sum(info.file_size for info in infos)
    if declared > MAX_INFLATION * size + (1 << 20):
        packed = sum(info.compress_type != zipfile.ZIP_STORED for info in infos)
        raise CheckpointError(f"{path}: its zip entries declare {declared} bytes uncompressed, more than "
                              f"{MAX_INFLATION}x the file's {size} bytes ({packed} of {len(infos)} entries "
                              "compressed; torch.save stores them uncompressed): refused before loading")


def is_safetensors(path: Path) -> bool:
    """True for a file laid out as safetensors: an 8-byte little-endian header length that fits in
    the file, then a JSON object (``{``). A zip checkpoint starts with ``PK``, a legacy one with a
    pickle opcode."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(9)
        size = path.stat().st_size
    except OSError:
        return False
    return len(head) == 9 and head[8:9] == b"{" and 8 + int.from_bytes(head[:8], "little") <= size


def read_safetensors(path: Path) -> dict[str, torch.Tensor]:
    """The tensors of a safetensors file, on the CPU (:func:`is_safetensors`).

    Raises:
        CheckpointError: the ``safetensors`` package is not installed, or the file is damaged.
    """
    try:
        from safetensors.torch import load_file
    except ImportError as exc:
        raise CheckpointError(f"{path} is a safetensors file: reading it needs the safetensors package "
                              "(pip install safetensors, or pip install 'neuflow[hub]')") from exc
    try:
        return load_file(str(path), device="cpu")
    except Exception as exc:  # safetensors raises its own SafetensorError, and OSError / ValueError
        reason = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise CheckpointError(f"{path} is not a readable safetensors file: {reason[:300]}") from exc


def check_tensors(obj: Any, path: Path | str) -> None:
    """Refuse any tensor in ``obj`` (a loaded file: dicts, lists and tuples of tensors and plain
    values) that is not a strided, non-overlapping tensor within its storage, or that is meta,
    sparse, quantised, nested or complex. Reads no tensor values. Shared containers are visited once."""
    seen: set[int] = set()
    stack: list[tuple[Any, str]] = [(obj, "")]
    while stack:
        node, where = stack.pop()
        if id(node) in seen:
            continue
        seen.add(id(node))
        if isinstance(node, torch.Tensor):
            problem = _tensor_problem(node)
            if problem:
                raise CheckpointError(f"{path}: tensor {where or '(the whole file)'} {problem}: refused before "
                                      "reading its values (a NeuFlow checkpoint holds plain dense tensors)")
        elif isinstance(node, Mapping):
            stack.extend((v, f"{where}[{short_repr(k)}]" if where else str(k)[:60]) for k, v in node.items())
        elif isinstance(node, (list, tuple)):
            stack.extend((v, f"{where}[{i}]") for i, v in enumerate(node))


def _tensor_problem(t: torch.Tensor) -> str:
    """What is wrong with ``t`` as a stored value, or ''."""
    if t.is_meta:
        return "is on the meta device (it has no values)"
    if t.is_nested:
        return "is a nested tensor"
    if t.layout != torch.strided:
        return f"is a sparse tensor ({str(t.layout).replace('torch.', '')})"
    if t.is_quantized:
        return f"is a quantised tensor ({str(t.dtype).replace('torch.', '')})"
    if t.is_complex():
        return f"is complex ({str(t.dtype).replace('torch.', '')}); NeuFlow weights are real"
    if t.numel() == 0:
        return ""
    extent = 0  # the last element's offset in a non-overlapping layout, built dim by dim (smallest stride first)
    for stride, size in sorted((st, sz) for sz, st in zip(t.shape, t.stride()) if sz > 1):
        if stride <= extent:
            return (f"of shape {list(t.shape)} has overlapping elements (strides {list(t.stride())}): "
                    f"{t.numel()} elements over {_storage_elements(t)} stored")
        extent += (size - 1) * stride
    if t.storage_offset() + extent >= _storage_elements(t):  # the last element's index
        return (f"of shape {list(t.shape)} reaches past its storage ({_storage_elements(t)} elements, offset "
                f"{t.storage_offset()})")
    return ""


def _storage_elements(t: torch.Tensor) -> int:
    return t.untyped_storage().nbytes() // t.element_size()


def check_state(state: Mapping[Any, Any], path: Path | str) -> None:
    """Every value a tensor (:func:`check_tensors` done), every floating-point tensor finite in
    float32 (the dtype the network holds them in), every BatchNorm ``running_var`` >= 0."""
    for key, value in state.items():
        if not isinstance(value, torch.Tensor):
            raise CheckpointError(f"{path}: state dict entry {short_repr(key)} is a {type(value).__name__}, "
                                  "expected a tensor (a state dict maps names to tensors)")
    for key, value in state.items():
        if not value.is_floating_point():
            continue
        as_model = value if value.dtype == torch.float32 else value.to(torch.float32)
        finite = torch.isfinite(as_model)
        if not bool(finite.all()):
            bad = int((~finite).sum())
            wider = f" (in float32, the model's dtype: the file's {str(value.dtype).replace('torch.', '')} " \
                    "values may be too large for it)" if value.dtype == torch.float64 else ""
            raise CheckpointError(f"{path}: weights {short_repr(key)} hold {bad} NaN or infinite value(s) of "
                                  f"{value.numel()}{wider}; such weights give NaN flow (a diverged training run?)")
        if str(key).endswith("running_var") and bool((as_model < 0).any()):
            bad = int((as_model < 0).sum())
            raise CheckpointError(f"{path}: BatchNorm variances {short_repr(key)} hold {bad} negative value(s) of "
                                  f"{value.numel()}; a variance is >= 0 (such weights give NaN flow)")
