"""Loading and saving NeuFlow weight files: the one loader, and every check a file goes through.

This module reads files by path only; a weights *name* (``"things"``...) is resolved into a path
by :mod:`neuflow.hub.registry`, and :func:`neuflow.load_model` puts the two together. One loader,
:func:`read_checkpoint`, accepts:

* official NeuFlow v1 and v2 files (``{'model': state_dict}``, e.g. ``neuflow_things.pth``; which of the
  two a file is, its keys say: :func:`architecture_of_file`),
* a bare state dict,
* this project's weight files and training checkpoints (a dict with ``'model'`` plus metadata:
  ``'format': 'neuflow'``, ``'model_config'``, ``'meta'``...),
* state dicts saved from a DistributedDataParallel wrapper (``module.`` prefixes), ``torch.compile``
  or a Lightning module holding the network (``model.`` ...), and ptlflow's NeuFlow checkpoints
  (``{'state_dict': ..., 'hyper_parameters': ...}``): see :func:`official_keys`.

Files are always read with ``torch.load(..., weights_only=True)``, so loading never runs code
from the file. Before that, the sizes a zip checkpoint's entries declare are checked (at most
:data:`MAX_INFLATION` times the file's size: ``torch.save`` stores them uncompressed); after it,
every tensor of the file must be a plain dense one within its storage (no stride-0 or overlapping
views, meta, sparse, quantised or complex tensors: :func:`~neuflow.hub.torchfile.check_tensors`,
before any value is read), every state-dict value a tensor, every floating-point weight finite in
float32 and BatchNorm variances >= 0, and a ``model_config`` is checked (types and ranges,
:data:`MODEL_CONFIG_RANGES`, then its shapes on the meta device against the state dict) before the
network is built. :func:`load_file` is all of that plus a strict load and one small test pair
through the network (:func:`probe_flow`: finite flow); ``neuflow weights fetch`` verifies a download
with it, so a file the fetch accepts is one every load accepts.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
from pathlib import Path
from typing import Any, Mapping

import torch
from torch import Tensor

from ..core.bounded import short_repr
from ..core.fileio import atomic_path
from .torchfile import (MAX_INFLATION, check_archive, check_state, check_tensors,  # noqa: F401 (re-exported)
                        is_safetensors, read_safetensors)
from ..core.errors import CheckpointError, InputError, MissingFileError
from ..core.options import ARCHITECTURES, check_choice, check_int
from ..models import ARCHITECTURES as NETWORKS
from ..models import architecture_of

FORMAT = "neuflow"
#: Allowed values of each NeuFlow constructor argument in a checkpoint's ``model_config`` (inclusive).
MODEL_CONFIG_RANGES = {"feature_dim": (1, 512), "num_attention_layers": (0, 16), "ffn_expansion": (1, 16),
                       "refine_radius": (0, 16), "refine_width": (1, 512), "refine_layers": (0, 32),
                       "upsample_factor": (8, 8)}
#: The same for NeuFlow v2 (:class:`~neuflow.models.NeuFlowV2`).
MODEL_CONFIG_RANGES_V2 = {"feature_dim_s16": (3, 512), "context_dim_s16": (1, 512), "iter_context_dim_s16": (1, 512),
                          "feature_dim_s8": (1, 512), "context_dim_s8": (1, 512), "iter_context_dim_s8": (1, 512),
                          "feature_dim_s1": (1, 512), "num_attention_layers": (0, 16), "ffn_expansion": (1, 16),
                          "corr_radius": (0, 16), "refine_layers": (0, 32), "refine_width_s16": (1, 512),
                          "refine_width_s8": (1, 512), "upsample_factor": (8, 8)}
#: The constructor-argument ranges of each family (a file's ``model_config["architecture"]``).
CONFIG_RANGES = {"neuflow_v1": MODEL_CONFIG_RANGES, "neuflow_v2": MODEL_CONFIG_RANGES_V2}
#: The iteration counts a file of each family may record as its call defaults (``'defaults'``): the
#: network's attributes of those names, which check them (v1's ``refine_passes``: 1..8).
CALL_DEFAULTS = {"neuflow_v1": ("refine_passes",), "neuflow_v2": ("iters_s16", "iters_s8")}
#: How the two families are named in messages.
FAMILY_NAMES = {"neuflow_v1": "NeuFlow v1", "neuflow_v2": "NeuFlow v2"}
#: Most passes of the 1/8 refinement a file may record as its default (``'defaults'``).
MAX_REFINE_PASSES = 8
#: The official v1 top-level modules; keys under other first components carry a wrapper prefix.
OFFICIAL_MODULES = ("backbone", "cross_attn_s16", "flow_attn_s16", "merge_s8", "refine_s8", "conv_s8", "upsample_s1")
#: The official v2 top-level modules (its matching and correlation blocks hold no weights).
OFFICIAL_MODULES_V2 = ("backbone", "cross_attn_s16", "merge_s8", "context_merge_s8", "refine_s16", "refine_s8",
                       "conv_s8", "upsample_s8")
_ALL_OFFICIAL_MODULES = set(OFFICIAL_MODULES) | set(OFFICIAL_MODULES_V2)
_V2_ONLY_MODULES = set(OFFICIAL_MODULES_V2) - set(OFFICIAL_MODULES)  # what tells a v2 state dict from a v1 one


def read_checkpoint(path: str | os.PathLike, *, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Read a checkpoint file into ``{'model': state_dict, ...metadata}`` (nothing is executed).

    The state dict's keys are in the official layout (:func:`official_keys`). A weights name is
    not a path here: resolve it first (:func:`neuflow.hub.registry.resolve_weights`).

    Raises:
        MissingFileError: the file does not exist.
        CheckpointError: the file is not a PyTorch checkpoint (nor a safetensors file, which is read
            too), holds no state dict, or a weight that is not a tensor or not finite.

    Example:
        >>> from neuflow.hub.registry import resolve_weights
        >>> sorted(read_checkpoint(resolve_weights("synthetic")))
        ['format', 'meta', 'model', 'model_config', 'version']
    """
    if not isinstance(path, (str, os.PathLike)):
        raise InputError(f"a checkpoint must be given as a path (str or os.PathLike), got {type(path).__name__}")
    path = Path(path)
    if not path.is_file():
        raise MissingFileError(f"checkpoint not found: {path}")
    if is_safetensors(path):  # the Hugging Face Hub's format (a PyTorchModelHubMixin model's model.safetensors)
        obj = {k: v.to(map_location) for k, v in read_safetensors(path).items()}
    else:
        obj = _torch_load(path, map_location)
    if not isinstance(obj, Mapping):
        raise CheckpointError(f"{path} holds a {type(obj).__name__}, expected a dict with a NeuFlow state dict")
    check_tensors(obj, path)  # every tensor of the file (ema, optimizer state...) before any value is read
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
    if "ema" in ckpt:  # a training checkpoint's weight average: checked like the weights
        if not isinstance(ckpt["ema"], Mapping):
            raise CheckpointError(f"{path}: its weight average ('ema') is a {type(ckpt['ema']).__name__}, "
                                  "expected a state dict")
        ckpt["ema"] = official_keys(ckpt["ema"])
        check_state(ckpt["ema"], path)
    return ckpt


def _torch_load(path: Path, map_location: str | torch.device) -> Any:
    """``torch.load(weights_only=True)`` after the archive check, its failures as one CheckpointError line."""
    check_archive(path)
    try:
        with _allow_namespace():  # ptlflow's Lightning checkpoints keep argparse.Namespace hyper-parameters
            return torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:  # torch raises many types for corrupt/foreign files
        # torch's first sentence says what failed; the rest suggests weights_only=False, which is
        # exactly what an untrusted file must not get
        msg = str(exc).strip().splitlines()[0].split(". ")[0] if str(exc).strip() else type(exc).__name__
        raise CheckpointError(
            f"{path} is not a readable PyTorch checkpoint (corrupt, truncated, or holding objects other than "
            f"tensors and plain containers): {msg[:300]}") from exc


def trained_state(ckpt: Mapping[str, Any], *, use_ema: bool = False, source: str = "checkpoint") -> dict[str, Tensor]:
    """The weights to load from a read checkpoint: its ``'model'``, or with ``use_ema=True`` the
    weight average (``'ema'``) a training checkpoint keeps (what its validation and ``best.pt``
    selection scored). Loading the average is always the caller's explicit choice (timm's
    ``use_ema``): ``--use-ema`` on the command line, ``use_ema=True`` in :func:`neuflow.load_model`.

    Raises:
        CheckpointError: ``use_ema=True`` for a file without a weight average.
    """
    if not use_ema:
        return ckpt["model"]
    if "ema" not in ckpt:
        raise CheckpointError(f"{source} holds no weight average ('ema'); load it without use_ema (--use-ema)")
    return ckpt["ema"]


def recorded_passes(ckpt: Mapping[str, Any], source: str) -> int:
    """The passes of the 1/8 refinement a file records as its default (``'defaults'``, or the
    ``model_config`` entry of files written before it moved there); 1 (the official model) when it
    records none."""
    defaults = ckpt.get("defaults")
    if defaults is not None and not isinstance(defaults, Mapping):
        raise CheckpointError(f"{source}: 'defaults' must be a dict, got {type(defaults).__name__}")
    config = ckpt.get("model_config")
    value = (defaults or {}).get("refine_passes", (config or {}).get("refine_passes", 1)
                                 if isinstance(config, Mapping) else 1)
    try:
        return check_int("refine_passes", value, 1, MAX_REFINE_PASSES, subject=f"{source}: ")
    except InputError as exc:  # a file's fault, not an argument's
        raise CheckpointError(str(exc)) from None


def apply_recorded_defaults(model: torch.nn.Module, ckpt: Mapping[str, Any], source: str) -> None:
    """Set the iteration counts a file records as its call defaults (``'defaults'``,
    :data:`CALL_DEFAULTS`) on the network built from it; those it does not record keep the
    network's (the official ones)."""
    arch = architecture_of(model)
    if arch == "neuflow_v1":  # v1 files before 0.2 kept refine_passes in model_config: recorded_passes reads both
        model.refine_passes = recorded_passes(ckpt, source)
        return
    defaults = ckpt.get("defaults")
    if defaults is not None and not isinstance(defaults, Mapping):
        raise CheckpointError(f"{source}: 'defaults' must be a dict, got {type(defaults).__name__}")
    for name in CALL_DEFAULTS[arch]:
        if name in (defaults or {}):
            try:
                setattr(model, name, defaults[name])  # the network's setter checks the value
            except InputError as exc:  # a file's fault, not an argument's
                raise CheckpointError(f"{source}: {exc}") from None


def architecture_of_file(config: Any, state: Mapping[str, Any], source: str) -> str:
    """The family (a key of :data:`CONFIG_RANGES`) a file's weights are for: its
    ``model_config["architecture"]`` where it records one, else what its keys say (NeuFlow v2's
    ``context_merge_s8``, ``refine_s16`` and ``upsample_s8`` modules; NeuFlow v1 otherwise), so
    official files and bare state dicts of either family need no architecture argument.

    Example:
        >>> architecture_of_file(None, {"refine_s16.conv3.bias": 0}, "f"), architecture_of_file({}, {}, "f")
        ('neuflow_v2', 'neuflow_v1')
    """
    if isinstance(config, Mapping) and "architecture" in config:
        try:
            return check_choice("architecture", config["architecture"], ARCHITECTURES, subject=f"{source}: model_config ")
        except InputError as exc:
            raise CheckpointError(str(exc)) from None
    heads = {str(k).split(".", 1)[0] for k in state}
    return "neuflow_v2" if heads & _V2_ONLY_MODULES else "neuflow_v1"


def check_model_config(config: Any, source: str, architecture: str = "neuflow_v1") -> dict[str, int]:
    """A checkpoint's ``model_config`` as keyword arguments of ``architecture``'s network, checked for
    names, types and its :data:`CONFIG_RANGES` (so nothing huge or negative is ever built)."""
    if not isinstance(config, Mapping):
        raise CheckpointError(f"{source}: 'model_config' must be a dict, got {type(config).__name__}")
    # files before 0.2 kept refine_passes there (recorded_passes); the family is architecture_of_file's
    config = {k: v for k, v in config.items() if k not in ("refine_passes", "architecture")}
    ranges = CONFIG_RANGES[architecture]
    unknown = [k for k in config if k not in ranges]
    if unknown:
        raise CheckpointError(f"{source}: unknown model_config entries {short_repr(unknown)}; known: "
                              f"{', '.join(ranges)}")
    out = {}
    for key, value in config.items():
        low, high = ranges[key]
        if isinstance(value, bool) or not isinstance(value, int):
            raise CheckpointError(f"{source}: model_config {key} must be an integer, got {short_repr(value)}")
        if not low <= value <= high:
            allowed = f"{low}" if low == high else f"{low}..{high}"
            raise CheckpointError(f"{source}: model_config {key} must be {allowed}, got {value}")
        out[key] = int(value)
    return out


def model_from_config(config: Any, state: Mapping[str, Tensor], *, source: str) -> torch.nn.Module:
    """The network a file describes (its family, :func:`architecture_of_file`, built from its checked
    ``model_config``) with ``state`` loaded; the shapes are compared on the meta device first, so a
    config that does not fit the weights allocates nothing."""
    arch = architecture_of_file(config, state, source)
    kwargs = check_model_config(config if config is not None else {}, source, arch)
    with torch.device("meta"):
        probe = NETWORKS[arch](**kwargs)
    report = _mismatch_report(probe, state)
    if report:
        raise CheckpointError(f"{source} does not match the {FAMILY_NAMES[arch]} architecture: {report}")
    model = NETWORKS[arch](**kwargs)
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
        family = FAMILY_NAMES[architecture_of(model)] if isinstance(model, tuple(NETWORKS.values())) else "the network's"
        raise CheckpointError(f"{source} does not match the {family} architecture: {report}")
    model.load_state_dict(state, strict=True)


def load_file(path: str | os.PathLike, *, map_location: str | torch.device = "cpu", use_ema: bool = False,
              ckpt: Mapping[str, Any] | None = None) -> torch.nn.Module:
    """The network in a weight file: :func:`read_checkpoint`, then the network its ``model_config``
    describes (its family recorded there or told by its keys, :func:`architecture_of_file`; the
    official dimensions when it has none), loaded strictly (in train mode, on ``map_location``) with
    :func:`trained_state` (``use_ema``: a training checkpoint's weight average), its iteration
    counts' call defaults (v1's :attr:`~neuflow.NeuFlow.refine_passes`, v2's ``iters_s16`` and
    ``iters_s8``) the file's recorded ones (:func:`apply_recorded_defaults`). This is the one loader: builders, ``--init``, ``--export`` and the
    fetch's check all come here. ``ckpt``: the file as :func:`read_checkpoint` read it already
    (a caller that needed its metadata first), so it is not read twice.

    Raises:
        MissingFileError, CheckpointError: as :func:`read_checkpoint`; CheckpointError also when the
            weights do not fit the network (the message lists missing, unexpected and mis-shaped keys).
    """
    source = str(path)
    if ckpt is None:
        ckpt = read_checkpoint(path, map_location=map_location)
    model = model_from_config(ckpt.get("model_config"), trained_state(ckpt, use_ema=use_ema, source=source),
                              source=source)
    apply_recorded_defaults(model, ckpt, source)
    probe_flow(model, source)
    return model


#: The size of :func:`probe_flow`'s image pair ``(H, W)``: the smallest the network takes.
PROBE_SIZE = (32, 32)


@torch.no_grad()
def probe_flow(model: torch.nn.Module, source: str) -> None:
    """Run one small fixed pair (:data:`PROBE_SIZE`, a smooth pattern moved by one pixel) through
    ``model`` in eval mode and refuse weights whose flow is not finite (weights that are finite but
    overflow inside the network, such as 3e38). The model's mode and state are left as they were; no
    random numbers are drawn.

    Raises:
        CheckpointError: the flow holds NaN or infinite values.
    """
    param = next(model.parameters(), None)
    device, dtype = (param.device, param.dtype) if param is not None else (torch.device("cpu"), torch.float32)
    h, w = PROBE_SIZE
    ys, xs = torch.meshgrid(torch.arange(h, dtype=torch.float64), torch.arange(w + 1, dtype=torch.float64),
                            indexing="ij")
    pattern = 127.5 + 100.0 * torch.sin(xs * 0.7) * torch.cos(ys * 0.45)  # [H, W + 1]
    img0 = pattern[:, :w].expand(1, 3, h, w).to(device, dtype).contiguous()
    img1 = pattern[:, 1:].expand(1, 3, h, w).to(device, dtype).contiguous()
    modes = [(m, m.training) for m in model.modules()]
    model.eval()
    try:
        flows = model(img0, img1)
    finally:
        for m, training in modes:
            m.training = training
    bad = sum(int((~torch.isfinite(flow)).sum()) for flow in flows)
    if bad:
        raise CheckpointError(f"{source}: its weights give NaN or infinite flow on a {h}x{w} test pair ({bad} of "
                              f"{sum(f.numel() for f in flows)} values): they are broken (a diverged training run, "
                              "or weights too large for float32 arithmetic); refused at load")


def save_weights(path: str | os.PathLike, model: torch.nn.Module, *, model_config: Mapping[str, Any] | None = None,
                 meta: Mapping[str, Any] | None = None) -> None:
    """Write inference weights in the project format, atomically.

    The file is ``{'format': 'neuflow', 'version': 1, 'model': state_dict, 'model_config':
    {'architecture': family, ...}, 'defaults': {...}, 'meta': {...}}``: the architecture (the family,
    :func:`neuflow.models.architecture_of`, and its constructor arguments), the iteration counts
    the weights run with by default (:data:`CALL_DEFAULTS`: v1's ``refine_passes``, v2's
    ``iters_s16`` and ``iters_s8``), and plain-data metadata; official tools can read its
    ``'model'`` entry like an official checkpoint. ``meta`` must hold only plain Python values.
    """
    arch = architecture_of(model)
    state = {k: v.detach().cpu() for k, v in model.state_dict().items()}
    config = {k: v for k, v in (model.config if model_config is None else model_config).items()
              if k not in ("refine_passes", "architecture")}
    obj = {"format": FORMAT, "version": 1, "model": state, "model_config": {"architecture": arch, **config},
           "defaults": {name: int(getattr(model, name)) for name in CALL_DEFAULTS[arch]}, "meta": dict(meta or {})}
    buffer = io.BytesIO()
    torch.save(obj, buffer)
    with atomic_path(path) as tmp:
        tmp.write_bytes(buffer.getvalue())


def official_keys(state: Mapping[str, Any]) -> dict[str, Any]:
    """Map the key layouts of other tools onto the official v1 or v2 names (the values are not touched).

    * ``DistributedDataParallel`` (``module.``), ``torch.compile`` (``_orig_mod.``) and
      Lightning modules that hold the network as an attribute (``model.``, ``net.``...): prefixes
      shared by every key are removed when official module names follow them (other keys are
      left as they are, for the strict load to report).
    * ptlflow's NeuFlow port names its modules and parameters as the official code
      (``backbone.block1_1.conv1.weight``, ``cross_attn_s16.layers.0.q_proj.weight``...); its
      Lightning checkpoints keep them under ``state_dict``, which
      :func:`read_checkpoint` unwraps, so after this prefix rule they load as they are.

    Example:
        >>> list(official_keys({"model.module.conv_s8.conv1.weight": 0}))
        ['conv_s8.conv1.weight']
    """
    keys = {str(k): v for k, v in state.items()}
    stripped = keys
    for _ in range(4):
        heads = {k.split(".", 1)[0] for k in stripped}
        if len(heads) != 1 or not all("." in k for k in stripped) or heads <= _ALL_OFFICIAL_MODULES:
            break
        head = next(iter(heads))
        stripped = {k[len(head) + 1:]: v for k, v in stripped.items()}
        if any(k.split(".", 1)[0] in _ALL_OFFICIAL_MODULES for k in stripped):
            return stripped
    return keys  # no wrapper prefix in front of official names: left for the strict load to report
