"""Evaluation of a flow model on a dataset, at full resolution or by the 1/8-resolution protocol.

The protocol is written down in ``docs/evaluation.md``. In short:

* ``resolution="full"``: images are replicate-padded to a multiple of 16 ("sintel" or "kitti"
  mode) inside the model, the flow is cropped back and compared with the ground truth in pixels.
* ``resolution="s8"``: images are **cropped** down to a multiple of 16 (as the paper's 120x66 and
  128x54 imply: 540 -> 528, 436 -> 432), the model's refined 1/8 flow is compared with the
  ground truth brought to 1/8 by :func:`downsample_flow_s8` (area mean of the valid pixels of each
  8x8 cell, divided by 8). Errors are in 1/8-resolution pixels.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator, Sequence

import torch
import torch.nn.functional as F
from torch import Tensor
from tqdm import tqdm

from ..core.distributed import Job
from ..core.memory import available_bytes, gib, inference_bytes, refine_bytes
from ..backends import FlowBackend, FlowFn, FunctionBackend, family, open_backend
from ..core.checks import check_finite_flow
from ..data.base import describe_sample
from ..data.registry import PROTOCOLS, WithOcclusion, build_dataset  # noqa: F401 (re-exported)
from ..core.errors import InputError
from ..flow.metrics import METRIC_NAMES, MetricAccumulator
from ..models import NeuFlow, Padding
from ..core.options import PADDINGS, RESOLUTIONS, ComputePrecision, RefineStage, Resolution, check_choice, check_number
from ..flow.variational import VariationalParams, pyramid_sizes
from ..inference.refinement import gray_images, refine_batch, resolve_refine
from ..inference.api import estimate_flow
from ..inference.presets import get_preset
from ..flow.variational import describe as describe_refine


def crop_to_multiple(x: Tensor, *, divisor: int = NeuFlow.output_stride, padding: str = "sintel") -> Tensor:
    """Crop ``[..., H, W]`` down to multiples of ``divisor`` (:meth:`Padding.to_crop`: the rows and
    columns go where padding would, evenly in "sintel" mode with the odd one at the bottom/right,
    all rows at the bottom in "kitti" mode).

    Example:
        >>> crop_to_multiple(torch.zeros(1, 436, 1024)).shape
        torch.Size([1, 432, 1024])
    """
    return Padding.to_crop(x.shape[-2], x.shape[-1], mode=padding, divisor=divisor).crop(x)


def downsample_flow_s8(flow: Tensor, valid: Tensor, *, factor: int = 8, min_valid_fraction: float = 0.5,
                       occlusion: Tensor | None = None) -> tuple[Tensor, Tensor, Tensor | None]:
    """Ground truth at 1/``factor`` resolution: area mean of the valid pixels of each cell, / factor.

    Args:
        flow: ``[B, 2, H, W]`` in full-resolution pixels, H and W multiples of ``factor``.
        valid: ``[B, H, W]`` bool or {0, 1} float.
        min_valid_fraction: a cell is valid where at least this fraction of its pixels are.
        occlusion: optional ``[B, H, W]``; a cell is occluded where at least half of its valid
            pixels are.

    Returns:
        ``(flow_s8 [B, 2, H/f, W/f]`` in 1/f-resolution pixels, ``valid_s8 [B, H/f, W/f]`` bool,
        ``occlusion_s8`` bool or None).

    Example:
        >>> flow = torch.ones(1, 2, 16, 16) * 8
        >>> f8, v8, _ = downsample_flow_s8(flow, torch.ones(1, 16, 16))
        >>> f8.shape, float(f8.mean()), bool(v8.all())
        (torch.Size([1, 2, 2, 2]), 1.0, True)
    """
    h, w = flow.shape[-2:]
    if h % factor or w % factor:
        raise InputError(f"flow height and width must be multiples of {factor}, got {h}x{w}")
    v = (valid > 0.5).to(torch.float64).unsqueeze(1)  # [B, 1, H, W]
    finite = torch.isfinite(flow).all(dim=1, keepdim=True)
    v = v * finite
    f = torch.where(finite, flow.to(torch.float64), torch.zeros((), dtype=torch.float64))
    count = F.avg_pool2d(v, factor)  # fraction valid per cell, [B, 1, h, w]
    mean = F.avg_pool2d(f * v, factor) / count.clamp_min(1e-12)  # [B, 2, h, w]
    valid_s8 = (count[:, 0] >= min_valid_fraction) & (count[:, 0] > 0)
    occ_s8 = None
    if occlusion is not None:
        occ = (occlusion > 0.5).to(torch.float64).unsqueeze(1)
        occ_s8 = (F.avg_pool2d(occ * v, factor) / count.clamp_min(1e-12))[:, 0] >= 0.5
    return (mean / factor).float(), valid_s8, occ_s8


@dataclass
class EvalResult:
    """Metrics of one model on one dataset (names as in :mod:`neuflow.flow.metrics`)."""

    metrics: dict[str, float]
    resolution: str
    n_images: int
    per_image: list[dict[str, Any]] | None = None
    settings: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (NaN and inf become None; ``n_nonfinite`` says when predictions were NaN/inf)."""
        def clean(d: dict[str, Any]) -> dict[str, Any]:
            return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in d.items()}
        return {"resolution": self.resolution, "n_images": self.n_images, "settings": self.settings,
                "metrics": clean(self.metrics),
                "per_image": None if self.per_image is None else [clean(m) for m in self.per_image]}

    def table(self, title: str = "") -> str:
        """Markdown table of the pooled metrics (and the splits present)."""
        prefixes = [p for p in ("", "noc_", "occ_") if f"{p}epe" in self.metrics]
        cols = ["pixels", "epe", "epe_image_mean", *METRIC_NAMES[1:]]
        lines = [f"| {title or 'split'} | " + " | ".join(cols) + " |", "|" + " --- |" * (len(cols) + 1)]
        for p in prefixes:
            vals = [f"{int(self.metrics[p + 'n_pixels'])}"] + [f"{self.metrics[p + c]:.4f}" for c in cols[1:]]
            lines.append(f"| {p.rstrip('_') or 'all'} | " + " | ".join(vals) + " |")
        bad = int(self.metrics.get("n_nonfinite", 0) or 0)
        if bad:
            lines.append(f"\nwarning: {bad} of {int(self.metrics['n_pixels'])} valid pixels have a NaN or infinite "
                         "prediction: they count as outliers, and the EPE is not a number (broken weights or inputs?)")
        return "\n".join(lines)


def _samples(dataset: Sequence, job: Job, progress: bool) -> Iterator[tuple[int, tuple]]:
    """This rank's samples of ``dataset``, counted; rank 0's bar shows the count of every rank."""
    with tqdm(total=len(dataset), desc="eval", unit="pair", disable=not (progress and job.is_main),
              leave=False) as bar:
        job.report_to(lambda done: bar.update(done - bar.n))
        for i in job.share(len(dataset)):
            yield i, dataset[i]
            job.step()


def _describe(dataset: Any, i: int) -> str:
    return f"sample {i} ({describe_sample(dataset, i)})" if callable(getattr(dataset, "describe", None)) \
        else f"sample {i}"


def sample_name(dataset: Any, i: int) -> str:
    """What the per-image rows call sample ``i``: its first frame, relative to the dataset's root
    (``training/clean/alley_1/frame_0001.png``), or the dataset's own description, or ``sample i``."""
    describe = getattr(dataset, "describe", None)
    info = describe(i) if callable(describe) else None
    if isinstance(info, dict) and "img0" in info:
        frame, root = Path(info["img0"]), getattr(dataset, "root", None)
        root = Path(root) if isinstance(root, (str, os.PathLike)) else None
        return frame.relative_to(root).as_posix() if root is not None and frame.is_relative_to(root) else str(frame)
    return str(info) if info else f"sample {i}"


def dataset_files(dataset: Any) -> list[str]:
    """Every file the samples of ``dataset`` are read from (frames, flows, masks), as ``describe`` names them."""
    describe = getattr(dataset, "describe", None)
    if not callable(describe):
        return []
    files = []
    for i in range(len(dataset)):
        info = describe(i)
        if isinstance(info, dict):
            files.extend(str(v) for k, v in info.items() if k != "source")
    return files


def _check_memory(backend: FlowBackend, i: int, dataset: Any, height: int, width: int,
                  params: VariationalParams | None = None) -> None:
    """Refuse a sample whose network pass (and variational stage, ``params``) would not fit in the
    device's memory (before running it)."""
    need = 2 * height * width * 3 * 4 + inference_bytes(1, height, width, family(backend))
    if params is not None:  # on the CPU: counted with the network, a little cautious on a GPU
        need += refine_bytes(1, pyramid_sizes(height, width, params))
    have = available_bytes(backend.device)
    if have is not None and need > have:
        raise InputError(f"{_describe(dataset, i)} is {height}x{width} (H x W): its evaluation needs about "
                         f"{gib(need)} of memory on {backend.device}, but only {gib(have)} is available")


def _check_network_flow(backend: FlowBackend, pred: Tensor, dataset: Any, i: int) -> None:
    """A network's flow must be finite (a flow function's, such as a classical method's, is scored as it is)."""
    if not isinstance(backend, FunctionBackend):
        check_finite_flow(pred, _describe(dataset, i))


def _pooled(job: Job, acc: MetricAccumulator, names: list[str]) -> tuple[MetricAccumulator, list[str]]:
    """Every rank's images in dataset order (rank order), added again from their sums and counts: the
    totals of one process, bit for bit."""
    pooled, all_names = MetricAccumulator(max_flow=acc.max_flow), []
    for part_names, counts in job.gather((names, acc.counts)):
        all_names.extend(part_names)
        for c in counts:
            pooled.add_counts(c)
    return pooled, all_names


def evaluate(model: NeuFlow | FlowBackend | FlowFn, dataset: Sequence, *, padding: str = "sintel",
             max_flow: float | None = None, resolution: Resolution = "full",
             precision: ComputePrecision | None = None,
             per_image: bool = False,
             progress: bool = True, s8_min_valid: float = 0.5, device: str | torch.device | None = None,
             refine: RefineStage | VariationalParams | None = "none", preset: Any = None,
             split: bool = True) -> EvalResult:
    """Evaluate a model on every sample of ``dataset``.

    Over several processes (a ``torch.distributed`` process group up when it is called, as ``neuflow
    eval`` joins under torchrun; call it on every rank with the same arguments, each rank's model on
    its own device): each rank evaluates a contiguous part of the samples
    (:mod:`neuflow.core.distributed`), and every rank returns the result of the whole dataset,
    pooled from each image's sums and counts in dataset order: the metrics (and per-image rows)
    equal one process's. An error on one rank stops all (:class:`~neuflow.core.errors.DistributedError`).

    Args:
        model: a :class:`~neuflow.NeuFlow` (evaluated where it is, in eval mode, under autocast
            ``precision``; the model itself is not changed: one in train mode runs as an eval-mode
            copy), a ready :class:`~neuflow.backends.FlowBackend` (e.g. from
            :func:`~neuflow.backends.open_backend`; run as built), or any callable ``(img0, img1) -> flow``
            on ``[1, 3, H, W]`` images (full resolution only).
        dataset: yields ``(img0, img1, flow, valid)`` per the dataset contract (images float
            ``[3, H, W]`` 0..255, flow ``[2, H, W]``, valid ``[H, W]``), optionally with a fifth
            element, an occlusion mask ``[H, W]`` (true = occluded), which adds the noc/occ splits.
        padding: "sintel" (even) or "kitti" (bottom) padding, or cropping for ``resolution="s8"``.
        max_flow: count only pixels with ``|gt| < max_flow`` (full-resolution pixels; Things: 400).
        resolution: "full" or "s8" (the 1/8 protocol; errors in 1/8-resolution pixels).
        precision: for a NeuFlow "fp32" (None, the default) or "bf16"/"fp16" autocast; for a ready
            backend None or its own precision. Recorded in the settings.
        per_image: also return each sample's metrics, each with its ``"image"`` name (:func:`sample_name`).
        progress: show a progress bar (stderr).
        s8_min_valid: the 1/8 protocol's minimum fraction of valid pixels of a valid cell.
        device: where a flow function's inputs go (default cpu); a NeuFlow runs where it is (None)
            or as a float32 copy on this device.
        refine: the stage after the network (:mod:`neuflow.flow.variational`), full resolution only:
            ``"none"`` (default: the network alone, as training validation wants), ``"variational"``,
            a :class:`~neuflow.flow.variational.VariationalParams`, or ``"auto"`` (what the weights
            registry records for the model's weights; ``neuflow eval``'s default). Recorded in the settings.
            None: the preset's (with ``preset``).
        preset: None (the protocol: the network at the images' size, full output), or a preset of
            :mod:`neuflow.inference.presets` (a name or a Preset; full resolution only): each pair runs as
            ``neuflow.estimate_flow(..., preset=preset)`` runs it (its working size, flow output and stage).
        split: False: every sample is evaluated here, even with a process group up (training
            validates on rank 0 alone).

    Returns:
        :class:`EvalResult` with pooled metrics, ``epe_image_mean`` and the counts.

    Raises:
        InputError: a sample without ground truth, sizes that do not match, or a sample whose network
            pass would need more memory than the device has (checked before it runs).

    Example:
        >>> from neuflow.data.motorcycle import Motorcycle
        >>> result = evaluate(model, Motorcycle(scale=0.5))  # doctest: +SKIP
        >>> result.metrics["epe"]  # doctest: +SKIP
    """
    with Job("eval", split=split) as job:
        return _evaluate(job, model, dataset, padding, max_flow, resolution, precision, per_image, progress,
                         s8_min_valid, device, refine, preset)


@torch.inference_mode()
def _evaluate(job: Job, model: NeuFlow | FlowBackend | FlowFn, dataset: Sequence, padding: str,
              max_flow: float | None, resolution: Resolution, precision: ComputePrecision | None, per_image: bool,
              progress: bool, s8_min_valid: float, device: str | torch.device | None,
              refine: RefineStage | VariationalParams | None, preset: Any = None) -> EvalResult:
    """:func:`evaluate`'s work on this rank of ``job``."""
    if preset is not None:
        preset = get_preset(preset)  # an unknown name: before anything runs
        if resolution != "full":
            raise InputError("a preset runs the full-resolution path; the 1/8 protocol (resolution='s8') evaluates "
                             "the network alone: leave the preset out")
        refine = preset.refine if refine is None else refine
    elif refine is None:
        refine = "none"
    check_choice("resolution", resolution, RESOLUTIONS)
    check_choice("padding", padding, PADDINGS)
    if max_flow is not None:  # NaN or <= 0 would count no pixel: NaN metrics
        max_flow = check_number("max_flow", max_flow, 0, None, low_open=True)
    resolve_refine(refine)  # checked before anything runs
    asked = precision or ("fp32" if isinstance(model, torch.nn.Module) else "auto")  # a ready backend: its own
    backend = open_backend(model, backend="torch", device=device, precision=asked, cast="autocast")
    if resolution not in backend.outputs:
        raise InputError(f"resolution={resolution!r} needs a NeuFlow model (other methods have no 1/8 output)")
    params = resolve_refine(refine, backend.network)
    if params is not None and resolution == "s8":
        if refine != "auto":
            raise InputError("refine runs on the full-resolution flow; the 1/8 protocol (resolution='s8') "
                             "evaluates the network alone: pass refine='none'")
        params = None
    device = backend.device
    if len(dataset) == 0:
        raise InputError("the dataset is empty")
    acc = MetricAccumulator(max_flow=max_flow if resolution == "full" else None)
    names: list[str] = []
    for i, sample in _samples(dataset, job, progress):
        if len(sample) not in (4, 5) or sample[2] is None:
            raise InputError(f"{_describe(dataset, i)} has no ground-truth flow; evaluation needs "
                             "(img0, img1, flow, valid[, occlusion]) samples")
        img0, img1, flow, valid = (t.unsqueeze(0).to(device) if t is not None else None for t in sample[:4])
        occ = sample[4].unsqueeze(0).to(device) if len(sample) == 5 and sample[4] is not None else None
        if valid is None:
            valid = torch.ones_like(flow[:, 0])
        if flow.shape[-2:] != img0.shape[-2:]:
            raise InputError(f"{_describe(dataset, i)}: flow is {list(flow.shape[-2:])} but the images are "
                             f"{list(img0.shape[-2:])}")
        _check_memory(backend, i, dataset, *img0.shape[-2:], params)
        names.append(sample_name(dataset, i) if per_image else "")
        if resolution == "full" and preset is not None:  # the pair as estimate_flow runs it with the preset
            pred = estimate_flow(img0[0], img1[0], model=backend, padding=padding, preset=preset, refine=refine,
                                 return_tensor=True, threads=torch.get_num_threads())[None]
            _check_network_flow(backend, pred, dataset, i)
        elif resolution == "full":
            pred = backend.pair(img0, img1, padding=padding)[-1]
            _check_network_flow(backend, pred, dataset, i)
            if params is not None:
                pred = refine_batch(gray_images(img0), gray_images(img1), pred, params)
        else:
            img0, img1, flow, valid = (crop_to_multiple(t, padding=padding) for t in (img0, img1, flow, valid))
            occ = None if occ is None else crop_to_multiple(occ, padding=padding)
            pred = backend.pair(img0, img1, output="s8", padding=padding)[-1]
            _check_network_flow(backend, pred, dataset, i)
            if max_flow is not None:
                valid = valid * (torch.linalg.vector_norm(flow, dim=1) < max_flow)
            flow, valid, occ = downsample_flow_s8(flow, valid, min_valid_fraction=s8_min_valid, occlusion=occ)
        if pred.shape != flow.shape:
            raise InputError(f"{_describe(dataset, i)}: the prediction has shape {list(pred.shape)}, "
                             f"expected {list(flow.shape)}")
        acc.add(pred.float(), flow, valid, occlusion=occ)
    acc, names = _pooled(job, acc, names)
    settings = {"padding": padding, "max_flow": max_flow, "precision": backend.precision, "resolution": resolution,
                "refine": describe_refine(params), "preset": None if preset is None else preset.name}
    if resolution == "s8":
        settings["s8_min_valid"] = s8_min_valid
    return EvalResult(metrics=acc.result(), resolution=resolution, n_images=len(acc.per_image),
                      per_image=[{"image": n, **m} for n, m in zip(names, acc.per_image)] if per_image else None,
                      settings=settings)
