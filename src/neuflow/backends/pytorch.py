"""The PyTorch backend: a :class:`~neuflow.NeuFlow` on a device, in a precision."""

from __future__ import annotations

import contextlib
import copy
import weakref
from typing import Iterator, Literal

import torch
from torch import Tensor

from ..errors import InputError
from ..models import FrameFeatures, NeuFlow
from ..options import COMPUTE_PRECISIONS, DTYPES, FLOW_OUTPUTS, PadMode, Precision, check_choice
from ..precision import (autocast, prepare_for_inference, resolve_device, resolve_precision,
                         warn_if_emulated_bf16)
from .base import FlowBackend

#: ``"weights"``: run a copy whose weights are in the precision (channels-last; the fast path).
#: ``"autocast"``: run the model itself, float32 weights, under ``torch.autocast`` (evaluation, training).
CastMode = Literal["weights", "autocast"]


class TorchBackend(FlowBackend):
    """A NeuFlow run by PyTorch.

    Args:
        model: the network: a :class:`~neuflow.NeuFlow`, or a module with its call signature
            (``forward(img0, img1, *, output, padding) -> list of flows``). With ``cast="weights"``
            it is used as is when its weights already are in the resolved precision on ``device``,
            else a converted copy is run (:func:`~neuflow.precision.prepare_for_inference`; the
            given model is never changed); with ``cast="autocast"`` it is always used as is.
        device: where to run; None: the model's device.
        precision: ``"auto"`` (resolved for the device, see :mod:`neuflow.precision`), ``"fp32"``,
            ``"bf16"`` or ``"fp16"`` (CUDA).
        cast: how the precision is applied, see :data:`CastMode`.
        weak_model: hold ``model`` through a weak reference where it is run as is (a converted copy
            is always held): for a cache that must not keep a caller's model alive
            (:mod:`neuflow.backends.cache`). Calls after the model is gone raise ``RuntimeError``.

    Every call runs in inference mode and eval mode. A model found in train mode is run as an
    eval-mode copy made for that call: the caller's model (its mode, its BatchNorm running
    statistics) is never changed, so threads may share one model.

    Example:
        >>> backend = TorchBackend(neuflow.neuflow_test(), device="cpu", precision="fp32")  # doctest: +SKIP
        >>> flow = backend.pair(img0, img1)[-1]  # doctest: +SKIP
    """

    name = "torch"
    streaming = True
    outputs = FLOW_OUTPUTS

    def __init__(self, model: NeuFlow, *, device: str | torch.device | None = None, precision: Precision = "auto",
                 cast: CastMode = "weights", weak_model: bool = False) -> None:
        if not isinstance(model, torch.nn.Module):
            raise InputError(f"model must be a neuflow.NeuFlow (a torch.nn.Module), got {type(model).__name__}")
        check_choice("cast", cast, ("weights", "autocast"))
        param = next(model.parameters())
        self.device = resolve_device(device) if device is not None else param.device
        if cast == "autocast":
            self.precision = "fp32" if precision == "auto" else precision
            check_choice("precision", self.precision, COMPUTE_PRECISIONS)
            warn_if_emulated_bf16(self.precision, self.device)
            if param.device != self.device:
                raise InputError(f"the model is on {param.device}; with cast='autocast' it runs where it is, "
                                 f"not on {self.device}")
        else:
            self.precision = resolve_precision(precision, self.device)
            if not (param.dtype == DTYPES[self.precision] and param.device == self.device):
                model = prepare_for_inference(model, precision=self.precision, device=self.device)  # a copy
                weak_model = False  # the copy is this backend's own
        self.cast = cast
        self._network: NeuFlow | weakref.ref = weakref.ref(model) if weak_model else model

    @property
    def network(self) -> NeuFlow:
        """The network this backend runs (the model itself, or its converted copy)."""
        if not isinstance(self._network, weakref.ref):
            return self._network
        net = self._network()
        if net is None:
            raise RuntimeError("the model of this TorchBackend has been deleted (it was held weakly)")
        return net

    @contextlib.contextmanager
    def _running(self) -> Iterator[NeuFlow]:
        """Inference mode and autocast where asked for; yields the network in eval mode (an eval-mode
        copy when the model is in train mode: the model itself is never switched or changed)."""
        net = self.network
        if net.training:  # checked on every call: the caller may switch its model between calls
            net = copy.deepcopy(net).eval()
        with torch.inference_mode():
            if self.cast == "autocast":
                with autocast(self.precision, self.device):  # type: ignore[arg-type]
                    yield net
            else:
                yield net

    def pair(self, img0: Tensor, img1: Tensor, *, output: str = "full", padding: PadMode = "sintel") -> list[Tensor]:
        """As :meth:`neuflow.NeuFlow.forward` in eval mode, for ``output="full"`` or ``"s8"``."""
        check_choice("output", output, self.outputs)
        with self._running() as net:
            return net(img0, img1, output=output, padding=padding)

    def encode(self, img: Tensor, *, padding: PadMode = "sintel", context: bool = True) -> FrameFeatures:
        """As :meth:`neuflow.NeuFlow.encode`."""
        with self._running() as net:
            return net.encode(img, padding=padding, context=context)

    def decode(self, frame0: FrameFeatures, frame1: FrameFeatures, *, output: str = "full") -> list[Tensor]:
        """As :meth:`neuflow.NeuFlow.decode`, for ``output="full"`` or ``"s8"``."""
        check_choice("output", output, self.outputs)
        with self._running() as net:
            return net.decode(frame0, frame1, output=output)
