"""ONNX export that proves itself, and an ONNX Runtime model that ``neuflow infer`` can run.

The exported graph has inputs ``img0``, ``img1`` (float32 ``[B, 3, H, W]``, RGB 0..255) and one
output ``flow`` (float32 ``[B, 2, H, W]``, pixels). ``onnx`` and ``onnxruntime`` are optional
(``pip install 'neuflow[onnx]'``).

What does and does not export (torch 2.13, TorchScript-based exporter, opset 17):

* ``F.scaled_dot_product_attention`` (as MatMul/Softmax) and ``F.grid_sample`` (ONNX
  ``GridSample``, opset >= 16) export.
* The fast tiled :func:`neuflow.models.refine.local_correlation` uses strided views
  (``Tensor.unfold``, ``as_strided``) that ONNX lacks, so during export it switches to
  :func:`~neuflow.models.refine.local_correlation_gather`: the same tiled matrix products with the
  windows cut by slices and the diagonals taken by a gather (the same numbers).
* The padding to a multiple of 16 is computed from Python integers (``Padding.for_size``) and is
  therefore frozen into the graph at the traced size. So a static export is exact for its size,
  and a dynamic export is traced at a multiple of 16 and valid for inputs whose sides are
  multiples of 16; :class:`OnnxFlowModel` pads other sizes on the host with the same replicate
  padding and crops the flow, so any size >= 32 works. (The
torch.export-based exporter, torch's default, needs the ``onnxscript`` package and is not used.)
"""

from __future__ import annotations

import io
import os
import warnings
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn as nn
from torch import Tensor

from ._fileio import atomic_path
from .errors import ExportError, FileFormatError, InputError, MissingFileError
from .models import NeuFlow, Padding

#: Largest accepted difference between ONNX Runtime and PyTorch, in pixels of flow.
TOLERANCE_PX = 1e-3
_DIVISOR = 16


@dataclass(frozen=True)
class ExportReport:
    """What :func:`export_onnx` wrote and measured.

    Attributes:
        path: the ONNX file.
        sizes: the ``(H, W)`` sizes compared between ONNX Runtime and PyTorch.
        max_abs_diff: largest ``|flow_onnx - flow_torch|`` in pixels over those sizes (None if not checked).
    """

    path: Path
    sizes: tuple[tuple[int, int], ...]
    max_abs_diff: float | None


class _FlowOnly(nn.Module):
    """``(img0, img1) -> flow [B, 2, H, W]``: the finest flow only, fixed padding mode."""

    def __init__(self, model: NeuFlow, padding: str) -> None:
        super().__init__()
        self.model, self.padding = model, padding

    def forward(self, img0: Tensor, img1: Tensor) -> Tensor:
        return self.model(img0, img1, padding=self.padding)[-1]


def _import_onnx():
    try:
        import onnx
        import onnxruntime
    except ImportError as exc:
        raise MissingFileError(f"ONNX export and ONNX Runtime inference need the onnx and onnxruntime packages "
                               f"({exc.name} is missing); install them with: pip install 'neuflow[onnx]'") from exc
    return onnx, onnxruntime


def _round_up(n: int) -> int:
    return -(-n // _DIVISOR) * _DIVISOR


def _real_pair(height: int, width: int) -> tuple[Tensor, Tensor]:
    """The bundled Motorcycle pair resized to ``height x width``, as ``[1, 3, H, W]`` float 0..255."""
    from .infer import demo_pair

    img0, img1, _, _ = demo_pair()
    return tuple(torch.from_numpy(cv2.resize(img, (width, height), interpolation=cv2.INTER_AREA)).permute(2, 0, 1)
                 .unsqueeze(0).float() for img in (img0, img1))


def export_onnx(model: NeuFlow, path: str | os.PathLike, *, height: int, width: int, dynamic: bool = False,
                opset: int = 17, padding: str = "sintel", check: bool = True) -> ExportReport:
    """Export ``model`` to ONNX, check the file and compare ONNX Runtime with PyTorch.

    Args:
        model: the network (moved to CPU float32 in eval mode for the export; not modified).
        path: the ``.onnx`` file to write (atomically: it appears only once the checks pass).
        height, width: input size of a static export; for ``dynamic`` the size the parity check
            runs at (the graph is traced at the next multiple of 16).
        dynamic: export with symbolic batch, height and width (see the module docstring).
        opset: ONNX opset, at least 16 (``GridSample``).
        padding: ``"sintel"`` or ``"kitti"`` padding, frozen into the file.
        check: run ``onnx.checker`` and compare ONNX Runtime with PyTorch on the bundled real pair
            (and, for ``dynamic``, at two more sizes); raise :class:`ExportError` if any flow
            differs by more than 1e-3 px.

    Returns:
        an :class:`ExportReport`.

    Example:
        >>> report = export_onnx(neuflow.neuflow_test(), "flow.onnx", height=64, width=96)  # doctest: +SKIP
        >>> report.max_abs_diff < 1e-3  # doctest: +SKIP
        True
    """
    onnx, _ = _import_onnx()
    if not isinstance(model, NeuFlow):
        raise InputError(f"model must be a neuflow.NeuFlow, got {type(model).__name__}")
    if opset < 16:
        raise InputError(f"opset must be >= 16 (grid_sample needs ONNX GridSample), got {opset}")
    if padding not in ("sintel", "kitti"):
        raise InputError(f"padding must be 'sintel' or 'kitti', got {padding!r}")
    if min(height, width) < 32:
        raise InputError(f"height and width must be at least 32, got {height}x{width}")
    path = Path(path)
    if path.suffix.lower() != ".onnx":
        raise InputError(f"the output file must end in .onnx, got {path}")
    net = _FlowOnly(cpu_copy(model), padding).eval()
    trace_size = (_round_up(height), _round_up(width)) if dynamic else (height, width)
    example = tuple(torch.zeros(1, 3, *trace_size) for _ in range(2))
    axes = {name: {0: "batch", 2: "height", 3: "width"} for name in ("img0", "img1", "flow")}
    with atomic_path(path) as tmp:
        onnx_export(net, example, tmp, input_names=["img0", "img1"], output_names=["flow"], opset=opset,
                    dynamic_axes=axes if dynamic else None)
        proto = onnx.load(str(tmp))
        for key, value in (("neuflow_padding", padding), ("neuflow_dynamic", str(int(dynamic)))):
            entry = proto.metadata_props.add()
            entry.key, entry.value = key, value
        onnx.save(proto, str(tmp))
        if not check:
            return ExportReport(path, (), None)
        onnx.checker.check_model(str(tmp))
        sizes = [(height, width)]
        if dynamic:
            sizes += [trace_size, (trace_size[0] + 16, trace_size[1] + 32)]
        worst = max(_parity(net, OnnxFlowModel(tmp), size) for size in dict.fromkeys(sizes))
        if not worst <= TOLERANCE_PX:
            raise ExportError(f"ONNX Runtime and PyTorch differ by up to {worst:.2e} px (tolerance {TOLERANCE_PX} px) "
                              f"at sizes {sizes}; {path} was not written")
    return ExportReport(path, tuple(dict.fromkeys(sizes)), worst)


def onnx_export(module: nn.Module, example: tuple[Tensor, ...], path: str | os.PathLike | io.BytesIO, *,
                input_names: list[str],
                output_names: list[str] | None, opset: int = 17, dynamic_axes: dict | None = None) -> None:
    """``torch.onnx.export`` (TorchScript exporter) with the warnings that this model triggers silenced."""
    with warnings.catch_warnings():
        # Known and accounted for (module docstring): the shape checks and the padding become
        # constants of the trace; the legacy exporter announces its deprecation.
        warnings.simplefilter("ignore", torch.jit.TracerWarning)
        warnings.simplefilter("ignore", DeprecationWarning)
        warnings.simplefilter("ignore", FutureWarning)
        warnings.filterwarnings("ignore", message="Constant folding - Only steps=1")  # a Slice left unfolded
        target = path if hasattr(path, "write") else str(path)  # a file object (io.BytesIO) or a path
        torch.onnx.export(module, example, target, input_names=input_names, output_names=output_names,
                          opset_version=opset, dynamo=False, dynamic_axes=dynamic_axes)


def cpu_copy(model: NeuFlow) -> NeuFlow:
    """A float32 CPU copy of ``model`` in eval mode."""
    copy = NeuFlow(**model.config)
    copy.load_state_dict({k: v.detach().float().cpu() for k, v in model.state_dict().items()})
    return copy.eval()


def _parity(net: nn.Module, onnx_model: "OnnxFlowModel", size: tuple[int, int]) -> float:
    img0, img1 = _real_pair(*size)
    with torch.inference_mode():
        ref = net(img0, img1)
    return float((onnx_model(img0, img1) - ref).abs().max())


class OnnxFlowModel:
    """An exported NeuFlow run by ONNX Runtime; called like the network: ``model(img0, img1) -> flow``.

    Args:
        path: a file written by :func:`export_onnx`.
        providers: ONNX Runtime execution providers (default: all available).

    Shape:
        img0, img1: float ``[B, 3, H, W]`` RGB 0..255 tensors -> flow ``[B, 2, H, W]`` (CPU tensor).
        A static export needs exactly its ``input_size``; a dynamic one takes any size >= 32.

    Example:
        >>> model = OnnxFlowModel("flow.onnx")  # doctest: +SKIP
        >>> flow = estimate_flow(img0, img1, model=model)  # doctest: +SKIP
    """

    def __init__(self, path: str | os.PathLike, *, providers: list[str] | None = None) -> None:
        _, ort = _import_onnx()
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

    def __call__(self, img0: Tensor, img1: Tensor) -> Tensor:
        b, _, h, w = img0.shape
        if self.input_size is not None and (h, w) != self.input_size:
            raise InputError(f"{self.path} was exported for {self.input_size[0]}x{self.input_size[1]} inputs (H x W), "
                             f"got {h}x{w}; resize the images (max_side/scale, --max-side/--scale) or export "
                             "with --dynamic")
        # a static export pads inside its graph; a dynamic one only takes multiples of 16
        pad = Padding(0, 0, 0, 0) if self.input_size is not None else Padding.for_size(h, w, mode=self.padding)
        x0 = pad.pad(img0.detach().float().cpu()).numpy()
        x1 = pad.pad(img1.detach().float().cpu()).numpy()
        step = b if self.batch is None else self.batch
        if b % step:
            raise InputError(f"{self.path} takes batches of {self.batch}, got {b} images")
        flows = [self.session.run(["flow"], {"img0": x0[i:i + step], "img1": x1[i:i + step]})[0]
                 for i in range(0, b, step)]
        return pad.crop(torch.from_numpy(np.concatenate(flows)))
