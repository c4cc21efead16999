"""A small process-wide cache of ready backends, so that repeated API calls pay only the network.

:func:`neuflow.estimate_flow` and :class:`neuflow.FlowStream` get their backend from
:func:`cached_backend`: the first call with given weights, device, precision and backend loads
the weights, casts (or compiles) the model and keeps the result; later calls reuse it.

Keys:

* loaded weights: the file (resolved path, modification time and size: a rewritten file is loaded
  again), the resolved device, the precision and the backend;
* a model passed in (a :class:`torch.nn.Module`): its identity and a version token (its training
  flag and, for every parameter and buffer, the in-place version counter and data pointer), with
  device, precision and backend. The entry keeps converted copies (a bf16 copy, an eval-mode copy of a
  model in train mode, an OpenVINO compilation) and the state of the switch to OpenVINO
  (:mod:`.switching`: call counts, compiled sizes), never the caller's model itself (a backend that
  runs it as is holds it through a weak reference), and goes with its model. Changes PyTorch does
  not count are not seen: writing through ``param.data`` or swapping a submodule's non-tensor
  attributes; call :func:`clear_backend_cache` after those.
  The caller's model itself is never changed (the guarantee of :class:`TorchBackend`).

Ready backends and flow functions are not cached (they are used as given). The cache holds at most
:data:`MAX_ENTRIES` backends, least recently used first out; it is guarded by a lock, so threads
may call the API at once (two threads asking for the same new key build it once).
"""

from __future__ import annotations

import copy
import itertools
import os
import threading
import weakref
from collections import OrderedDict
from pathlib import Path
from typing import Any, Callable

import torch

from ..precision import resolve_device
from .base import FlowBackend

#: How many backends the cache keeps (a bf16 NeuFlow copy is about 8 MB; an OpenVINO one 50 MB per size).
MAX_ENTRIES = 4

_lock = threading.RLock()
_entries: OrderedDict[tuple, tuple[Any, FlowBackend]] = OrderedDict()


def clear_backend_cache() -> None:
    """Forget every cached backend (the next API call loads and prepares its model again)."""
    with _lock:
        _entries.clear()


def cache_size() -> int:
    """How many backends are cached now."""
    with _lock:
        return len(_entries)


def model_token(model: torch.nn.Module) -> tuple:
    """A cheap fingerprint of ``model``'s state: its training flag, and each parameter's and buffer's
    version counter (bumped by every in-place change: an optimiser step, ``load_state_dict``) and
    data pointer (changed by ``.to()`` and reassignment)."""
    tensors = itertools.chain(model.parameters(), model.buffers())
    return (model.training, tuple((t._version, t.data_ptr(), t.dtype, t.device) for t in tensors))


def weights_key(weights: str | os.PathLike | None) -> tuple | None:
    """``(path, mtime_ns, size)`` of the file behind ``weights``, or None when it cannot be found
    (then nothing is cached, and loading raises the usual error)."""
    from ..checkpoint import default_weights_path
    from ..pretrained import resolve_weights

    try:
        path = default_weights_path() if weights is None else resolve_weights(weights)
        if path is None:
            return None
        path = Path(path).resolve()
        stat = path.stat()
    except (OSError, ValueError):
        return None
    return (str(path), stat.st_mtime_ns, stat.st_size)


def _get(key: tuple, token: Any) -> FlowBackend | None:
    entry = _entries.get(key)
    if entry is None or entry[0] != token:
        return None
    _entries.move_to_end(key)
    return entry[1]


def _put(key: tuple, token: Any, backend: FlowBackend) -> None:
    _entries[key] = (token, backend)
    _entries.move_to_end(key)
    while len(_entries) > MAX_ENTRIES:
        _entries.popitem(last=False)


def _drop_model(model_id: int) -> None:
    with _lock:
        for key in [k for k in _entries if k[0] == "model" and k[1] == model_id]:
            del _entries[key]


def cached_backend(build: Callable[..., FlowBackend], model: Any = None, *,
                   weights: str | os.PathLike | None = None, backend: str = "auto",
                   device: str | torch.device | None = None, precision: str = "auto", tag: str = "") -> FlowBackend:
    """``build(model, weights=, backend=, device=, precision=)`` (:func:`open_backend` or a wrapper of
    it; for a module it is also passed ``weak_model=True``), cached as the module docstring says;
    ``tag`` names the kind of ``build`` (part of the key). Anything that is not a loaded file or a
    module is built on every call."""
    if model is None:
        wkey = weights_key(weights)
        if wkey is None:
            return build(None, weights=weights, backend=backend, device=device, precision=precision)
        key: tuple = ("weights", wkey, backend, str(resolve_device(device)), precision, tag)
        token: Any = None
    elif isinstance(model, torch.nn.Module) and not isinstance(model, FlowBackend):
        dev = str(resolve_device(device)) if device is not None else None
        key, token = ("model", id(model), backend, dev, precision, tag), model_token(model)
    else:
        return build(model, weights=weights, backend=backend, device=device, precision=precision)
    with _lock:  # held while building: two threads asking for one new key build it once
        ready = _get(key, token)
        if ready is not None:
            return ready
        if model is None:
            ready = build(None, weights=weights, backend=backend, device=device, precision=precision)
            _put(key, token, ready)
            return ready
        ready = build(model, weights=None, backend=backend, device=device, precision=precision, weak_model=True)
        if model.training and getattr(ready, "network", None) is model:
            # a model in train mode: keep an eval-mode copy (the model itself is never switched)
            ready = build(copy.deepcopy(model).eval(), weights=None, backend=backend, device=device,
                          precision=precision)
        if not any(k[0] == "model" and k[1] == id(model) for k in _entries):
            weakref.finalize(model, _drop_model, id(model))
        _put(key, token, ready)
        return ready
