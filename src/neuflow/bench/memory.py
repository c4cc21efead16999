"""Peak memory of one call: in-process on CUDA, in a worker process on CPU (resident-set high-water mark)."""

from __future__ import annotations

import copy
import dataclasses
import gc
import os
import pickle
import subprocess
import sys
from typing import Any, Mapping

import cv2
import torch

from ..models import NeuFlow
from .records import Job
from .steps import Cache, make_step, sync


def _status_kb(key: str) -> int:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith(key + ":"):
                return int(line.split()[1])
    raise OSError(f"/proc/self/status has no {key}")


def _worker_peak_mb(models: Mapping[str, NeuFlow], job: Job, cache: Cache) -> float:
    """In the worker: resident-set increase (MB) from before the frames exist to the peak of one call
    (after one warm-up call)."""
    gc.collect()
    base = _status_kb("VmRSS")
    step, _ = make_step(models, job, torch.device("cpu"), cache)
    step()
    gc.collect()
    with open("/proc/self/clear_refs", "w") as fh:  # "5" resets the peak resident set (VmHWM) to now
        fh.write("5")
    step()
    return max(0.0, (_status_kb("VmHWM") - base) / 1024)  # can dip a few KB below zero at tiny sizes


def worker_main() -> None:
    """The CPU memory worker (``python -c``): reads pickled ``(models, threads)``, then jobs, from stdin;
    writes a pickled ``("ok", MB)`` or ``("error", message)`` per job. Library output goes to stderr."""
    replies = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)
    requests = sys.stdin.buffer
    models, threads = pickle.load(requests)
    if threads:
        torch.set_num_threads(threads)
        cv2.setNumThreads(threads)
    cache: Cache = {}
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


class MemoryMeter:
    """Peak memory of a job: in-process on CUDA, in one worker process on CPU (started with
    ``python -c`` and fed over a pipe, so it works from scripts, notebooks and stdin alike)."""

    def __init__(self, models: Mapping[str, NeuFlow], device: torch.device, threads: int | None,
                 cache: Cache) -> None:
        self.models, self.device, self.cache, self._proc = models, device, cache, None
        self._primed: set[tuple[str, str, str]] = set()
        if device.type == "cpu":
            env = dict(os.environ, MALLOC_MMAP_THRESHOLD_="65536")  # freed tensors go back to the OS at once
            self._proc = subprocess.Popen([sys.executable, "-c", "from neuflow.bench.memory import worker_main; "
                                           "worker_main()"], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                          env=env)
            # copies: the caller's models are not moved; waits until the worker is up
            self._send({k: copy.deepcopy(m).cpu() for k, m in models.items()}, threads)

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

    def peak_mb(self, job: Job) -> float:
        """Peak memory increase of one call of ``job`` (MB). The first job of each method, backend and
        precision is preceded by a small call (64x64; 128x128 for RAFT, whose correlation pyramid needs
        it) whose one-time allocations (thread pools, kernel caches) would otherwise be counted."""
        key = (job.method, job.backend, job.cast, job.precision)
        if key not in self._primed:
            self._primed.add(key)
            side = 128 if job.method.startswith("raft") else 64
            self.peak_mb(dataclasses.replace(job, height=side, width=side, batch=1))
        if self._proc is not None:
            return self._send(job)
        sync(self.device)
        torch.cuda.empty_cache()
        base = torch.cuda.memory_allocated(self.device)
        step, _ = make_step(self.models, job, self.device, self.cache)
        step()
        sync(self.device)
        torch.cuda.reset_peak_memory_stats(self.device)
        step()
        sync(self.device)
        return (torch.cuda.max_memory_allocated(self.device) - base) / 2 ** 20


def max_batch(peak1_mb: float, peak2_mb: float, fixed_mb: float, budget_mb: float, batch: int = 1) -> int | None:
    """Largest batch ``b`` with ``fixed + a + k * b <= budget``, on the line through the peaks measured
    at ``batch`` and ``2 * batch``; None when the peaks do not grow with the batch (too small to tell)."""
    per_item = (peak2_mb - peak1_mb) / batch
    if per_item < 0.05:
        return None
    offset = peak1_mb - per_item * batch
    return max(0, int((budget_mb - fixed_mb - offset) // per_item))


def max_batch_in_budget(meter: MemoryMeter, job: Job, peak: float, fixed_mb: float, budget_mb: float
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
