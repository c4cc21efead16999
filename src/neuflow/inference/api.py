"""The notebook API: :func:`estimate_flow` for a pair of images, :class:`FlowStream` for a video.

Images go in as NumPy ``uint8 [H, W, 3]`` RGB arrays (what :func:`neuflow.io.read_image`
returns) or as torch tensors ``[3, H, W]`` with values 0..255, and as cameras and libraries give
them: grey, RGBA, uint16, BGR (``channel_order="bgr"``) and batches (:mod:`neuflow.inference.images`
lists the layouts). Flows come back as NumPy ``float32 [H, W, 2]`` (``[B, H, W, 2]`` for a batch) in
pixels of the input image (channel 0 = x, 1 = y).
"""

from __future__ import annotations

import os
import threading
import warnings
from typing import Any, Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from ..core.checks import check_resize, network_size, resized_size
from ..core.memory import available_bytes, gib, inference_bytes, refine_bytes
from ..backends import FlowBackend, check_output, family, open_backend
from ..core.errors import InputError
from ..models import FrameFeatures
from ..core.options import (CHANNEL_ORDERS, PADDINGS, Backend, ChannelOrder, FlowOutput, Precision, RefineStage,
                            check_choice)
from ..flow.variational import VariationalParams, pyramid_sizes
from .refinement import check_refine, gray_images, refine_batch, resolve_refine
from .images import (as_given, check_value_range, check_values, device_of, image_list, plain_tensor,
                     to_image_tensor, to_rgb)
from ..flow.consistency import consistency_mask
from ..core.threads import call_threads, threads_for_call
from .presets import Preset, WorkingSize, call_settings

__all__ = ["FlowStream", "estimate_flow", "resized_size", "to_image_tensor", "warm_up"]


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


class _Runner:
    """What :func:`estimate_flow` and :class:`FlowStream` share: the backend, resizing, the refinement, the output."""

    #: the channel order of the callers' colour images (set by estimate_flow and FlowStream, checked there)
    channel_order: ChannelOrder = "rgb"

    def __init__(self, model: Any, weights: str | os.PathLike | None, device: str | torch.device | None,
                 precision: Precision, output: FlowOutput, max_side: int | None, scale: float | None,
                 padding: str, backend: Backend, value_range: Any = None,
                 refine: RefineStage | VariationalParams = "none", working: WorkingSize | None = None) -> None:
        # every option checked once, here, before any model is loaded; resolved values are trusted after
        self.value_range = check_value_range(value_range)
        #: the preset's working-size rule (:mod:`.presets`), used where max_side and scale are both None
        self.working = working
        check_choice("padding", padding, PADDINGS)  # an ONNX backend ignores it: checked here
        check_resize(max_side, scale)
        check_refine(refine)
        if isinstance(model, FlowBackend) and weights is None and precision in ("auto", model.precision):
            self.backend: FlowBackend = model  # ready (e.g. neuflow infer's, opened once): run as built
        else:
            # weights loaded by name or path are kept between calls (neuflow.backends.cache); a caller's
            # model runs as is (or as a converted copy) through a backend built for this call
            self.backend = open_backend(model, weights=weights, backend=backend, device=device,
                                        precision=precision, cache=True)
        check_output(self.backend, output)
        self.device = self.backend.device
        self.output, self.max_side, self.scale, self.padding = output, max_side, scale, padding
        #: the stage after the network (None: none); "auto" reads the weights of the backend's network
        self.refine = resolve_refine(refine, self.backend.network)

    def prepare(self, images: Sequence[Any], names: Sequence[str]) -> tuple[Tensor, tuple[int, int], Any]:
        """Images (one each: a stream's frames) -> (one batch ``[N, 3, h, w]`` RGB on the device at
        the network's size, input ``(H, W)``, the grey frames float32 ``[N, H, W]`` on the CPU for
        the refinement, or None without one)."""
        items: list[tuple[str, Tensor]] = []
        for image, name in zip(images, names):
            one, batched = image_list(image, name)
            if batched:
                raise InputError(f"{name} must be one image, got a batch of {len(one)}: push_many takes "
                                 "several frames (a list)")
            items += one
        return self.prepare_items(items)

    def prepare_items(self, items: Sequence[tuple[str, Tensor]]) -> tuple[Tensor, tuple[int, int], Any]:
        """:func:`~neuflow.inference.images.image_list`'s ``(name, [1, 3, H, W])`` images -> as :meth:`prepare`."""
        names, tensors = [n for n, _ in items], [t for _, t in items]
        shapes = {tuple(t.shape[-2:]) for t in tensors}
        if len(shapes) > 1:
            listing = ", ".join(f"{n}: {tuple(t.shape[-2:])}" for n, t in zip(names, tensors))
            raise InputError(f"all images must have the same size (H, W); got {listing}")
        size = (int(tensors[0].shape[-2]), int(tensors[0].shape[-1]))
        scale = self.scale
        if scale is None and self.max_side is None and self.working is not None:
            scale = self.working.scale(*size)  # None at the input's size: no resize, bit for bit
        net_size = network_size(*size, max_side=self.max_side, scale=scale)
        self._check_memory(len(tensors), size, net_size)
        x = to_rgb(torch.cat([t.to(self.device).float() for t in tensors], dim=0), self.channel_order)
        for name, image, t in zip(names, x, tensors):
            check_values(name, image, t.is_floating_point(), self.value_range)
        if self.value_range is not None and self.value_range != (0.0, 255.0):
            low, high = self.value_range
            x = (x - low) * (255.0 / (high - low))  # the network takes 0..255
        gray = gray_images(x) if self.refine is not None else None
        return _resize_images(x, net_size), size, gray

    def _check_memory(self, n_images: int, size: tuple[int, int], net_size: tuple[int, int]) -> None:
        """Refuse inputs whose conversion, network pass and refinement would not fit in memory (the
        refinement runs on the CPU at the input size, whatever ``max_side`` / ``scale``)."""
        pairs = max(n_images - 1, 1)
        need = n_images * (size[0] * size[1] * 3 * 4) + inference_bytes(pairs, *net_size, family(self.backend))
        refine = 0 if self.refine is None else refine_bytes(pairs, pyramid_sizes(*size, self.refine))
        checks = [(self.device, need + refine)] if self.device.type == "cpu" else \
            [(self.device, need), (torch.device("cpu"), refine)]
        for device, total in checks:
            have = available_bytes(device)
            if have is not None and total > have:
                part = (f" (of which {gib(refine)} for the variational refinement, which runs at the input size "
                        "whatever max_side / scale: refine='none', --refine none, skips it)"
                        ) if refine and device.type == "cpu" else ""
                raise InputError(
                    f"{size[0]}x{size[1]} images (network input {net_size[0]}x{net_size[1]}) need about "
                    f"{gib(total)} of memory on {device}, but only {gib(have)} is available{part}; shrink them "
                    f"with max_side=... or scale=... (--max-side / --scale on the command line)")

    def to_numpy(self, flow: Tensor, size: tuple[int, int]) -> list[np.ndarray]:
        """Flows ``[N, 2, h, w]`` at network size -> N arrays ``[H, W, 2]`` at the input size."""
        flow = _resize_flow(flow.float(), size)
        return [f.permute(1, 2, 0).cpu().numpy().astype(np.float32) for f in flow]

    def full_flow(self, flows: list[Tensor], height: int, width: int) -> Tensor:
        """The backend's output list -> the flow ``[N, 2, h, w]`` in pixels at network size."""
        if self.output == "full":
            return flows[-1]
        # 's8': skip the convex upsampler; the network's bilinear x8 (its train-mode path), then crop
        net = self.backend.network  # a NeuFlow: only the torch and openvino backends give "s8"
        return net.upsample_bilinear(flows[-1].float(), net.padding_for(height, width, self.padding))

    def pair_flow(self, x0: Tensor, x1: Tensor) -> Tensor:
        """Flow ``[N, 2, h, w]`` for a batch of pairs at network size."""
        flows = self.backend.pair(x0, x1, output=self.output, padding=self.padding)
        return self.full_flow(flows, *x0.shape[-2:])

    def refined(self, flow: Tensor, size: tuple[int, int], gray: Any) -> Tensor:
        """The network's flows ``[N, 2, h, w]`` -> at the input size, refined where asked
        (:mod:`neuflow.flow.variational`) between the grey frames ``gray[i]`` and ``gray[i + 1]``; the
        network's flows as they are without a refinement."""
        if self.refine is None:
            return flow
        return refine_batch(gray[:-1], gray[1:], _resize_flow(flow.float(), size), self.refine)


def estimate_flow(img0: Any, img1: Any, *, model: Any = None, weights: str | os.PathLike | None = None,
                  device: str | torch.device | None = None, precision: Precision | None = None,
                  output: FlowOutput | None = None, max_side: int | None = None, scale: float | None = None,
                  padding: str = "sintel", backend: Backend | None = None, return_tensor: bool = False,
                  value_range: tuple[float, float] | None = None,
                  refine: RefineStage | VariationalParams | None = None, channel_order: ChannelOrder = "rgb",
                  return_confidence: bool = False, preset: str | Preset | None = None,
                  threads: int | None = None) -> Any:
    """Optical flow from ``img0`` to ``img1``, for one pair or a batch of pairs.

    Args:
        img0, img1: NumPy ``uint8 [H, W, 3]`` RGB (e.g. from :func:`neuflow.io.read_image`), or
            tensors ``[3, H, W]`` with values 0..255; same size, at least 32x32. Also as cameras
            and libraries give them (:mod:`neuflow.inference.images`): grey ``[H, W]`` /
            ``[H, W, 1]`` (repeated to RGB), RGBA ``[H, W, 4]`` (alpha dropped), uint16 (scaled to
            0..255, ``round(v / 257)``, as ``read_image`` scales 16-bit files), the same as tensors
            ``[H, W]`` / ``[C, H, W]``. A batch of pairs: NumPy ``[B, H, W, C]``, tensors
            ``[B, C, H, W]`` or lists of B images, both arguments holding B; they go through the
            network as one batch, and each flow equals the flow of its pair alone.
            Float images in 0..1 (torchvision's ``ToTensor``, ptlflow) are refused unless
            ``value_range=(0, 1)`` says so: they would give wrong flow silently.
        model: a loaded :class:`~neuflow.NeuFlow`, or a ready backend
            (:class:`~neuflow.backends.FlowBackend`, from :func:`~neuflow.backends.open_backend`:
            PyTorch in a precision, OpenVINO, ONNX Runtime), which is run as built; None loads
            ``weights``. A NeuFlow is never changed, and nothing of it is kept between calls: each
            call runs it as is when its weights already are in the precision on the device (one in
            train mode as an eval-mode copy, so threads may share a model), else as a converted copy
            made for that call (its cost: benchmarks/README.md, "Figures the code cites"). For a loop, build the backend once (``open_backend(model)``: weights cast
            once; OpenVINO compiled once) and pass it. Weights loaded by name or path are cached
            between calls (:mod:`neuflow.backends.cache`), so a loop with ``weights=`` pays only the
            network.
        weights: checkpoint path or registry name (``"things"``, ``"sintel"``, ``"synthetic"``;
            :mod:`neuflow.hub.registry`) for a model loaded on the fly; None = the bundled default weights.
        device: where to run; default: the model's device, or cuda when available for a new model.
        precision: ``"auto"`` (default: the fastest measured for the device, bf16 on CPUs with
            AMX/AVX512-BF16, fp16 on CUDA, else fp32), ``"fp32"``, ``"bf16"``, ``"fp16"`` (CUDA) or
            ``"int8"`` (OpenVINO on the CPU, post-training quantization: :mod:`neuflow.backends.int8`);
            see :mod:`neuflow.core.precision` (``"bf16"`` on a CPU that only emulates it warns once:
            it is several times slower than fp32 there).
        output: ``"full"`` (convex upsampling, the model's output) or ``"s8"`` (the 1/8 flow
            upsampled bilinearly: faster, blurrier edges). Both return the input resolution.
        max_side: shrink the images so that the longer side is at most this before the network
            (the flow is resized back and its vectors rescaled). With neither ``max_side`` nor
            ``scale``, the preset's working size decides (:class:`~neuflow.inference.presets.WorkingSize`:
            the default runs the network at the input's size up to a longer side of 768 px).
        scale: resize the images by this factor instead (e.g. 0.5).
        padding: ``"sintel"`` (even) or ``"kitti"`` (bottom) padding to a multiple of 16.
        backend: ``"auto"`` (default): PyTorch (OpenVINO for ``precision="int8"``); ``"torch"``;
            ``"openvino"`` (the network compiled by OpenVINO, CPU only: the fastest CPU path, each new
            input size compiled on its first call, a few seconds, or at once by :func:`warm_up`;
            see :mod:`neuflow.backends.openvino`); ``"onnxruntime"`` needs ``model=open_backend(onnx=FILE)``.
            Ignored for a ready backend.
        return_tensor: return a float32 tensor ``[2, H, W]`` (``[B, 2, H, W]`` for a batch, e.g.
            4-d input tensors) on ``img0``'s device (the CPU for NumPy input) instead of a NumPy
            array: the torchvision layout, with no copy to the host for GPU pipelines.
        value_range: ``(low, high)`` of float images, e.g. ``(0, 1)``; they are mapped to the 0..255
            the network takes. None (default): 0..255, and float input with values in 0..1 is
            refused. Float values outside the range (e.g. mean/std-normalised images) are refused.
        refine: the stage after the network, at the input resolution (:mod:`neuflow.flow.variational`):
            ``"auto"`` (default: what the weights registry records for the weights in use,
            :attr:`neuflow.hub.registry.WeightsInfo.refine`; ``"none"`` for weights it does not know,
            such as your own checkpoints or an ONNX file), ``"none"`` (the network's flow, bit for
            bit), ``"variational"`` (OpenCV's variational refinement, coarse to fine, with the
            default :class:`~neuflow.flow.variational.VariationalParams`), or a ``VariationalParams``.
            It runs on the CPU with as many OpenCV threads as PyTorch has; CUDA flows come back
            on their device.
        channel_order: ``"rgb"`` (default) or ``"bgr"``: the channel order of colour images
            (``"bgr"`` for frames of ``cv2.imread`` and ``cv2.VideoCapture``; BGRA with 4 channels).
        return_confidence: also return the forward-backward consistency mask
            (:func:`neuflow.flow.consistency.consistency_mask` with its default bounds): the
            backward pairs ``img1 -> img0`` run in the same network batch (twice the network's
            work), and a pixel is True where the backward flow brings it back (False where it is
            occluded in ``img1``, leaves the frame, or its flow is wrong).
        preset: a name of :func:`neuflow.inference.presets.list_presets` (``"ultrafast"``, ``"fast"``,
            ``"medium"``, ``"accurate"``) or a :class:`~neuflow.inference.presets.Preset`; None: ``"accurate"``, the
            default. It gives the values of ``output``, ``precision``, ``backend``, ``refine`` and the
            working size that the call leaves at None (``neuflow presets`` lists them; docs/inference.md
            says which to pick).
        threads: PyTorch's (and OpenCV's) threads for this call; None: as many as the CPUs that are idle
            (counted as ``neuflow`` commands count them, :func:`neuflow.core.threads.call_threads`),
            or PyTorch's setting when ``OMP_NUM_THREADS`` is set. The caller's own
            ``torch.set_num_threads`` is restored after the call.

    Returns:
        float32 ``[H, W, 2]`` NumPy flow in pixels of the input images (channel 0 = x, 1 = y);
        ``[B, H, W, 2]`` for a batch given as an array or tensor, a list of ``[H, W, 2]`` for
        lists; or the tensors of ``return_tensor``. With ``return_confidence``, ``(flow, mask)``,
        the mask bool ``[H, W]`` (``[B, H, W]``, or a list), NumPy or a tensor as the flow.

    Example:
        >>> import neuflow, numpy as np
        >>> img0 = np.random.randint(0, 255, (64, 96, 3), np.uint8)
        >>> flow = estimate_flow(img0, np.roll(img0, 2, axis=1), model=neuflow.models.neuflow_test(), device="cpu")
        >>> flow.shape, flow.dtype
        ((64, 96, 2), dtype('float32'))
        >>> estimate_flow(img0, img0, model=neuflow.models.neuflow_test(), device="cpu", preset="fast", threads=1).shape
        (64, 96, 2)
    """
    settings = call_settings(preset, output=output, backend=backend, precision=precision, refine=refine,
                             max_side=max_side, scale=scale)
    with threads_for_call(call_threads(threads)):
        return _estimate_flow(img0, img1, model=model, weights=weights, device=device, precision=settings.precision,
                              output=settings.output, max_side=max_side, scale=scale, padding=padding,
                              backend=settings.backend, return_tensor=return_tensor, value_range=value_range,
                              refine=settings.refine, channel_order=channel_order,
                              return_confidence=return_confidence, working=settings.working)


def _estimate_flow(img0: Any, img1: Any, *, model: Any, weights: str | os.PathLike | None,
                   device: str | torch.device | None, precision: Precision, output: FlowOutput,
                   max_side: int | None, scale: float | None, padding: str, backend: Backend, return_tensor: bool,
                   value_range: tuple[float, float] | None, refine: RefineStage | VariationalParams,
                   channel_order: ChannelOrder, return_confidence: bool, working: WorkingSize | None) -> Any:
    """:func:`estimate_flow` with its preset resolved, under its thread count."""
    check_choice("channel_order", channel_order, CHANNEL_ORDERS)
    items0, batched0 = image_list(img0, "img0")
    items1, batched1 = image_list(img1, "img1")
    if len(items0) != len(items1):
        raise InputError(f"img0 and img1 must hold the same number of images, got {len(items0)} and {len(items1)}")
    runner = _Runner(model, weights, device, precision, output, max_side, scale, padding, backend, value_range,
                     refine=refine, working=working)
    runner.channel_order = channel_order
    if runner.backend.name == "openvino" and isinstance(model, torch.nn.Module):
        warnings.warn("estimate_flow compiles the given model with OpenVINO for this call only; for repeated calls "
                      "build the backend once, backend = neuflow.backends.open_backend(model, backend='openvino'), "
                      "and pass model=backend", UserWarning, stacklevel=3)  # the caller of estimate_flow
    n = len(items0)
    x, size, gray = runner.prepare_items(items0 + items1)
    with torch.inference_mode():
        flow = _resize_flow(_pair_flows(runner, x[:n], x[n:], size, gray, both=return_confidence).float(), size)
        mask = consistency_mask(flow[:n], flow[n:]) if return_confidence else None
    shape = "list" if isinstance(img0, (list, tuple)) else "batch" if batched0 or batched1 else "one"
    if return_tensor:
        where = device_of(img0)
        flows: Any = as_given([plain_tensor(f.to(where)) for f in flow[:n]], shape, torch.stack)
        masks: Any = None if mask is None else as_given([plain_tensor(m.to(where)) for m in mask], shape, torch.stack)
    else:
        flows = as_given(runner.to_numpy(flow[:n], size), shape, np.stack)
        masks = None if mask is None else as_given(list(mask.cpu().numpy()), shape, np.stack)
    return (flows, masks) if return_confidence else flows


def _pair_flows(runner: _Runner, x0: Tensor, x1: Tensor, size: tuple[int, int], gray: Any, *, both: bool) -> Tensor:
    """Flows ``x0[i] -> x1[i]`` (and with ``both`` then ``x1[i] -> x0[i]``, in the same network batch)
    ``[N or 2N, 2, h, w]``; refined where the runner asks (then at the input size)."""
    n = x0.shape[0]
    a, b = (torch.cat((x0, x1)), torch.cat((x1, x0))) if both else (x0, x1)
    flow = runner.pair_flow(a, b)
    if runner.refine is None:
        return flow
    g0, g1 = gray[:n], gray[n:]
    ga, gb = (np.concatenate((g0, g1)), np.concatenate((g1, g0))) if both else (g0, g1)
    return refine_batch(ga, gb, _resize_flow(flow.float(), size), runner.refine)


def warm_up(height: int, width: int, *, model: Any = None, weights: str | os.PathLike | None = None,
            device: str | torch.device | None = None, precision: Precision = "auto", output: FlowOutput = "full",
            padding: str = "sintel", backend: Backend = "auto") -> str:
    """Pay the first-call costs of :func:`estimate_flow` for ``height x width`` images now.

    Loads (and casts) the weights into the cache, or takes the ready backend ``model``, and runs one
    pair of the size on it: with ``backend="openvino"`` that compiles the size (a few seconds), so
    that the next calls with the same arguments pay only the network. The size is the network's
    input size (after any ``max_side`` / ``scale`` resize).

    Args: as :func:`estimate_flow`; ``model`` must be a ready backend
        (:func:`~neuflow.backends.open_backend`), since a NeuFlow passed to :func:`estimate_flow`
        is not kept between calls.

    Returns:
        the name of the backend the next calls run (``"torch"``, ``"openvino"``...).

    Example:
        >>> warm_up(64, 96, weights="synthetic", device="cpu", backend="torch")  # doctest: +SKIP
        'torch'
    """
    if isinstance(model, torch.nn.Module):
        raise InputError("warm_up prepares what estimate_flow keeps: weights loaded by name or path, or a ready "
                         "backend; for your model build the backend once, backend = neuflow.backends.open_backend("
                         "model, ...), then warm_up(h, w, model=backend) and estimate_flow(..., model=backend)")
    runner = _Runner(model, weights, device, precision, output, None, None, padding, backend, None)
    zeros = torch.zeros((1, 3, height, width), device=runner.device)
    with torch.inference_mode():
        runner.backend.pair(zeros, zeros, output=output, padding=padding)
    return runner.backend.name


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
        ``max_side``, ``scale``, ``padding``, ``backend``, ``value_range``, ``refine``,
        ``channel_order``: ``"bgr"`` for ``cv2.VideoCapture`` frames; ``preset``: ``"fast"`` for real
        time; ``threads``: counted once, here, and set for each push, the caller's setting restored after it). All frames must have the same
        size; each frame is one image in any layout :func:`estimate_flow` takes (grey, RGBA,
        uint16...), and :meth:`push_many` takes a list of them.

    Threads: :meth:`push`, :meth:`push_many` and :meth:`reset` hold a lock, so calls from several
    threads are serialised (each flow is then from the frame pushed just before it, whichever
    thread pushed it); for two videos use two streams.
        With ``backend="openvino"`` the graphs are compiled on the first frames (a few seconds)
        and reused for the rest of the stream.

    Example:
        >>> import neuflow, numpy as np
        >>> stream = FlowStream(neuflow.models.neuflow_test(), device="cpu")
        >>> frame = np.random.randint(0, 255, (64, 96, 3), np.uint8)
        >>> stream.push(frame) is None                  # no previous frame yet
        True
        >>> stream.push(np.roll(frame, 1, axis=0)).shape  # flow frame 0 -> frame 1
        (64, 96, 2)
    """

    def __init__(self, model: Any = None, *, weights: str | os.PathLike | None = None,
                 device: str | torch.device | None = None, precision: Precision | None = None,
                 output: FlowOutput | None = None, max_side: int | None = None, scale: float | None = None,
                 padding: str = "sintel", backend: Backend | None = None,
                 value_range: tuple[float, float] | None = None,
                 refine: RefineStage | VariationalParams | None = None, channel_order: ChannelOrder = "rgb",
                 preset: str | Preset | None = None, threads: int | None = None) -> None:
        check_choice("channel_order", channel_order, CHANNEL_ORDERS)
        s = call_settings(preset, output=output, backend=backend, precision=precision, refine=refine,
                          max_side=max_side, scale=scale)
        #: the preset the stream runs (:mod:`neuflow.inference.presets`), and its thread count per push
        self.preset, self.threads = s.preset, call_threads(threads)
        with threads_for_call(self.threads):  # an OpenVINO backend built here compiles for this count
            self._runner = _Runner(model, weights, device, s.precision, s.output, max_side, scale, padding,
                                   s.backend, value_range, refine=s.refine, working=s.working)
        self._runner.channel_order = channel_order
        self._lock = threading.RLock()
        self.reset()

    def reset(self) -> None:
        """Forget the previous frame (e.g. after a cut); the next push returns None."""
        with self._lock:
            self._previous: FrameFeatures | Tensor | None = None
            self._previous_gray: np.ndarray | None = None  # the last frame in grey, for the refinement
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
        """Add several frames at once (one batch through the network). A push that raises (or is
        interrupted) leaves the stream as it was, so the next push pairs with the frame before it.

        Returns:
            the flows ``float32 [H, W, 2]`` into each pushed frame that has a predecessor, in order
            (``len(frames)`` flows, or one fewer at the start of the stream).
        """
        if not frames:
            return []
        with self._lock, threads_for_call(self.threads):  # one push at a time: the previous frame is shared state
            return self._push_many(frames)

    def _push_many(self, frames: Sequence[Any]) -> list[np.ndarray]:
        names = [f"frame {self.frames_seen + i}" for i in range(len(frames))]
        runner = self._runner
        x, size, gray = runner.prepare(frames, names)
        if self._size is not None and size != self._size:
            raise InputError(f"{names[0]} has size {size[0]}x{size[1]} but the stream's frames are "
                             f"{self._size[0]}x{self._size[1]} (H x W); call reset() between streams")
        # the stream's state is replaced only once the whole push has succeeded: an error or a Ctrl-C
        # inside the network or the refinement leaves it as it was (the next push pairs with the last
        # frame of the last push that returned)
        if gray is not None:  # the grey frames of every pair: the previous frame's, then these
            gray = gray if self._previous_gray is None else np.concatenate((self._previous_gray, gray))
        backend, flow = runner.backend, None
        with torch.inference_mode():
            if not backend.streaming:  # e.g. an ONNX model, without encode/decode: keep the previous image
                x_all = x if self._previous is None else torch.cat((self._previous, x))
                last: FrameFeatures | Tensor = x_all[-1:]
                if len(x_all) >= 2:
                    flow = runner.pair_flow(x_all[:-1], x_all[1:])
            else:
                feats = backend.encode(x, padding=runner.padding, context=runner.output == "full")
                f_all = feats if self._previous is None else _cat_features([self._previous, feats])
                last, n = _slice_features(f_all, slice(-1, None)), f_all.s8.shape[0]
                if n >= 2:
                    flows = backend.decode(_slice_features(f_all, slice(0, n - 1)),
                                           _slice_features(f_all, slice(1, n)), output=runner.output)
                    flow = runner.full_flow(flows, *x.shape[-2:])
            if flow is not None:
                flow = runner.refined(flow, size, gray)
        out = [] if flow is None else runner.to_numpy(flow, size)
        self._previous, self._previous_gray, self._size, self.frames_seen = (  # one statement: all or nothing
            last, None if gray is None else gray[-1:], size, self.frames_seen + len(frames))
        return out
