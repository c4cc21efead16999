"""The one interface every inference backend offers: :class:`FlowBackend`.

A backend runs NeuFlow (or another flow method) on float RGB 0..255 image batches. What it can
do beyond the pair call is said by capability attributes, never found out by probing:

* ``streaming``: it has :meth:`~FlowBackend.encode` / :meth:`~FlowBackend.decode`, so a video
  costs one encode per frame (:class:`neuflow.FlowStream`); without it the stream keeps the
  previous image and runs pairs.
* ``outputs``: the flows it gives (``("full", "s8")``, or ``("full",)`` for an exported graph or
  a foreign method).
* ``network``: the PyTorch :class:`~neuflow.NeuFlow` it runs, for counting parameters and FLOPs
  (None when the network is opaque, e.g. an ONNX file).
"""

from __future__ import annotations

from typing import Callable, Protocol, runtime_checkable

import torch
from torch import Tensor

from ..core.errors import InputError
from ..models import FrameFeatures, NeuFlow, NeuFlowV2
from ..core.options import FLOW_OUTPUTS, PadMode, check_choice

#: A flow method other than NeuFlow: ``(img0, img1)`` ``[B, 3, H, W]`` 0..255 -> flow ``[B, 2, H, W]``.
FlowFn = Callable[[Tensor, Tensor], Tensor]


@runtime_checkable
class FlowBackend(Protocol):
    """What :func:`neuflow.estimate_flow`, :class:`neuflow.FlowStream`, ``neuflow infer``,
    :func:`neuflow.evaluation.evaluate.evaluate` and ``neuflow bench`` call.

    Attributes:
        name: ``"torch"``, ``"openvino"``, ``"onnxruntime"`` or ``"function"``.
        device: where the inputs go (outputs may come back on the CPU).
        precision: the concrete precision it computes in (``"fp32"``, ``"bf16"``, ``"fp16"``).
        streaming: :meth:`encode` and :meth:`decode` are available.
        outputs: the ``output=`` values :meth:`pair` accepts.
        network: the PyTorch network it runs, or None.

    Shape:
        ``pair(img0, img1)``: float ``[B, 3, H, W]`` RGB 0..255 -> a list of flows, the finest last:
        ``output="full"``: ``[B, 2, H, W]`` in pixels; ``"s8"``: the refined 1/8 flow
        ``[B, 2, H'/8, W'/8]`` on the padded grid, in 1/8-resolution pixels (as :meth:`NeuFlow.forward`
        in eval mode).
    """

    name: str
    device: torch.device
    precision: str
    streaming: bool
    outputs: tuple[str, ...]
    network: NeuFlow | None

    def pair(self, img0: Tensor, img1: Tensor, *, output: str = "full", padding: PadMode = "sintel") -> list[Tensor]:
        """The flow of each pair ``img0[i] -> img1[i]``; see the class's Shape section."""
        ...

    def encode(self, img: Tensor, *, padding: PadMode = "sintel", context: bool = True) -> FrameFeatures:
        """The per-frame features (only where ``streaming``), as :meth:`neuflow.NeuFlow.encode`."""
        ...

    def decode(self, frame0: FrameFeatures, frame1: FrameFeatures, *, output: str = "full") -> list[Tensor]:
        """The flow from two frames' features (only where ``streaming``), as :meth:`neuflow.NeuFlow.decode`."""
        ...


def family(backend: FlowBackend) -> str:
    """The NeuFlow family (``"neuflow_v1"`` or ``"neuflow_v2"``) a backend runs, for its memory
    estimate (:func:`neuflow.core.memory.inference_bytes`): its network's, an ONNX file's recorded
    ``architecture``, else ``"neuflow_v1"`` (a classical method, or another network, run as a backend)."""
    if backend.network is not None:
        return "neuflow_v2" if isinstance(backend.network, NeuFlowV2) else "neuflow_v1"
    return getattr(backend, "architecture", "neuflow_v1")


def check_output(backend: FlowBackend, output: str) -> None:
    """Raise :class:`InputError` if ``output`` is not one of :data:`neuflow.core.options.FLOW_OUTPUTS` or
    ``backend`` cannot give it."""
    check_choice("output", output, FLOW_OUTPUTS)
    if output not in backend.outputs:
        raise InputError(f"output={output!r} needs a NeuFlow backend (torch or openvino); the {backend.name} "
                         f"model gives {' and '.join(repr(o) for o in backend.outputs)} only")


class FunctionBackend(FlowBackend):
    """Any flow method ``fn(img0, img1) -> flow [B, 2, H, W]`` as a backend (full-resolution flow only).

    Args:
        fn: the method; it gets ``[B, 3, H, W]`` float 0..255 tensors on ``device``.
        device: where its inputs go (default: CPU).
    """

    name = "function"
    precision = "fp32"
    streaming = False
    outputs = ("full",)
    network = None

    def __init__(self, fn: FlowFn, *, device: str | torch.device | None = None) -> None:
        if not callable(fn):
            raise InputError(f"a flow method must be callable (img0, img1) -> flow, got {type(fn).__name__}")
        self.fn, self.device = fn, torch.device(device or "cpu")

    def pair(self, img0: Tensor, img1: Tensor, *, output: str = "full", padding: PadMode = "sintel") -> list[Tensor]:
        check_output(self, output)
        return [self.fn(img0, img1)]

    def encode(self, img: Tensor, *, padding: PadMode = "sintel", context: bool = True) -> FrameFeatures:
        raise InputError("a flow function has no encode/decode split (streaming is False)")

    def decode(self, frame0: FrameFeatures, frame1: FrameFeatures, *, output: str = "full") -> list[Tensor]:
        raise InputError("a flow function has no encode/decode split (streaming is False)")
