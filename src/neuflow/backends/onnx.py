"""The ONNX Runtime backend: a file written by :func:`neuflow.inference.export.export_onnx`, run by ONNX Runtime.

``onnx`` and ``onnxruntime`` are optional (``pip install 'neuflow[onnx]'``).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from ..core.checks import check_finite_flow
from ..core.errors import FileFormatError, InputError, MissingDependencyError, MissingFileError, ModelOutputError
from ..models import FrameFeatures, NeuFlow, Padding
from ..core.options import PadMode
from .base import FlowBackend, check_output


def import_onnx() -> tuple[Any, Any]:
    """The ``onnx`` and ``onnxruntime`` modules, or :class:`MissingDependencyError` saying how to install them."""
    try:
        import onnx
        import onnxruntime
    except ImportError as exc:
        raise MissingDependencyError(f"ONNX export and ONNX Runtime inference need the onnx and onnxruntime packages "
                                     f"({exc.name} is missing); install them with: pip install 'neuflow[onnx]'"
                                     ) from exc
    return onnx, onnxruntime


def resize_hint(size: tuple[int, int], export_size: tuple[int, int]) -> str:
    """How to run ``size`` images through a static export made for ``export_size`` (both ``(H, W)``)."""
    from ..core.checks import resized_size

    (h, w), (eh, ew) = size, export_size
    options = []
    if max(eh, ew) <= max(h, w):  # max_side only shrinks
        options.append(f"max_side={max(eh, ew)}")
    options.append(f"scale={ew / w:.6g}")
    for option in options:
        name, value = option.split("=")
        kwargs = {name: int(value) if name == "max_side" else float(value)}
        try:
            if resized_size(h, w, **kwargs) == (eh, ew):
                flag = "--" + name.replace("_", "-")
                return f"resize the images with {option} ({flag} {value} on the command line)"
        except InputError:
            pass
    side = max(eh, ew)
    if side < max(h, w):  # keep the export's scale, take the images' aspect ratio
        nh, nw = resized_size(h, w, max_side=side)
        fits = (f"export for their aspect ratio (neuflow export onnx --height {nh} --width {nw}) and run with "
                f"--max-side {side}, or ")
    else:
        fits = f"export for their size (neuflow export onnx --height {h} --width {w}), or "
    return f"no resize turns {h}x{w} into {eh}x{ew} (another aspect ratio): {fits}export with --dynamic (any size)"


class OnnxBackend(FlowBackend):
    """An exported NeuFlow run by ONNX Runtime; called like the network: ``model(img0, img1) -> flow``.

    As a :class:`~neuflow.backends.FlowBackend` it gives the full-resolution flow only
    (``outputs == ("full",)``), has no encode/decode split (``streaming`` is False) and runs with
    the padding mode frozen into the file.

    Args:
        path: a file written by :func:`neuflow.inference.export.export_onnx`.
        providers: ONNX Runtime execution providers (default: all available).

    Shape:
        img0, img1: float ``[B, 3, H, W]`` RGB 0..255 tensors -> flow ``[B, 2, H, W]`` (CPU tensor).
        A static export needs exactly its ``input_size``; a dynamic one takes any size >= 32.

    Example:
        >>> model = OnnxBackend("flow.onnx")  # doctest: +SKIP
        >>> flow = estimate_flow(img0, img1, model=model)  # doctest: +SKIP
    """

    name = "onnxruntime"
    precision = "fp32"
    streaming = False
    outputs = ("full",)
    network = None
    device = torch.device("cpu")

    def __init__(self, path: str | os.PathLike, *, providers: list[str] | None = None) -> None:
        _, ort = import_onnx()
        self.path = Path(path)
        if not self.path.is_file():
            raise MissingFileError(f"ONNX file not found: {self.path}")
        try:
            self.session = ort.InferenceSession(str(self.path), providers=providers or ort.get_available_providers())
        except Exception as exc:  # onnxruntime raises its own (unexported) exception types
            raise FileFormatError(f"{self.path} is not a loadable ONNX model: {str(exc).strip()[:300]}") from exc
        inputs = {i.name: i for i in self.session.get_inputs()}
        outputs = self.session.get_outputs()
        shapes = {n: i.shape for n, i in inputs.items()}
        ok = (set(inputs) == {"img0", "img1"} and len(outputs) == 1 and outputs[0].name == "flow"
              and all(len(s) == 4 and s[1] == 3 and inputs[n].type == "tensor(float)" for n, s in shapes.items())
              and len(outputs[0].shape) == 4 and not (isinstance(outputs[0].shape[1], int)
                                                      and outputs[0].shape[1] != 2)
              and shapes["img0"] == shapes["img1"])
        if not ok:
            got = ", ".join(f"{n} {list(i.shape)} {i.type}" for n, i in inputs.items())
            out = ", ".join(f"{o.name} {list(o.shape)}" for o in outputs)
            raise FileFormatError(f"{self.path} is not a NeuFlow export: expected inputs img0, img1 float [B, 3, H, W] "
                                  f"and output flow [B, 2, H, W]; got inputs {got} and outputs {out}")
        dims = shapes["img0"]
        self.batch = dims[0] if isinstance(dims[0], int) else None
        static = all(isinstance(d, int) for d in dims[2:])
        #: ``(H, W)`` of a static export, None for a dynamic one.
        self.input_size = (dims[2], dims[3]) if static else None
        meta = self.session.get_modelmeta().custom_metadata_map
        self.padding = meta.get("neuflow_padding", "sintel")
        #: The family it was exported from (``neuflow_architecture``; files written before it was
        #: recorded are NeuFlow v1): what its memory estimate counts (:func:`~neuflow.backends.base.family`).
        self.architecture = meta.get("neuflow_architecture", "neuflow_v1")

    def __call__(self, img0: Tensor, img1: Tensor) -> Tensor:
        b, _, h, w = img0.shape
        if self.input_size is not None and (h, w) != self.input_size:
            raise InputError(f"{self.path} was exported for {self.input_size[0]}x{self.input_size[1]} inputs (H x W), "
                             f"got {h}x{w}; {resize_hint((h, w), self.input_size)}")
        # a static export pads inside its graph; a dynamic one only takes multiples of 16
        pad = Padding(0, 0, 0, 0) if self.input_size is not None else Padding.for_size(h, w, mode=self.padding,
                                                                                    divisor=NeuFlow.output_stride)
        x0 = pad.pad(img0.detach().float().cpu()).numpy()
        x1 = pad.pad(img1.detach().float().cpu()).numpy()
        step = b if self.batch is None else self.batch
        if b % step:
            raise InputError(f"{self.path} takes batches of {self.batch}, got {b} images")
        flows = [self._run(x0[i:i + step], x1[i:i + step]) for i in range(0, b, step)]
        return pad.crop(torch.from_numpy(np.concatenate(flows)))

    def _run(self, x0: np.ndarray, x1: np.ndarray) -> np.ndarray:
        """One ``session.run`` on padded inputs ``[b, 3, H, W]``; its flow must be ``[b, 2, H, W]`` and finite."""
        size = "x".join(map(str, x0.shape))
        try:
            (flow,) = self.session.run(["flow"], {"img0": x0, "img1": x1})
        except Exception as exc:  # onnxruntime raises its own (unexported) exception types
            text = (str(exc).strip().splitlines() or [type(exc).__name__])[0][:300]
            memory = any(s in text.lower() for s in ("allocate", "bad_alloc", "out of memory"))
            hint = (": out of memory; use smaller inputs (e.g. --max-side) or a machine with more memory"
                    if memory else "")
            raise ModelOutputError(f"{self.path}: ONNX Runtime failed on a {size} input{hint} ({text})") from None
        expected = (x0.shape[0], 2, *x0.shape[2:])
        if not isinstance(flow, np.ndarray) or tuple(flow.shape) != expected:
            got = list(flow.shape) if isinstance(flow, np.ndarray) else type(flow).__name__
            raise ModelOutputError(f"{self.path}: its flow output is {got} for a {size} input, expected "
                                   f"{list(expected)} (the flow of every input pixel): not a NeuFlow export")
        check_finite_flow(flow, f"{self.path} (ONNX Runtime, a {size} input)")
        return flow.astype(np.float32, copy=False)

    def pair(self, img0: Tensor, img1: Tensor, *, output: str = "full", padding: PadMode = "sintel") -> list[Tensor]:
        """``[flow]``; ``padding`` is the one frozen into the file (:attr:`padding`), whatever is passed."""
        check_output(self, output)
        return [self(img0, img1)]

    def encode(self, img: Tensor, *, padding: PadMode = "sintel", context: bool = True) -> FrameFeatures:
        raise InputError("an ONNX export has no encode/decode split (streaming is False)")

    def decode(self, frame0: FrameFeatures, frame1: FrameFeatures, *, output: str = "full") -> list[Tensor]:
        raise InputError("an ONNX export has no encode/decode split (streaming is False)")
