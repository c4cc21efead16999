"""Throughput of the synthetic pair generator (``neuflow.data.synthetic.generate_pair``), one process.

Run: ``.venv/bin/python benchmarks/bench_synthetic.py [--pairs 40] [--repeats 3] [--cv2-threads 1]``

For 384x512 and 256x320 it prints:

* ``pairs/s``: wall-clock throughput over all repeats (what a DataLoader worker delivers now);
* ``best pairs/s``: from the fastest of the repeats of each seed (the least disturbed by other
  jobs on a shared machine; the same seeds are rendered in every repeat);
* ``CPU ms/pair``: process CPU time per pair, all threads.

The load average is printed before and after: on a shared machine the figures fall as it rises.
"""

from __future__ import annotations

import argparse
import os
import time

import cv2
import numpy as np

from neuflow.data.synthetic import SyntheticConfig, generate_pair


def measure(size: tuple[int, int], pairs: int, repeats: int, config: SyntheticConfig) -> tuple[float, float, float]:
    """``(pairs/s, best-of-repeats pairs/s, CPU ms per pair)`` over seeds ``0..pairs-1``."""
    generate_pair(10_000, size, config)  # warm-up: noise banks, caches
    times = np.empty((repeats, pairs))
    cpu = time.process_time()
    for r in range(repeats):
        for seed in range(pairs):
            start = time.perf_counter()
            generate_pair(seed, size, config)
            times[r, seed] = time.perf_counter() - start
    cpu = time.process_time() - cpu
    return times.size / times.sum(), pairs / times.min(axis=0).sum(), 1000 * cpu / times.size


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=40, help="distinct seeds per size")
    parser.add_argument("--repeats", type=int, default=3, help="renders of each seed")
    parser.add_argument("--cv2-threads", type=int, default=None, help="cv2.setNumThreads (default: OpenCV's)")
    args = parser.parse_args()
    if args.cv2_threads is not None:
        cv2.setNumThreads(args.cv2_threads)
    config = SyntheticConfig()
    print(f"cv2 threads: {cv2.getNumThreads()}, CPUs: {os.cpu_count()}, load average: {os.getloadavg()[0]:.2f}")
    print(f"{'size':>9} | {'pairs/s':>8} | {'best pairs/s':>12} | {'CPU ms/pair':>11}")
    for size in ((384, 512), (256, 320)):
        rate, best, cpu_ms = measure(size, args.pairs, args.repeats, config)
        print(f"{size[0]:>4}x{size[1]:<4} | {rate:8.1f} | {best:12.1f} | {cpu_ms:11.1f}")
    print(f"load average after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
