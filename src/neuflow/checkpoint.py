"""Loading and saving NeuFlow weights.

One loader accepts:

* official NeuFlow v1 files (``{'model': state_dict}``, e.g. ``neuflow_things.pth``),
* a bare state dict,
* this project's weight files and training checkpoints (a dict with ``'model'`` plus metadata:
  ``'format': 'neuflow'``, ``'model_config'``, ``'meta'``...),
* state dicts saved from a DistributedDataParallel wrapper (``module.`` prefixes), ``torch.compile``
  or a Lightning module holding the network (``model.`` ...), and ptlflow's NeuFlow checkpoints
  (``{'state_dict': ..., 'hyper_parameters': ...}``): see :func:`neuflow.pretrained.official_keys`,
* a registry name instead of a path (``"things"``, ``"sintel"``, ``"synthetic"``; see
  :mod:`neuflow.pretrained`).

Files are always read with ``torch.load(..., weights_only=True)``, so loading never runs code
from the file. Before that, the sizes a zip checkpoint's entries declare are checked (at most
:data:`MAX_INFLATION` times the file's size: ``torch.save`` stores them uncompressed); after it,
every state-dict value must be a tensor and every floating-point weight finite, and a
``model_config`` is checked (types and ranges, :data:`MODEL_CONFIG_RANGES`, then its shapes on
the meta device against the state dict) before the network is built.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
from importlib import resources
from pathlib import Path
from typing import Any, Mapping

import torch
from torch import Tensor

from ._bounded import short_repr
from ._fileio import atomic_path
from ._torchfile import MAX_INFLATION, check_archive, check_state  # noqa: F401 (MAX_INFLATION: re-exported)
from .errors import CheckpointError, MissingFileError
from .models import NeuFlow
from .pretrained import official_keys, registry_name, resolve_weights

#: Name of the weights bundled with the package (trained by this project on synthetic data).
DEFAULT_WEIGHTS_NAME = "neuflow_synthetic_v1.pt"
FORMAT = "neuflow"
#: Allowed values of each NeuFlow constructor argument in a checkpoint's ``model_config`` (inclusive).
MODEL_CONFIG_RANGES = {"feature_dim": (1, 512), "num_attention_layers": (0, 16), "ffn_expansion": (1, 16),
                       "refine_radius": (0, 16), "refine_width": (1, 512), "refine_layers": (0, 32),
                       "upsample_factor": (8, 8)}


def default_weights_path() -> Path | None:
    """Path of the bundled default weights, or None if this install has none."""
    path = Path(str(resources.files("neuflow") / "weights" / DEFAULT_WEIGHTS_NAME))
    return path if path.is_file() else None


def read_checkpoint(path: str | os.PathLike, *, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Read a checkpoint file into ``{'model': state_dict, ...metadata}`` (nothing is executed).

    ``path`` may be a registry name (:func:`neuflow.pretrained.resolve_weights`).

    Raises:
        MissingFileError: the file does not exist (or a registry name is not fetched yet).
        CheckpointError: the file is not a PyTorch checkpoint, or holds no state dict.
    """
    path = resolve_weights(path)
    if not path.is_file():
        raise MissingFileError(f"checkpoint not found: {path}")
    check_archive(path)
    try:
        with _allow_namespace():  # ptlflow's Lightning checkpoints keep argparse.Namespace hyper-parameters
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
    ckpt["model"] = official_keys(state)  # module./model./_orig_mod. prefixes removed
    check_state(ckpt["model"], path)
    return ckpt


def check_model_config(config: Any, source: str) -> dict[str, int]:
    """A checkpoint's ``model_config`` as NeuFlow keyword arguments, checked for names, types and
    :data:`MODEL_CONFIG_RANGES` (so nothing huge or negative is ever built)."""
    if not isinstance(config, Mapping):
        raise CheckpointError(f"{source}: 'model_config' must be a dict, got {type(config).__name__}")
    unknown = [k for k in config if k not in MODEL_CONFIG_RANGES]
    if unknown:
        raise CheckpointError(f"{source}: unknown model_config entries {short_repr(unknown)}; known: "
                              f"{', '.join(MODEL_CONFIG_RANGES)}")
    out = {}
    for key, value in config.items():
        low, high = MODEL_CONFIG_RANGES[key]
        if isinstance(value, bool) or not isinstance(value, int):
            raise CheckpointError(f"{source}: model_config {key} must be an integer, got {short_repr(value)}")
        if not low <= value <= high:
            allowed = f"{low}" if low == high else f"{low}..{high}"
            raise CheckpointError(f"{source}: model_config {key} must be {allowed}, got {value}")
        out[key] = int(value)
    return out


def model_from_config(config: Any, state: Mapping[str, Tensor], *, source: str) -> NeuFlow:
    """A NeuFlow built from a checked ``model_config`` with ``state`` loaded; the shapes are compared
    on the meta device first, so a config that does not fit the weights allocates nothing."""
    kwargs = check_model_config(config if config is not None else {}, source)
    with torch.device("meta"):
        probe = NeuFlow(**kwargs)
    report = _mismatch_report(probe, state)
    if report:
        raise CheckpointError(f"{source} does not match the NeuFlow v1 architecture: {report}")
    model = NeuFlow(**kwargs)
    load_state_dict_checked(model, state, source=source)
    return model


def _allow_namespace():
    """Let ``weights_only`` loading rebuild ``argparse.Namespace`` (plain attributes, no code)."""
    safe_globals = getattr(torch.serialization, "safe_globals", None)
    return safe_globals([argparse.Namespace]) if safe_globals is not None else contextlib.nullcontext()


def _mismatch_report(model: torch.nn.Module, state: Mapping[str, Tensor]) -> str | None:
    expected = model.state_dict()
    missing = [k for k in expected if k not in state]
    unexpected = [str(k) for k in state if k not in expected]
    shapes = [f"{k}: file {list(state[k].shape)} vs model {list(expected[k].shape)}"
              for k in expected if k in state and isinstance(state[k], Tensor)
              and state[k].shape != expected[k].shape]

    def listing(items: list[str]) -> str:
        shown = ", ".join(item[:160] for item in items[:5])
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
               eval_mode: bool = True, download: bool = False) -> NeuFlow:
    """Build a NeuFlow and load weights into it.

    Args:
        weights: a checkpoint path (official ``.pth``, project weights, training checkpoint or
            ptlflow ``.ckpt``), a registry name (``"things"``, ``"sintel"``, ``"synthetic"``:
            :mod:`neuflow.pretrained`), or None for the bundled default weights.
        device: where to put the model.
        eval_mode: return the model in eval mode.
        download: fetch a registry file that is not cached yet (nothing downloads otherwise: a
            name not fetched raises :class:`MissingFileError` naming ``neuflow weights fetch``).

    The model remembers the registry entry its file is (``model.weights_name``: ``"synthetic"``...,
    None for other files), so that ``refine="auto"`` (:func:`neuflow.estimate_flow`) runs the
    stage the registry records for these weights (:attr:`neuflow.pretrained.WeightsInfo.refine`).

    Example:
        >>> model = load_model("things", download=True, device="cuda")  # doctest: +SKIP
        >>> model = load_model("neuflow_things.pth")  # doctest: +SKIP
    """
    if weights is None:
        path = default_weights_path()
        if path is None:
            raise MissingFileError("this install has no bundled default weights; pass a checkpoint path "
                                   "(--weights PATH on the command line)")
        weights = path
    weights = resolve_weights(weights, download=download)  # a registry name -> its file
    ckpt = read_checkpoint(weights)
    model = model_from_config(ckpt.get("model_config"), ckpt["model"], source=str(weights))
    model.weights_name = registry_name(weights)  # kept by copies (deepcopy, backends.tracing.cpu_copy)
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
