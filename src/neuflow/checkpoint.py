"""Loading and saving NeuFlow weights.

One loader accepts:

* official NeuFlow v1 files (``{'model': state_dict}``, e.g. ``neuflow_things.pth``),
* a bare state dict,
* this project's weight files and training checkpoints (a dict with ``'model'`` plus metadata:
  ``'format': 'neuflow'``, ``'model_config'``, ``'meta'``...),
* state dicts saved from a DistributedDataParallel wrapper (``module.`` prefixes).

Files are always read with ``torch.load(..., weights_only=True)``, so loading never runs code
from the file.
"""

from __future__ import annotations

import io
import os
from importlib import resources
from pathlib import Path
from typing import Any, Mapping

import torch
from torch import Tensor

from ._fileio import atomic_path
from .errors import CheckpointError, MissingFileError
from .models import NeuFlow

#: Name of the weights bundled with the package (trained by this project on synthetic data).
DEFAULT_WEIGHTS_NAME = "neuflow_synthetic_v1.pt"
FORMAT = "neuflow"


def default_weights_path() -> Path | None:
    """Path of the bundled default weights, or None if this install has none."""
    path = Path(str(resources.files("neuflow") / "weights" / DEFAULT_WEIGHTS_NAME))
    return path if path.is_file() else None


def read_checkpoint(path: str | os.PathLike, *, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Read a checkpoint file into ``{'model': state_dict, ...metadata}`` (nothing is executed).

    Raises:
        MissingFileError: the file does not exist.
        CheckpointError: the file is not a PyTorch checkpoint, or holds no state dict.
    """
    path = Path(path)
    if not path.is_file():
        raise MissingFileError(f"checkpoint not found: {path}")
    try:
        obj = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:  # torch raises many types for corrupt/foreign files
        # torch's first sentence says what failed; the rest suggests weights_only=False, which is
        # exactly what an untrusted file must not get
        msg = str(exc).strip().splitlines()[0].split(". ")[0] if str(exc).strip() else type(exc).__name__
        raise CheckpointError(
            f"{path} is not a readable PyTorch checkpoint (corrupt, truncated, or holding objects other than "
            f"tensors and plain containers): {msg[:300]}") from exc
    if not isinstance(obj, Mapping):
        raise CheckpointError(f"{path} holds a {type(obj).__name__}, expected a dict with a NeuFlow state dict")
    if "model" in obj and isinstance(obj["model"], Mapping):
        ckpt = dict(obj)
    elif "state_dict" in obj and isinstance(obj["state_dict"], Mapping):
        ckpt = {k: v for k, v in obj.items() if k != "state_dict"}
        ckpt["model"] = obj["state_dict"]
    elif obj and all(isinstance(v, Tensor) for v in obj.values()):
        ckpt = {"model": dict(obj)}
    else:
        keys = ", ".join(sorted(map(str, obj))[:8])
        raise CheckpointError(f"{path} has no state dict: expected a dict of tensors or a dict with key 'model', "
                              f"found keys: {keys}")
    state = ckpt["model"]
    if state and all(str(k).startswith("module.") for k in state):
        state = {str(k)[len("module."):]: v for k, v in state.items()}
    ckpt["model"] = dict(state)
    return ckpt


def _mismatch_report(model: torch.nn.Module, state: Mapping[str, Tensor]) -> str | None:
    expected = model.state_dict()
    missing = [k for k in expected if k not in state]
    unexpected = [k for k in state if k not in expected]
    shapes = [f"{k}: file {list(state[k].shape)} vs model {list(expected[k].shape)}"
              for k in expected if k in state and isinstance(state[k], Tensor)
              and state[k].shape != expected[k].shape]

    def listing(items: list[str]) -> str:
        shown = ", ".join(items[:5])
        return shown + (f", ... ({len(items) - 5} more)" if len(items) > 5 else "")

    parts = []
    if missing:
        parts.append(f"{len(missing)} missing keys ({listing(missing)})")
    if unexpected:
        parts.append(f"{len(unexpected)} unexpected keys ({listing(unexpected)})")
    if shapes:
        parts.append(f"{len(shapes)} shape mismatches ({listing(shapes)})")
    return "; ".join(parts) or None


def load_state_dict_checked(model: torch.nn.Module, state: Mapping[str, Tensor], *, source: str = "state dict") -> None:
    """``model.load_state_dict(state, strict=True)`` with a readable summary on mismatch."""
    report = _mismatch_report(model, state)
    if report:
        raise CheckpointError(f"{source} does not match the NeuFlow v1 architecture: {report}")
    model.load_state_dict(state, strict=True)


def load_model(weights: str | os.PathLike | None = None, *, device: str | torch.device = "cpu",
               eval_mode: bool = True) -> NeuFlow:
    """Build a NeuFlow and load weights into it.

    Args:
        weights: a checkpoint path (official ``.pth``, project weights or training checkpoint), or
            None for the bundled default weights.
        device: where to put the model.
        eval_mode: return the model in eval mode.

    Example:
        >>> model = load_model("neuflow_things.pth", device="cuda")  # doctest: +SKIP
    """
    if weights is None:
        path = default_weights_path()
        if path is None:
            raise MissingFileError("this install has no bundled default weights; pass a checkpoint path "
                                   "(--weights PATH on the command line)")
        weights = path
    ckpt = read_checkpoint(weights)
    config = ckpt.get("model_config") or {}
    if not isinstance(config, Mapping):
        raise CheckpointError(f"{weights}: 'model_config' must be a dict, got {type(config).__name__}")
    try:
        model = NeuFlow(**config)
    except TypeError as exc:
        raise CheckpointError(f"{weights}: unknown model_config entries {dict(config)}: {exc}") from exc
    load_state_dict_checked(model, ckpt["model"], source=str(weights))
    model.to(device)
    return model.eval() if eval_mode else model


def save_weights(path: str | os.PathLike, model: NeuFlow, *, model_config: Mapping[str, Any] | None = None,
                 meta: Mapping[str, Any] | None = None) -> None:
    """Write inference weights in the project format, atomically.

    The file is ``{'format': 'neuflow', 'version': 1, 'model': state_dict, 'model_config': {...},
    'meta': {...}}``; official tools can read its ``'model'`` entry like an official checkpoint.
    ``meta`` must hold only plain Python values (str, numbers, lists, dicts).
    """
    state = {k: v.detach().cpu() for k, v in model.state_dict().items()}
    obj = {"format": FORMAT, "version": 1, "model": state, "model_config": dict(model.config if model_config is None else model_config),
           "meta": dict(meta or {})}
    buffer = io.BytesIO()
    torch.save(obj, buffer)
    with atomic_path(path) as tmp:
        tmp.write_bytes(buffer.getvalue())
