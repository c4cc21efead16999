"""Inference backends behind one interface, :class:`FlowBackend`.

* :class:`TorchBackend` (:mod:`.pytorch`): the PyTorch network on any device, in any precision.
* :class:`OpenVinoBackend` (:mod:`.openvino`): the network compiled by OpenVINO (CPU).
* :class:`OnnxBackend` (:mod:`.onnx`): an exported ONNX file run by ONNX Runtime.
* :class:`FunctionBackend` (:mod:`.base`): any other flow method, for evaluation and benchmarks.

:func:`open_backend` (:mod:`.select`) is the one place that builds them: it resolves backend,
device, precision and cast once, and the API, ``neuflow infer``, ``neuflow eval``,
:func:`neuflow.evaluation.evaluate.evaluate` and ``neuflow bench`` all go through it.
:func:`cached_backend` (:mod:`.cache`) keeps the backends of weights loaded by name or path between
API calls. OpenVINO and ONNX Runtime are imported only when used.
"""

from __future__ import annotations

from typing import Any

from .base import FlowBackend, FlowFn, FunctionBackend, check_output, family
from .cache import cached_backend, clear_backend_cache
from .pytorch import TorchBackend
from .select import AUTO_OPENVINO_MIN_FRAMES, as_backend, open_backend, openvino_available, resolve, resolve_backend

__all__ = ["AUTO_OPENVINO_MIN_FRAMES", "FlowBackend", "FlowFn", "FunctionBackend", "OnnxBackend",
           "OpenVinoBackend", "TorchBackend", "as_backend", "cached_backend", "check_output", "family",
           "clear_backend_cache", "open_backend", "openvino_available", "resolve", "resolve_backend"]


def __getattr__(name: str) -> Any:
    """The OpenVINO and ONNX Runtime backends on first use (their modules are light, their packages optional)."""
    if name == "OpenVinoBackend":
        from . import openvino
        return getattr(openvino, name)
    if name == "OnnxBackend":
        from . import onnx
        return getattr(onnx, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
