"""Speed benchmark of NeuFlow beside classical and learned peers, measured in one run.

:func:`run_benchmark` times every NeuFlow variant x size x mode x output x precision on the same
frames, and the peers (OpenCV DIS ultrafast/fast/medium, Farneback, torchvision RAFT large/small
at 12 iterations when torchvision is installed) on the same frames, plus a machine yardstick
(large matrix-multiply throughput in fp32/bf16/fp16). Each record carries latency (median, min,
max after warm-up), FPS, counted GFLOPs, effective GFLOP/s as a fraction of the yardstick, peak
memory, the largest batch in a memory budget and the time ratio to NeuFlow. See
``benchmarks/README.md`` for the commands behind each published table.

Timing is interleaved: repeat r of every method (and of the yardstick matmuls), then repeat r + 1, so
that changing load on a shared machine hits every method alike; compare ratios within one run.
Modes: ``"pair"`` runs both images through the network per pair (2-frame); ``"stream"`` encodes
each new frame once and decodes it against the previous frame's features (1-frame).
Peak memory: on CUDA the increase of ``max_memory_allocated`` during one call; on CPU the increase
of the resident set (``VmHWM`` after resetting it via ``/proc/self/clear_refs``) during one call, frames
included, in a separate worker process whose allocator returns freed memory to the system.
"""

from __future__ import annotations

import contextlib
import dataclasses
import gc
import math
import os
import pickle
import platform
import statistics
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field
from typing import Any, Callable, Mapping, Sequence

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from ._fileio import atomic_path
from .errors import InputError, MissingFileError, NeuFlowError
from .evaluate import FlowFn, autocast, evaluate
from .models import NeuFlow

#: The paper's timing sizes as (height, width): 960x540, 1024x436, 512x384 (W x H in the paper).
PAPER_SIZES = ((540, 960), (436, 1024), (384, 512))
PEERS = ("dis_ultrafast", "dis_fast", "dis_medium", "farneback", "raft_large", "raft_small")
MODES = ("pair", "stream")
#: "eager": the fp32 model, under ``torch.autocast`` for bf16/fp16. "prepared": the model from
#: :func:`neuflow.precision.prepare_for_inference` (weights in the precision, channels-last).
#: "openvino": :class:`neuflow.openvino_model.OpenVinoFlowModel` (CPU; fp32 or bf16).
BACKENDS = ("eager", "prepared", "openvino")
OUTPUTS = ("full", "s8")
PRECISIONS = ("fp32", "bf16", "fp16")
_DIS = {"dis_ultrafast": cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST, "dis_fast": cv2.DISOPTICAL_FLOW_PRESET_FAST,
        "dis_medium": cv2.DISOPTICAL_FLOW_PRESET_MEDIUM}
_DTYPES = {"fp32": torch.float32, "bf16": torch.bfloat16, "fp16": torch.float16}


@dataclass(frozen=True)
class BenchConfig:
    """What to measure. Sizes are (height, width); ``threads`` None keeps torch's setting."""

    sizes: tuple[tuple[int, int], ...] = PAPER_SIZES
    modes: tuple[str, ...] = ("pair",)
    outputs: tuple[str, ...] = ("full",)
    precisions: tuple[str, ...] = ("fp32",)
    backends: tuple[str, ...] = ("eager",)
    device: str = "cpu"
    threads: int | None = None
    batch: int = 1
    warmup: int = 3
    repeats: int = 10
    peers: tuple[str, ...] = PEERS
    memory: bool = True
    flops: bool = True
    budget_gb: float | None = 8.0
    yardstick: bool = True

    def check(self) -> None:
        """Raise :class:`InputError` on unknown names or impossible numbers."""
        for name, values, allowed in (("mode", self.modes, MODES), ("output", self.outputs, OUTPUTS),
                                      ("precision", self.precisions, PRECISIONS), ("peer", self.peers, PEERS),
                                      ("backend", self.backends, BACKENDS)):
            bad = [v for v in values if v not in allowed]
            if bad:
                raise InputError(f"unknown {name} {bad[0]!r}; expected one of {', '.join(allowed)}")
        for h, w in self.sizes:
            if h < 32 or w < 32:
                raise InputError(f"benchmark sizes must be at least 32x32 (H x W), got {h}x{w}")
        if self.batch < 1 or self.repeats < 1 or self.warmup < 0:
            raise InputError(f"batch and repeats must be >= 1 and warmup >= 0, got batch {self.batch}, "
                             f"repeats {self.repeats}, warmup {self.warmup}")
        try:
            kind = torch.device(self.device).type
        except RuntimeError:
            kind = ""
        if kind not in ("cpu", "cuda"):
            raise InputError(f"device must be cpu or cuda (e.g. cuda:0), got {self.device!r}")
        if torch.device(self.device).type == "cuda" and not torch.cuda.is_available():
            raise InputError("device 'cuda' was asked for but torch.cuda.is_available() is False")


@dataclass
class BenchRecord:
    """One measured method x size x mode x output x precision. Times in seconds, memory in MB."""

    method: str
    backend: str
    height: int
    width: int
    mode: str
    output: str
    precision: str
    device: str
    batch: int
    median_s: float | None = None
    min_s: float | None = None
    max_s: float | None = None
    fps: float | None = None
    time_ratio_to_neuflow: float | None = None
    params: int | None = None
    gflops: float | None = None
    effective_gflops_per_s: float | None = None
    matmul_gflops_per_s: float | None = None
    fraction_of_matmul: float | None = None
    peak_mem_mb: float | None = None
    max_batch_in_budget: int | None = None
    epe: float | None = None
    note: str = ""


@dataclass
class BenchReport:
    """All records of one run plus the yardstick (GFLOP/s per precision) and the environment."""

    records: list[BenchRecord]
    yardstick_gflops_per_s: dict[str, float]
    environment: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"environment": self.environment, "yardstick_gflops_per_s": self.yardstick_gflops_per_s,
                "records": [asdict(r) for r in self.records]}

    def markdown(self) -> str:
        """The records as a markdown table, then the yardstick line."""
        def f(v: float | None, fmt: str) -> str:
            return "–" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, fmt)
        head = ["method", "backend", "H×W", "mode", "output", "precision", "batch", "median ms", "min ms", "max ms",
                "FPS", "time / NeuFlow", "GFLOP", "GFLOP/s", "% of matmul", "peak MB", "batch in budget", "EPE", "note"]
        lines = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
        for r in self.records:
            ms = [None if v is None else 1000 * v for v in (r.median_s, r.min_s, r.max_s)]
            pct = None if r.fraction_of_matmul is None else 100 * r.fraction_of_matmul
            cells = [r.method, r.backend, f"{r.height}×{r.width}", r.mode, r.output, r.precision, str(r.batch),
                     f(ms[0], ".1f"), f(ms[1], ".1f"), f(ms[2], ".1f"), f(r.fps, ".2f"),
                     f(r.time_ratio_to_neuflow, ".3f"), f(r.gflops, ".2f"), f(r.effective_gflops_per_s, ".1f"),
                     f(pct, ".0f"), f(r.peak_mem_mb, ".0f"), f(r.max_batch_in_budget, "d"), f(r.epe, ".3f"), r.note]
            lines.append("| " + " | ".join(cells) + " |")
        ys = ", ".join(f"{k} {v:.0f} GFLOP/s" for k, v in self.yardstick_gflops_per_s.items())
        if ys:
            lines.append(f"\nMachine yardstick ({_matmul_size(torch.device(self.environment.get('device', 'cpu')))}² "
                         f"matmul, timed interleaved with the methods; median over sizes): {ys}.")
        load = self.environment.get("load_average_1min_start_end")
        if load and None not in load:
            lines.append(f"Load average (1 min) at start / end: {load[0]:.2f} / {load[1]:.2f} "
                         f"on {self.environment.get('cores')} cores.")
        return "\n".join(lines)


# ---------------------------------------------------------------- frames and steps

def bench_frames(height: int, width: int, *, batch: int = 1, seed: int = 0) -> tuple[Tensor, Tensor]:
    """A smooth random texture and a copy shifted by (3, 1) px: float ``[B, 3, H, W]`` 0..255."""
    g = torch.Generator().manual_seed(seed)
    tex = torch.rand(1, 3, height // 8 + 2, width // 8 + 2, generator=g)
    tex = F.interpolate(tex, size=(height + 8, width + 8), mode="bicubic", align_corners=False).clamp(0, 1) * 255
    img0, img1 = tex[..., 4:4 + height, 4:4 + width], tex[..., 3:3 + height, 1:1 + width]
    return img0.expand(batch, -1, -1, -1).contiguous(), img1.expand(batch, -1, -1, -1).contiguous()


def backend_model(model: NeuFlow, backend: str, precision: str) -> tuple[NeuFlow, str]:
    """The model to run for ``backend`` and the autocast precision to run it under."""
    if backend == "eager":
        return model, precision
    if backend == "openvino":
        from .openvino_model import OpenVinoFlowModel

        if next(model.parameters()).device.type != "cpu":
            raise InputError("the openvino backend runs on the CPU")
        return OpenVinoFlowModel(model, precision=precision), "fp32"  # type: ignore[return-value]
    from .precision import prepare_for_inference

    device = next(model.parameters()).device
    return prepare_for_inference(model, precision=precision, device=device), "fp32"


def _neuflow_step(model: NeuFlow, img0: Tensor, img1: Tensor, mode: str, output: str,
                  precision: str) -> Callable[[], None]:
    """A no-argument callable that runs one pair (pair mode) or one new frame (stream mode);
    ``precision`` is the autocast precision."""
    device = img0.device
    if mode == "pair":
        def pair() -> None:
            with torch.inference_mode(), autocast(precision, device):
                model(img0, img1, output=output)
        return pair
    frames, context = (img0, img1), output != "s8"
    with torch.inference_mode(), autocast(precision, device):
        state = {"prev": model.encode(img0, context=context), "i": 1}

    def stream() -> None:
        with torch.inference_mode(), autocast(precision, device):
            new = model.encode(frames[state["i"] % 2], context=context)
            model.decode(state["prev"], new, output=output)
        state["prev"], state["i"] = new, state["i"] + 1
    return stream


def _gray(img: Tensor) -> np.ndarray:
    rgb = img[0].permute(1, 2, 0).clamp(0, 255).to(torch.uint8).cpu().numpy()
    return cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2GRAY)


def opencv_flow(name: str) -> FlowFn:
    """An OpenCV peer as a flow function ``(img0, img1) [1, 3, H, W] -> flow [1, 2, H, W]``."""
    if name in _DIS:
        dis = cv2.DISOpticalFlow_create(_DIS[name])
        calc: Callable[[np.ndarray, np.ndarray], np.ndarray] = lambda a, b: dis.calc(a, b, None)  # noqa: E731
    elif name == "farneback":
        calc = lambda a, b: cv2.calcOpticalFlowFarneback(a, b, None, 0.5, 3, 15, 3, 5, 1.2, 0)  # noqa: E731
    else:
        raise InputError(f"unknown OpenCV method {name!r}; expected farneback or one of {', '.join(_DIS)}")

    def flow_fn(img0: Tensor, img1: Tensor) -> Tensor:
        return torch.from_numpy(calc(_gray(img0), _gray(img1))).permute(2, 0, 1)[None].to(img0.device)
    return flow_fn


def _peer_step(name: str, img0: Tensor, img1: Tensor) -> Callable[[], None]:
    if name.startswith("raft"):
        from torchvision.models.optical_flow import raft_large, raft_small  # ImportError: reported by caller
        if min(img0.shape[-2:]) < 128:  # its correlation pyramid pools the 1/8 grid three times
            raise InputError(f"RAFT needs images of at least 128x128, got {img0.shape[-2]}x{img0.shape[-1]}")
        raft = (raft_large if name == "raft_large" else raft_small)(weights=None).eval().to(img0.device)
        pad = ((-img0.shape[-1]) % 8, 0, (-img0.shape[-2]) % 8, 0)
        a, b = (F.pad(x / 127.5 - 1.0, pad, mode="replicate") for x in (img0, img1))

        def raft_step() -> None:
            with torch.inference_mode():
                raft(a, b, num_flow_updates=12)
        return raft_step
    fn = opencv_flow(name)

    def opencv_step() -> None:
        fn(img0, img1)
    return opencv_step


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def time_step(step: Callable[[], None], *, warmup: int, repeats: int, device: torch.device) -> list[float]:
    """Seconds per call of ``step`` over ``repeats`` calls after ``warmup`` untimed calls."""
    for _ in range(warmup):
        step()
    _sync(device)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        step()
        _sync(device)
        times.append(time.perf_counter() - start)
    return times


def count_gflops(step: Callable[[], None]) -> float:
    """GFLOPs of one call, counted by ``torch.utils.flop_counter`` (matmuls, convolutions, attention)."""
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter:
        step()
    return counter.get_total_flops() / 1e9


def _matmul_step(precision: str, device: torch.device, n: int) -> Callable[[], None]:
    a = torch.randn(n, n, device=device).to(_DTYPES[precision])
    b = torch.randn(n, n, device=device).to(_DTYPES[precision])

    def mm() -> None:
        torch.mm(a, b)
    return mm


def _matmul_size(device: torch.device) -> int:
    return 8192 if device.type == "cuda" else 2048


def matmul_gflops(precision: str, device: torch.device, *, n: int = 2048, repeats: int = 5) -> float:
    """Throughput of an ``n x n`` matrix multiply in ``precision`` (the machine yardstick), GFLOP/s.

    :func:`run_benchmark` times the same multiply interleaved with the methods instead.
    """
    times = time_step(_matmul_step(precision, device, n), warmup=2, repeats=repeats, device=device)
    return 2 * n ** 3 / statistics.median(times) / 1e9


# ---------------------------------------------------------------- one measurement

@dataclass(frozen=True)
class _Job:
    method: str
    backend: str
    height: int
    width: int
    batch: int
    mode: str = "pair"
    output: str = "full"
    precision: str = "fp32"

    def with_batch(self, batch: int) -> "_Job":
        return dataclasses.replace(self, batch=batch)


_Cache = dict[tuple[str, str, str], tuple[NeuFlow, str]]


def _make_step(models: Mapping[str, NeuFlow], job: _Job, device: torch.device, cache: _Cache
               ) -> tuple[Callable[[], None], NeuFlow | None]:
    """The step of ``job`` on freshly made frames, and the NeuFlow model it runs (None for peers)."""
    img0, img1 = (x.to(device) for x in bench_frames(job.height, job.width, batch=job.batch))
    if job.method not in models:
        return _peer_step(job.method, img0[:1], img1[:1]), None
    key = (job.method, job.backend, job.precision)
    if key not in cache:
        cache[key] = backend_model(models[job.method], job.backend, job.precision)
    model, amp = cache[key]
    return _neuflow_step(model, img0, img1, job.mode, job.output, amp), model


def _status_kb(key: str) -> int:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith(key + ":"):
                return int(line.split()[1])
    raise OSError(f"/proc/self/status has no {key}")


def _worker_peak_mb(models: Mapping[str, NeuFlow], job: _Job, cache: _Cache) -> float:
    """In the worker: resident-set increase (MB) from before the frames exist to the peak of one call
    (after one warm-up call)."""
    gc.collect()
    base = _status_kb("VmRSS")
    step, _ = _make_step(models, job, torch.device("cpu"), cache)
    step()
    gc.collect()
    with open("/proc/self/clear_refs", "w") as fh:  # "5" resets the peak resident set (VmHWM) to now
        fh.write("5")
    step()
    return max(0.0, (_status_kb("VmHWM") - base) / 1024)  # can dip a few KB below zero at tiny sizes


def _worker_main() -> None:
    """The CPU memory worker (``python -c``): reads pickled ``(models, threads)``, then jobs, from stdin;
    writes a pickled ``("ok", MB)`` or ``("error", message)`` per job. Library output goes to stderr."""
    replies = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)
    requests = sys.stdin.buffer
    models, threads = pickle.load(requests)
    if threads:
        torch.set_num_threads(threads)
        cv2.setNumThreads(threads)
    cache: _Cache = {}
    pickle.dump(("ok", 0.0), replies)
    replies.flush()
    while True:
        try:
            job = pickle.load(requests)
        except EOFError:
            return
        try:
            reply: tuple[str, Any] = ("ok", _worker_peak_mb(models, job, cache))
        except Exception as exc:  # reported to the parent, which records the failure in a note
            reply = ("error", f"{type(exc).__name__}: {exc}")
        pickle.dump(reply, replies)
        replies.flush()


class _MemoryMeter:
    """Peak memory of a job: in-process on CUDA, in one worker process on CPU (started with
    ``python -c`` and fed over a pipe, so it works from scripts, notebooks and stdin alike)."""

    def __init__(self, models: Mapping[str, NeuFlow], device: torch.device, threads: int | None,
                 cache: _Cache) -> None:
        self.models, self.device, self.cache, self._proc = models, device, cache, None
        self._primed: set[tuple[str, str, str]] = set()
        if device.type == "cpu":
            env = dict(os.environ, MALLOC_MMAP_THRESHOLD_="65536")  # freed tensors go back to the OS at once
            self._proc = subprocess.Popen([sys.executable, "-c", "from neuflow.bench import _worker_main; "
                                           "_worker_main()"], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                          env=env)
            self._send({k: m.to("cpu") for k, m in models.items()}, threads)  # waits until the worker is up

    def _send(self, *message: Any) -> Any:
        assert self._proc is not None and self._proc.stdin is not None and self._proc.stdout is not None
        try:
            pickle.dump(message[0] if len(message) == 1 else message, self._proc.stdin)
            self._proc.stdin.flush()
            status, value = pickle.load(self._proc.stdout)
        except (EOFError, BrokenPipeError, pickle.UnpicklingError) as exc:
            raise RuntimeError(f"the memory worker process stopped (exit code {self._proc.poll()})") from exc
        if status != "ok":
            raise RuntimeError(f"memory measurement failed in the worker: {value}")
        return value

    def close(self) -> None:
        if self._proc is not None:
            self._proc.stdin.close()  # the worker returns on end of input
            try:
                self._proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait()

    def peak_mb(self, job: _Job) -> float:
        """Peak memory increase of one call of ``job`` (MB). The first job of each method, backend and
        precision is preceded by a small call (64x64; 128x128 for RAFT, whose correlation pyramid needs
        it) whose one-time allocations (thread pools, kernel caches) would otherwise be counted."""
        key = (job.method, job.backend, job.precision)
        if key not in self._primed:
            self._primed.add(key)
            side = 128 if job.method.startswith("raft") else 64
            self.peak_mb(dataclasses.replace(job, height=side, width=side, batch=1))
        if self._proc is not None:
            return self._send(job)
        _sync(self.device)
        torch.cuda.empty_cache()
        base = torch.cuda.memory_allocated(self.device)
        step, _ = _make_step(self.models, job, self.device, self.cache)
        step()
        _sync(self.device)
        torch.cuda.reset_peak_memory_stats(self.device)
        step()
        _sync(self.device)
        return (torch.cuda.max_memory_allocated(self.device) - base) / 2 ** 20


def max_batch(peak1_mb: float, peak2_mb: float, fixed_mb: float, budget_mb: float, batch: int = 1) -> int | None:
    """Largest batch ``b`` with ``fixed + a + k * b <= budget``, on the line through the peaks measured
    at ``batch`` and ``2 * batch``; None when the peaks do not grow with the batch (too small to tell)."""
    per_item = (peak2_mb - peak1_mb) / batch
    if per_item < 0.05:
        return None
    offset = peak1_mb - per_item * batch
    return max(0, int((budget_mb - fixed_mb - offset) // per_item))


def _max_batch_in_budget(meter: _MemoryMeter, job: _Job, peak: float, fixed_mb: float, budget_mb: float
                         ) -> int | None:
    """Extrapolated from ``job`` at batch b and 2b; on CUDA then checked by running it, shrinking by 10 %
    until the measured peak fits."""
    guess = max_batch(peak, meter.peak_mb(job.with_batch(2 * job.batch)), fixed_mb, budget_mb, job.batch)
    if meter.device.type != "cuda" or not guess:
        return guess
    while guess:
        try:
            if fixed_mb + meter.peak_mb(job.with_batch(guess)) <= budget_mb:
                return guess
        except torch.cuda.OutOfMemoryError:
            pass
        guess = int(guess * 0.9)
    return guess


def _failure(exc: BaseException) -> str:
    if isinstance(exc, ImportError):
        return "not installed (needs torchvision)"
    return "failed: " + (str(exc).strip().splitlines() or [type(exc).__name__])[0][:120]


def _measure_size(jobs: list[_Job], models: Mapping[str, NeuFlow], config: BenchConfig, device: torch.device,
                  meter: _MemoryMeter | None, yardstick_precisions: Sequence[str], cache: _Cache,
                  say: Callable[[str], None]) -> tuple[list[BenchRecord], dict[str, float]]:
    """Every job at one size, and the matmul yardstick (GFLOP/s per precision). The timed calls are
    interleaved (repeat r of every job and of the yardstick, then repeat r + 1), so that a change of load
    on a shared machine affects all methods and the yardstick alike; then FLOPs and memory."""
    live: list[tuple[BenchRecord, Callable[[], None], NeuFlow | None]] = []
    records = []
    for job in jobs:
        is_peer = job.method not in models
        rec = BenchRecord(job.method, job.backend, job.height, job.width, job.mode, job.output, job.precision,
                          "cpu" if is_peer and not job.method.startswith("raft") else device.type, job.batch)
        records.append(rec)
        say(f"warm-up {job.method} {job.backend} {job.height}x{job.width} {job.mode} {job.output} {job.precision}")
        try:
            step, model = _make_step(models, job, device, cache)
            time_step(step, warmup=config.warmup, repeats=0, device=device)
        except (ImportError, RuntimeError, NeuFlowError) as exc:  # no torchvision; a precision this device lacks
            rec.note = _failure(exc)
            continue
        live.append((rec, step, model))
    n = _matmul_size(device)
    matmuls = [_matmul_step(p, device, n) for p in yardstick_precisions]
    for mm in matmuls:
        time_step(mm, warmup=2, repeats=0, device=device)
    say(f"timing {len(live)} methods and {len(matmuls)} matmuls x {config.repeats} interleaved repeats")
    steps = [step for _, step, _ in live] + matmuls
    times: list[list[float]] = [[] for _ in steps]
    for _ in range(config.repeats):
        for i, step in enumerate(steps):
            times[i] += time_step(step, warmup=0, repeats=1, device=device)
    yardstick = {p: 2 * n ** 3 / statistics.median(t) / 1e9
                 for p, t in zip(yardstick_precisions, times[len(live):])}
    for (rec, step, model), t in zip(live, times):
        rec.median_s, rec.min_s, rec.max_s = statistics.median(t), min(t), max(t)
        rec.fps = rec.batch / rec.median_s
        job = _Job(rec.method, rec.backend, rec.height, rec.width, rec.batch, rec.mode, rec.output, rec.precision)
        if model is not None:
            net = getattr(model, "net", model)  # an OpenVinoFlowModel runs a copy of the NeuFlow
            rec.params = sum(p.numel() for p in net.parameters())
            if config.flops:  # the same arithmetic as the fp32 PyTorch network
                flop_step = step if net is model else _neuflow_step(
                    net, *bench_frames(job.height, job.width, batch=job.batch), job.mode, job.output, "fp32")
                rec.gflops = count_gflops(flop_step) / job.batch
                rec.effective_gflops_per_s = rec.gflops * rec.fps
                if job.precision in yardstick:
                    rec.matmul_gflops_per_s = yardstick[job.precision]
                    rec.fraction_of_matmul = rec.effective_gflops_per_s / yardstick[job.precision]
        if meter is not None and rec.device == device.type:
            say(f"memory {job.method} {job.backend} {job.mode} {job.output} {job.precision}")
            try:
                rec.peak_mem_mb = meter.peak_mb(job)
                if model is not None and config.budget_gb is not None:
                    fixed = sum(t.numel() * t.element_size() for t in net.state_dict().values()) / 2 ** 20
                    rec.max_batch_in_budget = _max_batch_in_budget(meter, job, rec.peak_mem_mb, fixed,
                                                                   config.budget_gb * 1024)
            except RuntimeError as exc:  # the worker failed; timing and FLOPs stand
                rec.note = "memory " + _failure(exc)
    return records, yardstick


# ---------------------------------------------------------------- the run

def _load_average() -> float | None:
    """The 1-minute load average (other work competing for the CPU), or None where unknown."""
    try:
        return os.getloadavg()[0]
    except OSError:
        return None


def _environment(config: BenchConfig, device: torch.device, random_weights: bool) -> dict[str, Any]:
    cpu = platform.processor()
    with contextlib.suppress(OSError), open("/proc/cpuinfo") as fh:
        cpu = next((ln.split(":", 1)[1].strip() for ln in fh if ln.startswith("model name")), cpu)
    env = {"torch": torch.__version__, "opencv": cv2.__version__, "python": platform.python_version(),
           "cpu": cpu, "cores": os.cpu_count(), "threads": config.threads or torch.get_num_threads(),
           "device": str(device), "random_weights": random_weights, "warmup": config.warmup,
           "repeats": config.repeats, "timing": "interleaved", "memory_budget_gb": config.budget_gb}
    if device.type == "cuda":
        env["gpu"] = torch.cuda.get_device_name(device)
    return env


def run_benchmark(models: Mapping[str, NeuFlow], config: BenchConfig, *, accuracy: Sequence | None = None,
                  accuracy_name: str = "", random_weights: bool = False,
                  progress: Callable[[str], None] | None = None) -> BenchReport:
    """Measure NeuFlow variants and the peers on the same frames, in one run.

    Args:
        models: NeuFlow variants by name (e.g. ``{"neuflow": model}``), fp32; each is moved to
            ``config.device`` and put in eval mode. The first one is the reference of the ratios.
        config: sizes, modes, outputs, precisions, backends, device, threads, repeats, peers, and
            what to measure.
        accuracy: optional dataset (dataset contract); each method's full-resolution EPE on it
            fills the records' ``epe`` (for the EPE-vs-FPS plot).
        accuracy_name: the dataset's name, for the environment record.
        random_weights: recorded in the environment (speed does not depend on the weights).
        progress: called with a line of text before each measurement.

    Returns:
        :class:`BenchReport`. ``time_ratio_to_neuflow`` divides a record's median by that of the
        first model's first backend in pair mode, full output, first precision, at the same size.

    Example:
        >>> report = run_benchmark({"neuflow": NeuFlow()}, BenchConfig(sizes=((384, 512),)))  # doctest: +SKIP
        >>> print(report.markdown())  # doctest: +SKIP
    """
    config.check()
    if not models:
        raise InputError("models is empty: give at least one NeuFlow variant by name")
    load_start = _load_average()
    device = torch.device(config.device)
    models = {k: m.to(device).eval() for k, m in models.items()}
    say = progress or (lambda line: None)
    saved_threads, saved_cv = torch.get_num_threads(), cv2.getNumThreads()
    if config.threads:
        torch.set_num_threads(config.threads)
        cv2.setNumThreads(config.threads)
    cache: _Cache = {}
    meter = _MemoryMeter(models, device, config.threads, cache) if config.memory else None
    records: list[BenchRecord] = []
    try:
        precisions = list(dict.fromkeys(("fp32", "bf16", *config.precisions))) if config.yardstick else []
        yardsticks: dict[str, list[float]] = {p: [] for p in precisions}
        for h, w in config.sizes:
            jobs = [_Job(name, backend, h, w, config.batch, mode, output, precision)
                    for name in models for backend in config.backends for mode in config.modes
                    for output in config.outputs for precision in config.precisions]
            jobs += [_Job(peer, "-", h, w, 1) for peer in config.peers]
            size_records, size_yardstick = _measure_size(jobs, models, config, device, meter, precisions, cache,
                                                         say)
            for p, v in size_yardstick.items():
                yardsticks[p].append(v)
            reference = next((r.median_s for r in size_records if r.method in models and r.mode == "pair"
                              and r.output == "full"), None)
            for rec in size_records:
                if rec.median_s is not None and reference:
                    rec.time_ratio_to_neuflow = rec.median_s / reference
            records += size_records
        if accuracy is not None:
            _fill_epe(records, models, accuracy, device, cache, say)
    finally:
        if meter is not None:
            meter.close()
        torch.set_num_threads(saved_threads)
        cv2.setNumThreads(saved_cv)
    env = _environment(config, device, random_weights)
    env["accuracy_dataset"] = accuracy_name if accuracy is not None else None
    env["load_average_1min_start_end"] = [load_start, _load_average()]
    yardstick = {p: statistics.median(v) for p, v in yardsticks.items() if v}
    return BenchReport(records=records, yardstick_gflops_per_s=yardstick, environment=env)


def _fill_epe(records: list[BenchRecord], models: Mapping[str, NeuFlow], dataset: Sequence, device: torch.device,
              cache: _Cache, say: Callable[[str], None]) -> None:
    """Full-resolution EPE on ``dataset`` of every measured method, backend and precision."""
    epe: dict[tuple[str, str, str], float] = {}
    for rec in records:
        key = (rec.method, rec.backend, rec.precision)
        if rec.median_s is None or rec.output != "full" or rec.method.startswith("raft"):
            continue
        if key not in epe:
            say(f"accuracy {' '.join(key)}")
            if rec.method in models:
                model, amp = cache[key]
                result = evaluate(model, dataset, precision=amp, progress=False)
            else:
                result = evaluate(opencv_flow(rec.method), dataset, progress=False)
            epe[key] = result.metrics["epe"]
        rec.epe = epe[key]


def write_json(report: BenchReport, path: str | os.PathLike) -> None:
    """Write the report as JSON (NaN as null), atomically."""
    import json

    def clean(v: Any) -> Any:
        if isinstance(v, float) and not math.isfinite(v):
            return None
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items()}
        if isinstance(v, list):
            return [clean(x) for x in v]
        return v
    text = json.dumps(clean(report.to_dict()), indent=2, allow_nan=False, default=str)
    with atomic_path(path) as tmp:
        tmp.write_text(text + "\n")


def plot_epe_vs_fps(report: BenchReport, path: str | os.PathLike, *, size: tuple[int, int] | None = None) -> None:
    """EPE-vs-FPS scatter (like the paper's Fig. 1) of the records at ``size`` (default: the first), as PNG."""
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError as exc:
        raise MissingFileError("the EPE-vs-FPS plot needs matplotlib, which is not installed; "
                               "install it with: pip install 'neuflow[viz]'") from exc

    rows = [r for r in report.records if r.fps is not None and r.epe is not None and r.mode == "pair"]
    if size is None and rows:
        size = (rows[0].height, rows[0].width)
    rows = [r for r in rows if (r.height, r.width) == size]
    if not rows:
        raise InputError("no record has both FPS and EPE: run the benchmark with an accuracy dataset")
    fig = Figure(figsize=(6, 4.5), dpi=120)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    for i, r in enumerate(rows):
        classical = r.method in _DIS or r.method == "farneback"
        label = r.method if classical else " ".join([r.method] + [r.backend] * (r.backend != "eager") + [r.precision])
        ax.scatter(r.fps, r.epe, s=40, color="tab:blue" if classical else "tab:red")
        ax.annotate(label, (r.fps, r.epe), textcoords="offset points", xytext=(5, 4 - 11 * (i % 3)), fontsize=8)
    ax.set_xscale("log")
    ax.set_xlabel(f"FPS at {size[0]}×{size[1]} ({rows[0].device}, batch {rows[0].batch})")
    ax.set_ylabel(f"EPE on {report.environment.get('accuracy_dataset') or 'the accuracy set'} (px)")
    title = "EPE vs speed, measured in one run"
    if report.environment.get("random_weights"):
        title += " (NeuFlow: random weights)"
    ax.set_title(title, fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
