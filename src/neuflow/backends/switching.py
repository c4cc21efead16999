"""The default single-pair backend on a CPU with OpenVINO: PyTorch first, OpenVINO once it pays.

Compiling the network with OpenVINO for a size takes seconds (7-10 s at 384x512 on 2 busy
Sapphire Rapids cores with the ONNX export; about 1 s when the disk cache of
:mod:`neuflow.backends.openvino` already holds it), while
each call then saves 16-30 ms against the prepared bf16 PyTorch model. So a one-off
:func:`neuflow.estimate_flow` call runs PyTorch, and a size called :data:`SWITCH_AFTER` times
in one process (a loop) is compiled on that call and runs on OpenVINO from then on.
:meth:`SwitchingBackend.warm_up` compiles a size at once (``neuflow.warm_up``).

The two backends agree to bf16 rounding (EPE change under 0.1 %), so a loop may see the flows of
one pair move by a few hundredths of a pixel at the switch; pass ``backend="torch"`` or
``"openvino"`` for one backend throughout.
"""

from __future__ import annotations

import threading
from typing import Callable

import torch
from torch import Tensor

from ..models import FrameFeatures
from ..options import PadMode
from .base import FlowBackend
from .pytorch import TorchBackend

#: The call of a size (input shape, output, padding) from which OpenVINO runs it.
SWITCH_AFTER = 50


class SwitchingBackend(FlowBackend):
    """Pairs on ``torch`` until a size has been called ``switch_after`` times, then on the backend
    ``make_openvino()`` builds (once; None: stay on PyTorch). Stream calls (encode/decode) stay on
    PyTorch, so features never mix backends.

    Args:
        torch_backend: the PyTorch backend.
        make_openvino: builds the OpenVINO backend, or returns None (e.g. its model is gone).
        switch_after: see :data:`SWITCH_AFTER`.
    """

    name = "auto"
    streaming = True

    def __init__(self, torch_backend: TorchBackend, make_openvino: Callable[[], FlowBackend | None], *,
                 switch_after: int = SWITCH_AFTER) -> None:
        self.torch, self._make, self.switch_after = torch_backend, make_openvino, switch_after
        self.device: torch.device = torch_backend.device
        self.precision = torch_backend.precision
        self.outputs = torch_backend.outputs
        self.openvino: FlowBackend | None = None
        self._calls: dict[tuple, int] = {}
        self._compiled: set[tuple] = set()
        self._lock = threading.Lock()

    @property
    def network(self) -> torch.nn.Module:
        """The PyTorch network (that of ``torch_backend``)."""
        return self.torch.network

    def _openvino(self) -> FlowBackend | None:
        if self.openvino is None and self._make is not None:
            self.openvino, self._make = self._make(), None  # type: ignore[assignment]
        return self.openvino

    def warm_up(self, shape: tuple[int, ...], *, output: str = "full", padding: PadMode = "sintel") -> bool:
        """Compile ``shape`` ``[B, 3, H, W]`` now, so that its calls run on OpenVINO; False if no
        OpenVINO backend can be built."""
        with self._lock:
            ov = self._openvino()
            if ov is None:
                return False
            zeros = torch.zeros(shape)
            ov.pair(zeros, zeros, output=output, padding=padding)
            self._compiled.add((tuple(shape), output, padding))
            return True

    def pair(self, img0: Tensor, img1: Tensor, *, output: str = "full", padding: PadMode = "sintel") -> list[Tensor]:
        key = (tuple(img0.shape), output, padding)
        with self._lock:
            if key not in self._compiled:
                count = self._calls.get(key, 0) + 1
                self._calls[key] = count
                if count >= self.switch_after and self._openvino() is not None:
                    self._compiled.add(key)
            use_openvino = key in self._compiled
        if use_openvino:
            assert self.openvino is not None
            return self.openvino.pair(img0, img1, output=output, padding=padding)  # it has its own lock
        return self.torch.pair(img0, img1, output=output, padding=padding)

    def encode(self, img: Tensor, *, padding: PadMode = "sintel", context: bool = True) -> FrameFeatures:
        return self.torch.encode(img, padding=padding, context=context)

    def decode(self, frame0: FrameFeatures, frame1: FrameFeatures, *, output: str = "full") -> list[Tensor]:
        return self.torch.decode(frame0, frame1, output=output)
