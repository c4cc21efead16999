"""One benchmark run: every job at every size, timed interleaved, then FLOPs, memory and accuracy."""

from __future__ import annotations

import copy
import os
import platform
import statistics
from typing import Any, Callable, Mapping, Sequence

import cv2
import torch

from ..backends import FlowBackend
from ..core.errors import InputError, MissingDependencyError, NeuFlowError
from ..core.memory import available_bytes, gib, inference_bytes, refine_bytes
from ..evaluation.evaluate import evaluate
from ..models import NeuFlow, architecture_of
from ..core.options import COMPUTE_PRECISIONS
from ..core.precision import cpu_features, cpu_has_native_bf16, cpu_name, warn_if_emulated_bf16
from ..flow.variational import VariationalParams, pyramid_sizes
from ..inference.refinement import resolve_refine
from .memory import MemoryMeter, max_batch_in_budget
from .records import BenchConfig, BenchRecord, BenchReport, Job, matmul_size
from .steps import (Cache, bench_backend, bench_frames, count_gflops, make_step, matmul_step, neuflow_step, opencv_flow,
                    time_step)


def _failure(exc: BaseException) -> str:
    if isinstance(exc, MissingDependencyError):
        return "not installed: " + str(exc).strip().splitlines()[0][:120]
    if isinstance(exc, ImportError):
        return "not installed (needs torchvision)"
    return "failed: " + (str(exc).strip().splitlines() or [type(exc).__name__])[0][:120]


def _measure_size(jobs: list[Job], models: Mapping[str, NeuFlow], config: BenchConfig, device: torch.device,
                  meter: MemoryMeter | None, yardstick_precisions: Sequence[str], cache: Cache,
                  say: Callable[[str], None]) -> tuple[list[BenchRecord], dict[str, float]]:
    """Every job at one size, and the matmul yardstick (GFLOP/s per precision). The timed calls are
    interleaved (repeat r of every job and of the yardstick, then repeat r + 1), so that a change of load
    on a shared machine affects all methods and the yardstick alike; then FLOPs and memory."""
    live: list[tuple[BenchRecord, Callable[[], None], FlowBackend | None]] = []
    records = []
    for job in jobs:
        is_peer = job.method not in models
        rec = BenchRecord(job.method, job.backend, job.height, job.width, job.mode, job.output, job.precision,
                          "cpu" if is_peer and not job.method.startswith("raft") else device.type, job.batch,
                          cast=job.cast, refine=job.refine,
                          family="" if is_peer else architecture_of(models[job.method]).removeprefix("neuflow_"))
        records.append(rec)
        how = job.backend if job.cast == "-" else f"{job.backend} {job.cast}"
        say(f"warm-up {job.method} {how} {job.height}x{job.width} {job.mode} {job.output} {job.precision}"
            + (f" + {job.refine}" if job.refine != "none" else ""))
        try:
            step, backend = make_step(models, job, device, cache)
            time_step(step, warmup=config.warmup, repeats=0, device=device)
        except (ImportError, RuntimeError, NeuFlowError) as exc:  # no torchvision; a precision this device lacks
            rec.note = _failure(exc)
            continue
        live.append((rec, step, backend))
    matmuls = [matmul_step(p, device, matmul_size(device, p)) for p in yardstick_precisions]
    for mm in matmuls:
        time_step(mm, warmup=2, repeats=0, device=device)
    say(f"timing {len(live)} methods and {len(matmuls)} matmuls x {config.repeats} interleaved repeats")
    steps = [step for _, step, _ in live] + matmuls
    times: list[list[float]] = [[] for _ in steps]
    for _ in range(config.repeats):
        for i, step in enumerate(steps):
            times[i] += time_step(step, warmup=0, repeats=1, device=device)
    yardstick = {p: 2 * matmul_size(device, p) ** 3 / statistics.median(t) / 1e9
                 for p, t in zip(yardstick_precisions, times[len(live):])}
    for (rec, step, backend), t in zip(live, times):
        rec.median_s, rec.min_s, rec.max_s = statistics.median(t), min(t), max(t)
        rec.fps = rec.batch / rec.median_s
        job = Job(rec.method, rec.backend, rec.height, rec.width, rec.batch, rec.mode, rec.output, rec.precision,
                  rec.refine, rec.cast)
        net = None if backend is None else backend.network
        if net is not None:
            rec.params = sum(p.numel() for p in net.parameters())
            if config.flops:  # the same arithmetic as the fp32 PyTorch network (counted by torch)
                flop_step = step if backend.name == "torch" else neuflow_step(
                    bench_backend(net, "torch", "fp32", "autocast"),
                    *bench_frames(job.height, job.width, batch=job.batch), job.mode, job.output)
                rec.gflops = count_gflops(flop_step) / job.batch
                rec.effective_gflops_per_s = rec.gflops * rec.fps
                if job.precision in yardstick:
                    rec.matmul_gflops_per_s = yardstick[job.precision]
                    rec.fraction_of_matmul = rec.effective_gflops_per_s / yardstick[job.precision]
        if meter is not None and rec.device == device.type:
            say(f"memory {job.method} {job.backend} {job.mode} {job.output} {job.precision}")
            try:
                rec.peak_mem_mb = meter.peak_mb(job)
                if net is not None and config.budget_gb is not None:
                    fixed = sum(t.numel() * t.element_size() for t in net.state_dict().values()) / 2 ** 20
                    rec.max_batch_in_budget = max_batch_in_budget(meter, job, rec.peak_mem_mb, fixed,
                                                                  config.budget_gb * 1024)
            except RuntimeError as exc:  # the worker failed; timing and FLOPs stand
                rec.note = "memory " + _failure(exc)
    return records, yardstick


def yardstick_precisions(asked: Sequence[str], device: torch.device) -> list[str]:
    """The precisions of the matmul yardstick: fp32, bf16 where ``device`` computes it natively, and
    the compute precisions ``asked`` for (no int8 yardstick). An emulated precision is timed only when
    asked for, and then with a warning (:func:`neuflow.core.precision.warn_if_emulated_bf16`)."""
    native = ("bf16",) if device.type == "cuda" or cpu_has_native_bf16() else ()
    for p in asked:
        warn_if_emulated_bf16(p, device)
    return [p for p in dict.fromkeys(("fp32", *native, *asked)) if p in COMPUTE_PRECISIONS]


def _refines(model: NeuFlow, asked: Sequence[str]) -> list[str]:
    """The refinements to time for ``model``: ``asked`` with ``"auto"`` resolved for its weights, once each."""
    return list(dict.fromkeys("none" if resolve_refine(r, model) is None else "variational" for r in asked))


def _check_memory(config: BenchConfig, device: torch.device, refine: bool, architecture: str) -> None:
    """Refuse, before anything runs, a size whose frames and network pass (and the variational stage,
    with ``refine``) would not fit in the device's memory (:mod:`neuflow.core.memory`)."""
    have = available_bytes(device)
    for h, w in config.sizes:
        need = 2 * config.batch * 3 * h * w * 4 + inference_bytes(config.batch, h, w, architecture)
        if refine:  # it runs on the CPU: counted with the network, a little cautious on a GPU
            need += refine_bytes(config.batch, pyramid_sizes(h, w, VariationalParams()))
        if have is not None and need > have:
            raise InputError(f"benchmark size {h}x{w} (H x W, batch {config.batch}) needs about {gib(need)} of "
                             f"memory on {device}, but only {gib(have)} is available; benchmark smaller sizes")


def _load_average() -> float | None:
    """The 1-minute load average (other work competing for the CPU), or None where unknown."""
    try:
        return os.getloadavg()[0]
    except OSError:
        return None


def _environment(config: BenchConfig, device: torch.device, random_weights: bool) -> dict[str, Any]:
    env = {"torch": torch.__version__, "opencv": cv2.__version__, "python": platform.python_version(),
           "cpu": cpu_name(), "cpu_flags": cpu_features(), "cpu_native_bf16": cpu_has_native_bf16(),
           "cores": os.cpu_count(), "threads": config.threads or torch.get_num_threads(),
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
        models: NeuFlow variants by name (e.g. ``{"neuflow": model}``), fp32; each runs in eval mode on
            ``config.device`` (as a copy where it is in train mode or elsewhere: the models are not
            changed). The first one is the reference of the ratios.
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
    families = {architecture_of(m) for m in models.values()}
    _check_memory(config, device, any(r != "none" for m in models.values() for r in _refines(m, config.refines)),
                  "neuflow_v2" if "neuflow_v2" in families else "neuflow_v1")  # the larger, models run one by one
    models = {k: copy.deepcopy(m).eval() if m.training else m for k, m in models.items()}  # never switched
    say = progress or (lambda line: None)
    saved_threads, saved_cv = torch.get_num_threads(), cv2.getNumThreads()
    if config.threads:
        torch.set_num_threads(config.threads)
        cv2.setNumThreads(config.threads)
    cache: Cache = {}
    meter = MemoryMeter(models, device, config.threads, cache) if config.memory else None
    records: list[BenchRecord] = []
    try:
        precisions = yardstick_precisions(config.precisions, device) if config.yardstick else []
        refines = {name: _refines(model, config.refines) for name, model in models.items()}
        yardsticks: dict[str, list[float]] = {p: [] for p in precisions}
        rows = [(b, c) for b in config.backends for c in (config.casts if b == "torch" else ("-",))]
        for h, w in config.sizes:
            jobs = [Job(name, backend, h, w, config.batch, mode, output, precision, refine, cast)
                    for name in models for backend, cast in rows for mode in config.modes
                    for output in config.outputs for precision in config.precisions
                    for refine in refines[name] if refine == "none" or output == "full"
                    if precision != "int8" or backend == "openvino"]  # int8: OpenVINO only
            jobs += [Job(peer, "-", h, w, 1) for peer in config.peers]
            size_records, size_yardstick = _measure_size(jobs, models, config, device, meter, precisions, cache,
                                                         say)
            for p, v in size_yardstick.items():
                yardsticks[p].append(v)
            reference = next((r.median_s for r in size_records if r.method in models and r.mode == "pair"
                              and r.output == "full" and r.refine == "none"), None)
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
    env["yardstick_matmul_sides"] = {p: matmul_size(device, p) for p in yardstick}
    return BenchReport(records=records, yardstick_gflops_per_s=yardstick, environment=env)


def _fill_epe(records: list[BenchRecord], models: Mapping[str, NeuFlow], dataset: Sequence, device: torch.device,
              cache: Cache, say: Callable[[str], None]) -> None:
    """Full-resolution EPE on ``dataset`` of every measured method, backend, precision and refinement."""
    epe: dict[tuple[str, str, str, str, str], float] = {}
    for rec in records:
        key = (rec.method, rec.backend, rec.cast, rec.precision, rec.refine)
        if rec.median_s is None or rec.output != "full" or rec.method.startswith("raft"):
            continue
        if key not in epe:
            say(f"accuracy {' '.join(key)}")
            if rec.method in models:
                result = evaluate(cache[key[:4]], dataset, progress=False, refine=rec.refine)
            else:
                result = evaluate(opencv_flow(rec.method), dataset, progress=False)
            epe[key] = result.metrics["epe"]
        rec.epe = epe[key]
    for rec in records:  # the change against fp32: the same backend's (and cast's) fp32 row, else the first
        if rec.epe is None or rec.method not in models:
            continue
        refs = [((r.backend, r.cast) != (rec.backend, rec.cast), r.epe) for r in records
                if r.method == rec.method and r.precision == "fp32"
                and r.refine == rec.refine and r.epe is not None and r.epe > 0]
        if refs:
            rec.epe_change_vs_fp32 = rec.epe / min(refs, key=lambda x: x[0])[1] - 1
