"""Issue 22's timings at 384x512 on one core, interleaved: CPU classes imitated by oneDNN's ISA cap,
and thread counts under a competing load.

Every configuration runs in a worker process of its own (the ISA cap and OpenMP's settings are read when
the libraries load) pinned to CPU 0; the workers take turns, K calls each per round, so a change of the
host's load hits every configuration alike. Compare within one run.

Usage:
    python benchmarks/cpu_classes.py paths ROUNDS K OUT.json     # paths x CPU classes, 1 thread
    python benchmarks/cpu_classes.py threads ROUNDS K OUT.json   # 1 vs 2 threads, +/- 2 busy threads
"""
import json, os, statistics, subprocess, sys, time

PY = sys.executable
AVX2 = {"ONEDNN_MAX_CPU_ISA": "AVX2", "ATEN_CPU_CAPABILITY": "avx2"}
PATHS = {  # class -> (environment, paths); OpenVINO crashes on the full model below AVX-512, so no AVX2 rows
    "native (AMX)": ({}, ["eager-fp32", "prepared-fp32", "prepared-bf16", "openvino-fp32", "openvino-bf16",
                          "openvino-int8", "default"]),
    "AVX2 (ONEDNN_MAX_CPU_ISA=AVX2)": (AVX2, ["eager-fp32", "prepared-fp32", "default-torch"]),
    "AVX-512 without VNNI/BF16 (ONEDNN_MAX_CPU_ISA=AVX512_CORE)": (
        {"ONEDNN_MAX_CPU_ISA": "AVX512_CORE"}, ["eager-fp32", "prepared-fp32", "openvino-fp32", "openvino-int8",
                                                 "default"]),
}
THREADS = [("1 thread", {}, 1), ("2 threads", {}, 2),
           ("2 threads, GOMP_SPINCOUNT=300000", {"GOMP_SPINCOUNT": "300000"}, 2),
           ("2 threads, OMP_WAIT_POLICY=PASSIVE", {"OMP_WAIT_POLICY": "PASSIVE"}, 2)]


def worker(path: str, threads: int) -> None:
    """Reads 'K' lines from stdin; answers with K call times in ms."""
    import cv2
    import numpy as np
    import torch

    import neuflow
    from neuflow.bench import bench_backend, bench_frames

    torch.set_num_threads(threads)
    img = cv2.GaussianBlur(np.random.default_rng(0).integers(0, 255, (400, 540, 3), dtype=np.uint8), (7, 7), 0)
    a, b = np.ascontiguousarray(img[:384, :512]), np.ascontiguousarray(img[3:387, 2:514])
    if path.startswith("default"):  # estimate_flow as a user calls it, after warm_up
        kw = {} if path == "default" else {"backend": path.split("-")[1]}
        neuflow.warm_up(384, 512, **kw)
        step = lambda: neuflow.estimate_flow(a, b, **kw)  # noqa: E731
    else:
        backend, precision = path.split("-")
        be, (x0, x1) = bench_backend(neuflow.load_model(None), backend, precision), bench_frames(384, 512)
        step = lambda: be.pair(x0, x1)  # noqa: E731
    with torch.inference_mode():
        step(), step()
        print("ready", flush=True)
        for line in sys.stdin:
            times = []
            for _ in range(int(line)):
                start = time.perf_counter()
                step()
                times.append((time.perf_counter() - start) * 1000)
            print(" ".join(f"{t:.1f}" for t in times), flush=True)


def start(name: str, env: dict, path: str, threads: int):
    p = subprocess.Popen(["taskset", "-c", "0", PY, __file__, "worker", path, str(threads)],
                         env=dict(os.environ, **env), stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                         stderr=subprocess.DEVNULL, text=True, bufsize=1)
    if p.stdout.readline().strip() != "ready":
        print("failed:", name, p.wait(), flush=True)
        return None
    return name, p


def main() -> None:
    mode, rounds, k, out = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
    if mode == "paths":
        workers = [start(f"{cls} | {path}", env, path, 1) for cls, (env, paths) in PATHS.items() for path in paths]
        loads = ["none"]
    else:
        workers = [start(name, dict(AVX2, **env), "default-torch", threads) for name, env, threads in THREADS]
        loads = ["none", "2 busy threads"]
    workers = [w for w in workers if w]
    times = {f"{name} | load: {load}": [] for name, _ in workers for load in loads}
    for r in range(rounds):
        for load in loads:
            busy = [subprocess.Popen(["taskset", "-c", "0", PY, "-c", "while True: pass"])
                    for _ in range(2 if load != "none" else 0)]
            time.sleep(0.5 if busy else 0)
            for name, p in workers:
                p.stdin.write(f"{k}\n")
                times[f"{name} | load: {load}"] += [float(t) for t in p.stdout.readline().split()]
            for b in busy:
                b.kill(), b.wait()
        print("round", r, flush=True)
    for _, p in workers:
        p.stdin.close(), p.wait()
    summary = {n: {"median_ms": statistics.median(v), "min_ms": min(v), "n": len(v)} for n, v in times.items()}
    with open(out, "w") as fh:
        json.dump({"mode": mode, "rounds": rounds, "k": k, "loadavg_end": os.getloadavg(), "summary": summary,
                   "raw": times}, fh, indent=1)
    for n, s in summary.items():
        print(f"{n}: median {s['median_ms']:.0f} ms, min {s['min_ms']:.0f} ms")


if __name__ == "__main__":
    if sys.argv[1] == "worker":
        worker(sys.argv[2], int(sys.argv[3]))
    else:
        main()
