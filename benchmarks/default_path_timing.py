"""Issue 16's timings at 384x512 in one interleaved run: eager fp32, prepared bf16, OpenVINO bf16 and
int8 pairs; estimate_flow's default call in a loop; 1/8-output streams raw and through FlowStream.

Usage: python benchmarks/default_path_timing.py [REPEATS] [OUT.json]. With NEUFLOW_PAUSE_PID set, that
process is stopped (SIGSTOP) during the timed loop only (at most 100 s) and resumed in a finally block.
"""
import os, signal, statistics, time, json, sys
import numpy as np, torch
torch.set_num_threads(2)
import neuflow
from neuflow.backends import TorchBackend
from neuflow.backends.openvino import OpenVinoFlowModel
from neuflow.bench import bench_frames
from neuflow.bench.steps import neuflow_step
H, W = 384, 512
m = neuflow.load_model(None)
a, b = bench_frames(H, W)
na, nb = (x[0].permute(1, 2, 0).round().to(torch.uint8).numpy() for x in (a, b))
eager = TorchBackend(m, precision="fp32", cast="autocast")
prep = TorchBackend(m, precision="bf16")
ovb = OpenVinoFlowModel(m, precision="bf16")
ovi = OpenVinoFlowModel(m, precision="int8")
t = time.perf_counter(); print("warm_up ->", neuflow.warm_up(H, W), round(time.perf_counter() - t, 1), "s", flush=True)
streams = {k: neuflow.FlowStream(model=be, output="s8") for k, be in (("prep", prep), ("ovb", ovb), ("ovi", ovi))}
frames = [na, nb]
state = {"i": 0}
def push(s):
    def f():
        state["i"] += 1; s.push(frames[state["i"] % 2])
    return f
steps = {
  "pair eager fp32": lambda: eager.pair(a, b), "pair prepared bf16": lambda: prep.pair(a, b),
  "pair ov bf16": lambda: ovb.pair(a, b), "pair ov int8": lambda: ovi.pair(a, b),
  "estimate_flow default": lambda: neuflow.estimate_flow(na, nb),
  "estimate_flow model=ov bf16": lambda: neuflow.estimate_flow(na, nb, model=ovb),
  "stream s8 raw prepared bf16": neuflow_step(prep, a, b, "stream", "s8"),
  "stream s8 raw ov bf16": neuflow_step(ovb, a, b, "stream", "s8"),
  "stream s8 raw ov int8": neuflow_step(ovi, a, b, "stream", "s8"),
  "FlowStream s8 prepared bf16": push(streams["prep"]), "FlowStream s8 ov bf16": push(streams["ovb"]),
  "FlowStream s8 ov int8": push(streams["ovi"]),
}
with torch.inference_mode():
    for f in steps.values():
        for _ in range(3): f()
    pid = int(os.environ["NEUFLOW_PAUSE_PID"]) if os.environ.get("NEUFLOW_PAUSE_PID") else None
    times = {k: [] for k in steps}
    if pid:
        os.kill(pid, signal.SIGSTOP)
    try:
        t0 = time.perf_counter()
        for r in range(int(sys.argv[1]) if len(sys.argv) > 1 else 15):
            for k, f in steps.items():
                t = time.perf_counter(); f(); times[k].append(time.perf_counter() - t)
            if time.perf_counter() - t0 > 100: break
    finally:
        if pid:
            os.kill(pid, signal.SIGCONT)
med = {k: statistics.median(v) for k, v in times.items()}
ref = med["pair eager fp32"]
for k, v in med.items():
    print(f"{k:32s} {1000*v:7.1f} ms  {1/v:6.1f} FPS  eager fp32 / this {ref/v:5.2f}x  min {1000*min(times[k]):.1f}")
print("default / ov bf16 model call:", med["estimate_flow default"] / med["pair ov bf16"])
print("load", os.getloadavg(), "repeats", len(times["pair ov bf16"]))
json.dump({"median_s": med, "min_s": {k: min(v) for k, v in times.items()}}, open(sys.argv[2] if len(sys.argv) > 2 else "default_path_timing.json", "w"), indent=1)
