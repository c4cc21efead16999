"""The notebook API: :func:`estimate_flow` for a pair of images, :class:`FlowStream` for a video.

Images go in as NumPy ``uint8 [H, W, 3]`` RGB arrays (what :func:`neuflow.io.read_image`
returns) or as torch tensors ``[3, H, W]`` / ``[1, 3, H, W]`` with values 0..255; flows come back
as NumPy ``float32 [H, W, 2]`` in pixels of the input image (channel 0 = x, 1 = y).
"""

from __future__ import annotations

import contextlib
import os
from typing import Any, Iterator, Literal, Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from ._checks import MIN_SIDE
from ._memory import available_bytes, gib, inference_bytes
from .errors import InputError
from .models import FrameFeatures, Padding
from .precision import PRECISIONS, Precision, prepare_for_inference, resolve_device, resolve_precision

FlowOutput = Literal["full", "s8"]


def to_image_tensor(image: Any, name: str = "image") -> Tensor:
    """Convert one image to the model's input layout.

    Args:
        image: NumPy ``[H, W, 3]`` RGB, uint8 or float with values 0..255; or a tensor
            ``[3, H, W]`` or ``[1, 3, H, W]``, uint8 or float 0..255.
        name: how error messages call the argument.

    Returns:
        tensor ``[1, 3, H, W]``, uint8 or float as given, on the input's device for tensors and on
        the CPU for arrays (a view where possible: nothing is copied yet).
    """
    if isinstance(image, np.ndarray):
        if image.ndim != 3 or image.shape[2] != 3:
            raise InputError(f"{name} must be a NumPy array of shape [H, W, 3] (RGB), got shape {list(image.shape)}")
        if image.dtype != np.uint8 and not np.issubdtype(image.dtype, np.floating):
            raise InputError(f"{name} must be uint8 (or float with values 0..255), got dtype {image.dtype}")
        tensor = torch.from_numpy(np.ascontiguousarray(image)).permute(2, 0, 1).unsqueeze(0)
    elif isinstance(image, Tensor):
        tensor = image.unsqueeze(0) if image.dim() == 3 else image
        if tensor.dim() != 4 or tensor.shape[0] != 1 or tensor.shape[1] != 3:
            raise InputError(f"{name} must be a tensor of shape [3, H, W] or [1, 3, H, W], "
                             f"got shape {list(image.shape)}")
        if tensor.dtype != torch.uint8 and not tensor.is_floating_point():
            raise InputError(f"{name} must be uint8 (or float with values 0..255), got dtype {tensor.dtype}")
    else:
        raise InputError(f"{name} must be a NumPy array [H, W, 3] or a torch tensor [3, H, W], "
                         f"got {type(image).__name__}")
    if min(tensor.shape[-2:]) < 1:
        raise InputError(f"{name} is empty (shape {list(image.shape)})")
    return tensor


def resized_size(height: int, width: int, *, max_side: int | None = None,
                 scale: float | None = None) -> tuple[int, int]:
    """The ``(height, width)`` the network runs at: the input scaled by ``scale``, or shrunk so that its
    longer side is at most ``max_side`` (never enlarged by ``max_side``); at most one of the two."""
    if max_side is not None and scale is not None:
        raise InputError(f"give max_side or scale, not both (got max_side={max_side}, scale={scale})")
    factor = 1.0
    if scale is not None:
        if not (isinstance(scale, (int, float)) and np.isfinite(scale) and scale > 0):
            raise InputError(f"scale must be a positive number, got {scale!r}")
        factor = float(scale)
    elif max_side is not None:
        if not (isinstance(max_side, int) and max_side >= MIN_SIDE):
            raise InputError(f"max_side must be an integer >= {MIN_SIDE}, got {max_side!r}")
        factor = min(1.0, max_side / max(height, width))
    size = (max(1, round(height * factor)), max(1, round(width * factor)))
    if min(size) < MIN_SIDE:
        raise InputError(f"images must be at least {MIN_SIDE}x{MIN_SIDE} pixels (H x W) at the size the network "
                         f"runs at; {height}x{width} resized gives {size[0]}x{size[1]}")
    return size


def _resize_images(x: Tensor, size: tuple[int, int]) -> Tensor:
    if tuple(x.shape[-2:]) == size:
        return x
    return F.interpolate(x, size=size, mode="bilinear", align_corners=False, antialias=True)


def _resize_flow(flow: Tensor, size: tuple[int, int]) -> Tensor:
    """Resize a flow ``[B, 2, h, w]`` to ``size`` and rescale its vectors to the new pixel units."""
    h, w = flow.shape[-2:]
    if (h, w) == size:
        return flow
    flow = F.interpolate(flow, size=size, mode="bilinear", align_corners=False)
    return flow * torch.tensor([size[1] / w, size[0] / h], device=flow.device, dtype=flow.dtype).view(1, 2, 1, 1)


BACKENDS = ("torch", "openvino", "auto")


def openvino_available() -> bool:
    """True if the optional ``openvino`` package can be imported."""
    import importlib.util

    return importlib.util.find_spec("openvino") is not None


def resolve_backend(backend: str, device: str | torch.device | None, model: Any = None) -> str:
    """``"auto"`` -> ``"openvino"`` for a CPU run when OpenVINO is installed, else ``"torch"``."""
    if backend not in BACKENDS:
        raise InputError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    if backend != "auto":
        return backend
    if device is None and model is not None:
        device = next(model.parameters()).device
    on_cpu = resolve_device(device).type == "cpu"
    return "openvino" if on_cpu and openvino_available() else "torch"


class _Runner:
    """What :func:`estimate_flow` and :class:`FlowStream` share: model, device, precision, resizing."""

    def __init__(self, model: Any, weights: str | os.PathLike | None, device: str | torch.device | None,
                 precision: Precision, output: FlowOutput, max_side: int | None, scale: float | None,
                 padding: str, backend: str = "torch") -> None:
        if precision not in PRECISIONS:
            raise InputError(f"precision must be one of {', '.join(PRECISIONS)}, got {precision!r}")
        if output not in ("full", "s8"):
            raise InputError(f"output must be 'full' or 's8', got {output!r}")
        if padding not in ("sintel", "kitti"):
            raise InputError(f"padding must be 'sintel' or 'kitti', got {padding!r}")
        resized_size(1024, 1024, max_side=max_side, scale=scale)  # validate the options early
        if model is None:
            from .checkpoint import load_model

            model = load_model(weights, device=resolve_device(device))
        elif weights is not None:
            raise InputError("give model or weights, not both")
        if backend not in BACKENDS:
            raise InputError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
        if isinstance(model, torch.nn.Module) and resolve_backend(backend, device, model) == "openvino":
            from .openvino_model import OpenVinoFlowModel

            if device is not None and torch.device(device).type != "cpu":
                raise InputError(f"backend 'openvino' runs on the CPU; got device {str(device)!r}")
            model = OpenVinoFlowModel(model, precision=precision)
        self.is_torch = isinstance(model, torch.nn.Module)
        #: the model has encode/decode and both outputs (PyTorch or OpenVINO), not only pairs -> full flow
        self.staged = self.is_torch or getattr(model, "is_compiled", False)
        if self.is_torch:
            param = next(model.parameters())
            self.device = resolve_device(device) if device is not None else param.device
            precision = resolve_precision(precision, self.device)
            if not (precision == "fp32" and param.dtype == torch.float32 and param.device == self.device):
                model = prepare_for_inference(model, precision=precision, device=self.device)  # a copy
        elif self.staged:
            self.device = torch.device("cpu")
        else:
            if output != "full":
                raise InputError(f"output={output!r} needs a PyTorch model; an exported model gives the full flow")
            if precision not in ("fp32", "auto"):
                raise InputError(f"precision={precision!r} needs a PyTorch model; an exported model runs as exported")
            self.device = torch.device("cpu")
        self.model, self.output = model, output
        self.max_side, self.scale, self.padding = max_side, scale, padding

    @contextlib.contextmanager
    def context(self) -> Iterator[None]:
        """Inference mode, and eval mode (restored afterwards)."""
        was_training = self.is_torch and self.model.training
        if was_training:
            self.model.eval()
        try:
            with torch.inference_mode():
                yield
        finally:
            if was_training:
                self.model.train()

    def prepare(self, images: Sequence[Any], names: Sequence[str]) -> tuple[Tensor, tuple[int, int]]:
        """Images -> (one batch ``[N, 3, h, w]`` on the device at the network's size, input ``(H, W)``)."""
        tensors = [to_image_tensor(img, name) for img, name in zip(images, names)]
        shapes = {tuple(t.shape[-2:]) for t in tensors}
        if len(shapes) > 1:
            listing = ", ".join(f"{n}: {tuple(t.shape[-2:])}" for n, t in zip(names, tensors))
            raise InputError(f"all images must have the same size (H, W); got {listing}")
        size = (int(tensors[0].shape[-2]), int(tensors[0].shape[-1]))
        net_size = resized_size(*size, max_side=self.max_side, scale=self.scale)
        self._check_memory(len(tensors), size, net_size)
        x = torch.cat([t.to(self.device).float() for t in tensors], dim=0)
        for name, image in zip(names, x):
            if not bool(torch.isfinite(image.sum())):
                raise InputError(f"{name} contains NaN or infinite values")
        return _resize_images(x, net_size), size

    def _check_memory(self, n_images: int, size: tuple[int, int], net_size: tuple[int, int]) -> None:
        """Refuse inputs whose conversion and network pass would not fit in the device's memory."""
        need = n_images * (size[0] * size[1] * 3 * 4) + inference_bytes(max(n_images - 1, 1), *net_size)
        have = available_bytes(self.device)
        if have is not None and need > have:
            raise InputError(
                f"{size[0]}x{size[1]} images (network input {net_size[0]}x{net_size[1]}) need about {gib(need)} "
                f"of memory on {self.device}, but only {gib(have)} is available; shrink them with max_side=... or "
                f"scale=... (--max-side / --scale on the command line)")

    def to_numpy(self, flow: Tensor, size: tuple[int, int]) -> list[np.ndarray]:
        """Flows ``[N, 2, h, w]`` at network size -> N arrays ``[H, W, 2]`` at the input size."""
        flow = _resize_flow(flow.float(), size)
        return [f.permute(1, 2, 0).cpu().numpy().astype(np.float32) for f in flow]

    def full_flow(self, flows: list[Tensor], height: int, width: int) -> Tensor:
        """The model's output list -> the flow ``[N, 2, h, w]`` in pixels at network size."""
        if self.output == "full":
            return flows[-1]
        # 's8': skip the convex upsampler; bilinear x8 as the official train-mode path, then crop.
        factor = self.model.config["upsample_factor"]
        up = factor * F.interpolate(flows[0].float(), scale_factor=float(factor), mode="bilinear", align_corners=True)
        return Padding.for_size(height, width, mode=self.padding).crop(up)

    def pair_flow(self, x0: Tensor, x1: Tensor) -> Tensor:
        """Flow ``[N, 2, h, w]`` for a batch of pairs at network size."""
        if not self.staged:
            return self.model(x0, x1)
        flows = self.model(x0, x1, output=self.output, padding=self.padding)
        return self.full_flow(flows, *x0.shape[-2:])


def estimate_flow(img0: Any, img1: Any, *, model: Any = None, weights: str | os.PathLike | None = None,
                  device: str | torch.device | None = None, precision: Precision = "auto",
                  output: FlowOutput = "full", max_side: int | None = None, scale: float | None = None,
                  padding: str = "sintel", backend: str = "torch") -> np.ndarray:
    """Optical flow from ``img0`` to ``img1``.

    Args:
        img0, img1: NumPy ``uint8 [H, W, 3]`` RGB (e.g. from :func:`neuflow.io.read_image`), or
            tensors ``[3, H, W]`` / ``[1, 3, H, W]`` with values 0..255; same size, at least 32x32.
        model: a loaded :class:`~neuflow.NeuFlow` (or :class:`neuflow.export.OnnxFlowModel`). Pass
            one when calling repeatedly; None loads ``weights``.
        weights: checkpoint path for a model loaded on the fly; None = the bundled default weights.
        device: where to run; default: the model's device, or cuda when available for a new model.
        precision: ``"auto"`` (default: the fastest measured for the device, bf16 on CPUs with
            AMX/AVX512-BF16, fp16 on CUDA, else fp32), ``"fp32"``, ``"bf16"`` or ``"fp16"`` (CUDA);
            see :mod:`neuflow.precision`. A model whose weights are in another dtype or
            on another device is run as a converted copy (the given model is not changed).
        output: ``"full"`` (convex upsampling, the model's output) or ``"s8"`` (the 1/8 flow
            upsampled bilinearly: faster, blurrier edges). Both return the input resolution.
        max_side: shrink the images so that the longer side is at most this before the network
            (the flow is resized back and its vectors rescaled).
        scale: resize the images by this factor instead (e.g. 0.5).
        padding: ``"sintel"`` (even) or ``"kitti"`` (bottom) padding to a multiple of 16.
        backend: ``"torch"`` (default), ``"openvino"`` (the network compiled by OpenVINO, CPU
            only: the fastest CPU path, but each new input size costs a few seconds of compilation
            on the first call; see :mod:`neuflow.openvino_model`) or ``"auto"`` (OpenVINO on the
            CPU when it is installed, else PyTorch). For repeated calls with OpenVINO, pass
            ``model=OpenVinoFlowModel(...)`` or use :class:`FlowStream`, which keep the compiled graphs.

    Returns:
        float32 ``[H, W, 2]`` flow in pixels of the input images (channel 0 = x, 1 = y).

    Example:
        >>> import neuflow, numpy as np
        >>> img0 = np.random.randint(0, 255, (64, 96, 3), np.uint8)
        >>> flow = estimate_flow(img0, np.roll(img0, 2, axis=1), model=neuflow.neuflow_test(), device="cpu")
        >>> flow.shape, flow.dtype
        ((64, 96, 2), dtype('float32'))
    """
    runner = _Runner(model, weights, device, precision, output, max_side, scale, padding, backend)
    x, size = runner.prepare([img0, img1], ["img0", "img1"])
    with runner.context():
        flow = runner.pair_flow(x[:1], x[1:])
    return runner.to_numpy(flow, size)[0]


def _cat_features(parts: Sequence[FrameFeatures]) -> FrameFeatures:
    ctx = [p.context for p in parts]
    return FrameFeatures(s8=torch.cat([p.s8 for p in parts]), s16=torch.cat([p.s16 for p in parts]),
                         context=None if any(c is None for c in ctx) else torch.cat(ctx),
                         padding=parts[0].padding)


def _slice_features(f: FrameFeatures, index: slice) -> FrameFeatures:
    return FrameFeatures(s8=f.s8[index], s16=f.s16[index], context=None if f.context is None else f.context[index],
                         padding=f.padding)


class FlowStream:
    """Flow of a live stream or video: push frames one at a time, get the flow from the previous one.

    The per-frame part of the network (backbone, upsampler context) runs once per frame and is
    reused for the next pair, so a stream costs one encode and one decode per frame instead of
    two encodes. The flows equal :func:`estimate_flow` on each consecutive pair.

    Args: as :func:`estimate_flow` (``model``, ``weights``, ``device``, ``precision``, ``output``,
        ``max_side``, ``scale``, ``padding``, ``backend``). All frames must have the same size.
        With ``backend="openvino"`` the graphs are compiled on the first frames (a few seconds)
        and reused for the rest of the stream.

    Example:
        >>> import neuflow, numpy as np
        >>> stream = FlowStream(neuflow.neuflow_test(), device="cpu")
        >>> frame = np.random.randint(0, 255, (64, 96, 3), np.uint8)
        >>> stream.push(frame) is None                  # no previous frame yet
        True
        >>> stream.push(np.roll(frame, 1, axis=0)).shape  # flow frame 0 -> frame 1
        (64, 96, 2)
    """

    def __init__(self, model: Any = None, *, weights: str | os.PathLike | None = None,
                 device: str | torch.device | None = None, precision: Precision = "auto",
                 output: FlowOutput = "full", max_side: int | None = None, scale: float | None = None,
                 padding: str = "sintel", backend: str = "torch") -> None:
        self._runner = _Runner(model, weights, device, precision, output, max_side, scale, padding, backend)
        self.reset()

    def reset(self) -> None:
        """Forget the previous frame (e.g. after a cut); the next push returns None."""
        self._previous: FrameFeatures | Tensor | None = None
        self._size: tuple[int, int] | None = None
        self.frames_seen = 0

    @property
    def frame_size(self) -> tuple[int, int] | None:
        """``(H, W)`` of the frames of this stream, None before the first frame."""
        return self._size

    def push(self, frame: Any) -> np.ndarray | None:
        """Add one frame; return the flow ``float32 [H, W, 2]`` from the previous frame, or None."""
        flows = self.push_many([frame])
        return flows[0] if flows else None

    def push_many(self, frames: Sequence[Any]) -> list[np.ndarray]:
        """Add several frames at once (one batch through the network).

        Returns:
            the flows ``float32 [H, W, 2]`` into each pushed frame that has a predecessor, in order
            (``len(frames)`` flows, or one fewer at the start of the stream).
        """
        if not frames:
            return []
        names = [f"frame {self.frames_seen + i}" for i in range(len(frames))]
        runner = self._runner
        x, size = runner.prepare(frames, names)
        if self._size is not None and size != self._size:
            raise InputError(f"{names[0]} has size {size[0]}x{size[1]} but the stream's frames are "
                             f"{self._size[0]}x{self._size[1]} (H x W); call reset() between streams")
        self._size = size
        self.frames_seen += len(frames)
        with runner.context():
            if not runner.staged:  # an ONNX model has no encode/decode: keep the previous image
                x_all = x if self._previous is None else torch.cat((self._previous, x))
                self._previous = x_all[-1:]
                if len(x_all) < 2:
                    return []
                flow = runner.pair_flow(x_all[:-1], x_all[1:])
            else:
                feats = runner.model.encode(x, padding=runner.padding, context=runner.output == "full")
                f_all = feats if self._previous is None else _cat_features([self._previous, feats])
                self._previous = _slice_features(f_all, slice(-1, None))
                n = f_all.s8.shape[0]
                if n < 2:
                    return []
                flows = runner.model.decode(_slice_features(f_all, slice(0, n - 1)),
                                            _slice_features(f_all, slice(1, n)), output=runner.output)
                flow = runner.full_flow(flows, *x.shape[-2:])
        return runner.to_numpy(flow, size)
