"""Choosing and opening a backend: the one place where backend, device and precision are resolved."""

from __future__ import annotations

import importlib.util
import os
from typing import Any

import torch

from ..errors import InputError
from ..options import BACKENDS, Precision, check_choice
from ..precision import resolve_device
from .base import FlowBackend, FunctionBackend
from .pytorch import TorchBackend

#: ``backend="auto"`` in ``neuflow infer`` compiles with OpenVINO from this many frames on (or for a
#: camera): at 384x512 OpenVINO saves about 40 ms per frame (Sapphire Rapids, bf16), so 50 frames repay
#: about 2 s: a size read from the disk cache (about 1 s); a cold export and compilation (7-10 s) needs more.
AUTO_OPENVINO_MIN_FRAMES = 50


def openvino_available() -> bool:
    """True if the optional ``openvino`` package can be imported."""
    return importlib.util.find_spec("openvino") is not None


def resolve_backend(backend: str, device: torch.device, *, onnx: bool = False, prefer_openvino: bool = True,
                    precision: str = "auto") -> str:
    """The concrete backend for ``backend`` (one of :data:`neuflow.options.BACKENDS`).

    ``"auto"``: ``"onnxruntime"`` when an ONNX file is given (``onnx``), else ``"openvino"`` for a
    CPU run when OpenVINO is installed and ``prefer_openvino`` (or ``precision="int8"``, which only
    OpenVINO runs), else ``"torch"``.
    """
    check_choice("backend", backend, BACKENDS)
    if backend != "auto":
        return backend
    if onnx:
        return "onnxruntime"
    if precision == "int8" and device.type == "cpu":
        return "openvino"
    return "openvino" if device.type == "cpu" and prefer_openvino and openvino_available() else "torch"


def as_backend(model: Any, *, device: str | torch.device | None = None) -> FlowBackend:
    """``model`` as a :class:`FlowBackend`: a backend as is, a NeuFlow (any ``torch.nn.Module``) as an
    fp32 :class:`TorchBackend` that runs it where it is, any other callable as a :class:`FunctionBackend`."""
    if isinstance(model, FlowBackend):
        return model
    if isinstance(model, torch.nn.Module):
        return TorchBackend(model, precision="fp32", cast="autocast")
    if callable(model):
        return FunctionBackend(model, device=device)
    raise InputError(f"model must be a neuflow.NeuFlow, a backend or a flow function, got {type(model).__name__}")


def open_backend(model: Any = None, *, weights: str | os.PathLike | None = None, onnx: str | os.PathLike | None = None,
                 backend: str = "auto", device: str | torch.device | None = None, precision: Precision = "auto",
                 prefer_openvino: bool = True, lazy_openvino: bool = False, weak_model: bool = False) -> FlowBackend:
    """The backend a call path runs, with its backend, device and precision resolved once.

    Args:
        model: a :class:`~neuflow.NeuFlow`, a ready :class:`FlowBackend` (used as is), any flow
            function ``(img0, img1) -> flow``, or None to load ``weights`` (or ``onnx``).
        weights: checkpoint for a model loaded here; None = the bundled default weights.
        onnx: an ONNX file (from ``neuflow export onnx``) for the ``onnxruntime`` backend.
        backend: one of :data:`neuflow.options.BACKENDS`; see :func:`resolve_backend`. A ready
            backend or a flow function is run as given, whatever this says.
        device: where to run; default: the model's device, or cuda when available for a loaded model.
        precision: ``"auto"`` or a precision; resolved for the device (see :mod:`neuflow.precision`).
        prefer_openvino: let ``"auto"`` pick OpenVINO on the CPU (``neuflow infer`` does for long inputs only).
        lazy_openvino: where ``"auto"`` picks OpenVINO (not for int8), return a
            :class:`~neuflow.backends.switching.SwitchingBackend`: PyTorch until a size has been called
            often enough to pay for its compilation (:func:`neuflow.estimate_flow`'s default).
        weak_model: hold a given ``model`` that PyTorch runs as is through a weak reference (see
            :class:`TorchBackend`): for the API's cache (:mod:`.cache`), which must not keep it alive.
    """
    check_choice("backend", backend, BACKENDS)
    if model is not None and (weights is not None or onnx is not None):
        raise InputError("give model or weights, not both")
    if onnx is not None:
        if weights is not None:
            raise InputError("give --weights (PyTorch) or --onnx (ONNX Runtime), not both")
        if backend not in ("auto", "onnxruntime"):
            raise InputError(f"an ONNX file runs with backend 'onnxruntime', got backend {backend!r}")
        from .onnx import OnnxFlowModel

        model = OnnxFlowModel(onnx)
    if isinstance(model, FlowBackend) or (model is not None and not isinstance(model, torch.nn.Module)):
        ready = as_backend(model, device=device)
        if precision not in ("auto", ready.precision):
            raise InputError(f"precision={precision!r} needs a PyTorch model; the given {ready.name} model runs in "
                             f"{ready.precision}, as built")
        return ready
    if backend == "onnxruntime":
        raise InputError("backend 'onnxruntime' needs an ONNX file (--onnx FILE) or an OnnxFlowModel")
    given_model = model
    if model is None:
        from ..checkpoint import load_model

        dev = resolve_device(device)  # resolved once for this call path
        model = load_model(weights, device=dev)
    else:
        dev = resolve_device(device) if device is not None else next(model.parameters()).device
    if precision == "int8" and (backend == "torch" or dev.type != "cpu"):
        raise InputError(f"precision 'int8' runs on the OpenVINO backend on the CPU; got backend {backend!r} on "
                         f"{str(dev)!r}: use backend 'openvino' (or 'auto') on the CPU, or 'bf16' / 'fp16' with "
                         "PyTorch")
    if resolve_backend(backend, dev, prefer_openvino=prefer_openvino, precision=precision) == "openvino":
        if dev.type != "cpu":
            raise InputError(f"backend 'openvino' runs on the CPU; got device {str(device or dev)!r}")
        from .openvino import OpenVinoFlowModel

        if lazy_openvino and backend == "auto" and precision != "int8":
            return _switching(model, dev, precision, loaded=given_model is None,
                              weak_model=weak_model and given_model is not None)
        return OpenVinoFlowModel(model, precision=precision)
    return TorchBackend(model, device=dev, precision=precision, weak_model=weak_model and given_model is not None)


def _switching(model: torch.nn.Module, device: torch.device, precision: Precision, *, loaded: bool,
               weak_model: bool) -> FlowBackend:
    """PyTorch now, OpenVINO for sizes called often (:mod:`.switching`). A model loaded here is kept
    for the later compilation; a caller's model only through a weak reference (it may be gone by then),
    and with ``weak_model`` PyTorch's hold on it is weak too."""
    import weakref

    from .openvino import OpenVinoFlowModel
    from .switching import SwitchingBackend

    ref = (lambda m=model: m) if loaded else weakref.ref(model)

    def make() -> FlowBackend | None:
        source = ref()
        return None if source is None else OpenVinoFlowModel(source, precision=precision)
    return SwitchingBackend(TorchBackend(model, device=device, precision=precision, weak_model=weak_model), make)
