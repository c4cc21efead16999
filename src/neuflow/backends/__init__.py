"""Inference backends behind one interface, :class:`FlowBackend`.

* :class:`TorchBackend` (:mod:`.pytorch`): the PyTorch network on any device, in any precision.
* :class:`OpenVinoFlowModel` (:mod:`.openvino`): the network compiled by OpenVINO (CPU).
* :class:`OnnxFlowModel` (:mod:`.onnx`): an exported ONNX file run by ONNX Runtime.
* :class:`FunctionBackend` (:mod:`.base`): any other flow method, for evaluation and benchmarks.
* :class:`SwitchingBackend` (:mod:`.switching`): PyTorch, then OpenVINO for sizes called often
  (``estimate_flow``'s default on a CPU with OpenVINO).

:func:`cached_backend` (:mod:`.cache`) keeps ready backends between API calls.

:func:`open_backend` picks and builds one, resolving backend, device and precision once; the
API, ``neuflow infer``, ``neuflow eval`` and ``neuflow bench`` all go through it (or build one
of the classes directly). OpenVINO and ONNX Runtime are imported only when used.
"""

from __future__ import annotations

from typing import Any

from .base import FlowBackend, FlowFn, FunctionBackend, check_output
from .cache import cached_backend, clear_backend_cache
from .pytorch import TorchBackend
from .select import AUTO_OPENVINO_MIN_FRAMES, as_backend, open_backend, openvino_available, resolve_backend
from .switching import SwitchingBackend

__all__ = ["AUTO_OPENVINO_MIN_FRAMES", "FlowBackend", "FlowFn", "FunctionBackend", "OnnxFlowModel",
           "OpenVinoFlowModel", "SwitchingBackend", "TorchBackend", "as_backend", "cached_backend", "check_output",
           "clear_backend_cache", "open_backend", "openvino_available", "resolve_backend"]


def __getattr__(name: str) -> Any:
    """``OpenVinoFlowModel`` and ``OnnxFlowModel`` on first use (their modules are light, their packages optional)."""
    if name == "OpenVinoFlowModel":
        from .openvino import OpenVinoFlowModel
        return OpenVinoFlowModel
    if name == "OnnxFlowModel":
        from .onnx import OnnxFlowModel
        return OnnxFlowModel
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
