"""Memory: what is available (the host's or a container's cgroup limit), and the pre-checks that refuse
an input with a number before it runs out of memory (the network, the variational stage after it,
the benchmark's sizes), and OpenCV's out-of-memory as one line."""

from __future__ import annotations

import re

import cv2
import numpy as np
import pytest
import torch

import neuflow.inference.api as api
from neuflow.bench import BenchConfig, run_benchmark
from neuflow.core import memory
from neuflow.core.errors import InputError
from neuflow.flow.variational import VariationalParams, pyramid_sizes, refine_flow
from neuflow.inference.api import estimate_flow

GIB = 2**30


# ----------------------------------------------------------------------------- the cgroup limit
def _cgroup(monkeypatch, tmp_path, lines: str, files: dict[str, str]):
    """A fake cgroup mount under tmp_path/cgroup and a fake /proc/self/cgroup holding ``lines``."""
    root = tmp_path / "cgroup"
    for name, text in files.items():
        (root / name).parent.mkdir(parents=True, exist_ok=True)
        (root / name).write_text(text)
    root.mkdir(exist_ok=True)
    (tmp_path / "self-cgroup").write_text(lines)
    monkeypatch.setattr(memory, "CGROUP_ROOT", root)
    monkeypatch.setattr(memory, "SELF_CGROUP", tmp_path / "self-cgroup")


def test_cgroup_v2_limit_less_usage_over_the_cgroup_and_its_parents(monkeypatch, tmp_path):
    # the host's MemAvailable misses a container's limit (issue 33): the least headroom of the cgroup
    # and its ancestors counts, the inactive page cache (reclaimed first) as free
    _cgroup(monkeypatch, tmp_path, "0::/box/job\n", {
        "box/job/memory.max": f"{4 * GIB}\n", "box/job/memory.current": f"{3 * GIB}\n",
        "box/job/memory.stat": f"anon 100\ninactive_file {GIB // 2}\nactive_file 7\n",
        "box/memory.max": f"{6 * GIB}\n", "box/memory.current": f"{5 * GIB + GIB // 4}\n"})
    assert memory.cgroup_available_bytes() == GIB - GIB // 4  # the parent's 0.75 GiB, below the job's 1.5
    monkeypatch.setattr(memory, "host_available_bytes", lambda: 20 * GIB)
    assert memory.available_bytes(torch.device("cpu")) == GIB - GIB // 4
    monkeypatch.setattr(memory, "host_available_bytes", lambda: GIB // 8)  # the host can be the tighter one
    assert memory.available_bytes(torch.device("cpu")) == GIB // 8
    (tmp_path / "cgroup/box/memory.max").write_text("max\n")  # v2's "no limit"
    assert memory.cgroup_available_bytes() == GIB + GIB // 2
    (tmp_path / "cgroup/box/job/memory.max").write_text("max\n")
    assert memory.cgroup_available_bytes() is None
    monkeypatch.setattr(memory, "host_available_bytes", lambda: 20 * GIB)
    assert memory.available_bytes(torch.device("cpu")) == 20 * GIB


def test_cgroup_v1_and_a_namespaced_path(monkeypatch, tmp_path):
    unlimited = "9223372036854771712\n"  # what v1 shows without a limit
    _cgroup(monkeypatch, tmp_path, "12:pids:/x\n4:memory,hugetlb:/docker/abc\n0::/\n", {
        "memory/docker/abc/memory.limit_in_bytes": f"{2 * GIB}\n",
        "memory/docker/abc/memory.usage_in_bytes": f"{GIB}\n",
        "memory/docker/abc/memory.stat": f"inactive_file 5\ntotal_inactive_file {GIB // 4}\n",
        "memory/docker/memory.limit_in_bytes": unlimited, "memory/docker/memory.usage_in_bytes": "1\n",
        "memory/memory.limit_in_bytes": unlimited, "memory/memory.usage_in_bytes": "1\n"})
    assert memory.cgroup_available_bytes() == GIB + GIB // 4
    # in a cgroup namespace /proc/self/cgroup names a path the mount does not have: the mount's root is ours
    (tmp_path / "self-cgroup").write_text("0::/host/slice/container\n")
    (tmp_path / "cgroup/memory.max").write_text(f"{GIB}\n")
    (tmp_path / "cgroup/memory.current").write_text(f"{GIB // 2}\n")
    assert memory.cgroup_available_bytes() == GIB // 2
    (tmp_path / "self-cgroup").unlink()  # no cgroups at all (not Linux)
    assert memory.cgroup_available_bytes() is None


# ----------------------------------------------------------------------------- the variational stage
def _needed(message: str) -> float:
    return float(re.search(r"need about ([0-9.]+) GiB", message).group(1))


def test_the_memory_pre_check_counts_the_variational_stage_at_the_input_size(model, monkeypatch):
    # the stage runs at the input size whatever max_side: a 90 MP pair with max_side=512 peaked at twice
    # the memory of the network alone, past the pre-check, into a cv2.error traceback (issue 33, item 11)
    h, w = 1500, 2000
    img = np.zeros((h, w, 3), np.uint8)
    img[::7] = 200
    monkeypatch.setattr(api, "available_bytes", lambda device: 1)
    needs = {}
    for refine in ("none", "variational"):
        with pytest.raises(InputError) as info:
            estimate_flow(img, img, model=model, max_side=128, refine=refine)
        needs[refine] = _needed(str(info.value))
    message = str(info.value)
    assert "\n" not in message and "(network input 96x128)" in message
    stage = memory.refine_bytes(1, pyramid_sizes(h, w, VariationalParams())) / GIB
    assert f"(of which {stage:.1f} GiB for the variational refinement, which runs at the input size" in message
    assert "refine='none', --refine none, skips it" in message
    assert needs["variational"] == pytest.approx(needs["none"] + stage, abs=0.11)
    assert needs["variational"] > 5 * needs["none"]  # the stage dominates once max_side shrinks the network's input
    monkeypatch.setattr(api, "available_bytes", lambda device: int((needs["none"] + 0.1) * GIB))
    assert estimate_flow(img, img, model=model, max_side=128, refine="none").shape == (h, w, 2)
    with pytest.raises(InputError, match="for the variational refinement"):
        estimate_flow(img, img, model=model, max_side=128, refine="variational")


def test_opencv_out_of_memory_in_the_refinement_is_one_line(monkeypatch):
    class Refinement:  # OpenCV's object, failing as it does when an allocation is refused
        def __getattr__(self, name):
            return lambda *args: None

        def calc(self, *args):
            raise cv2.error("OpenCV(4.10.0) /io/opencv/modules/core/src/alloc.cpp:73: error: (-4:Insufficient "
                            "memory) Failed to allocate 5760000000 bytes in function 'OutOfMemoryError'\n")
    monkeypatch.setattr(cv2, "VariationalRefinement_create", Refinement)
    img = np.zeros((64, 96, 3), np.uint8)
    with pytest.raises(InputError) as info:
        refine_flow(img, img, np.zeros((64, 96, 2), np.float32))
    assert str(info.value) == ("the variational refinement of a 64x96 flow ran out of memory (Failed to allocate "
                               "5760000000 bytes); it runs at the input size whatever max_side / scale: skip it "
                               "with refine='none' (--refine none) or use smaller images")

    def other_error(self, *args):  # any other OpenCV error is not memory's: it goes through as it is
        raise cv2.error("OpenCV(4.10.0): error: (-215:Assertion failed) in function 'calc'")
    monkeypatch.setattr(Refinement, "calc", other_error)
    with pytest.raises(cv2.error, match="Assertion failed"):
        refine_flow(img, img, np.zeros((64, 96, 2), np.float32))


# ----------------------------------------------------------------------------- NeuFlow v2's correlation volumes
def test_the_v2_estimate_grows_with_the_square_of_the_pixels():
    # v2's all-pairs correlation at 1/8 holds (h*w/64)^2 fp32 entries: 604 MB at 768x1024 (measured peak above
    # the fixed cost: 0.96 GB), 35 GB at 2000x3000, where v1's whole pass needs about 2 GB
    v1 = [memory.inference_bytes(1, 768 * k, 1024 * k) for k in (1, 2)]
    v2 = [memory.inference_bytes(1, 768 * k, 1024 * k, "neuflow_v2") for k in (1, 2)]
    assert v1[1] == 4 * v1[0] and v2[1] > 11 * v2[0]
    assert 0.9e9 < v2[0] < 1.2e9 and memory.inference_bytes(1, 2000, 3000, "neuflow_v2") > 35e9
    assert memory.inference_bytes(3, 100, 100, "neuflow_v2") == 3 * memory.inference_bytes(1, 112, 112, "neuflow_v2")
    with pytest.raises(ValueError, match="architecture must be one of"):
        memory.inference_bytes(1, 64, 64, "raft")


def test_a_v2_input_too_large_for_its_correlation_volume_is_refused_with_a_number(monkeypatch):
    import neuflow

    v2 = neuflow.models.neuflow_v2_test().eval()
    img = np.zeros((1536, 2048, 3), np.uint8)
    v1_need = memory.inference_bytes(1, 1536, 2048)
    monkeypatch.setattr(api, "available_bytes", lambda device: 3 * v1_need)  # v1 would fit
    with pytest.raises(InputError) as info:
        estimate_flow(img, img, model=v2, refine="none", scale=1.0)  # the default caps the network at 768 px
    message = str(info.value)
    assert "\n" not in message and message.startswith("1536x2048 images (network input 1536x2048) need about ")
    assert _needed(message) > 9 and "shrink them with max_side=" in message  # 9.7 GB: the 1/8 volume alone is 9.7e9


# ----------------------------------------------------------------------------- the benchmark
def test_bench_refuses_a_size_that_cannot_fit_before_anything_runs(model, monkeypatch):
    import neuflow.bench.run as run

    built = []
    monkeypatch.setattr(run, "make_step", lambda *a: built.append(a) or (_ for _ in ()).throw(AssertionError))
    monkeypatch.setattr(run, "available_bytes", lambda device: 4 * GIB)
    config = BenchConfig(sizes=((64, 96), (32, 4_000_000)), peers=(), memory=False, flops=False, yardstick=False,
                         warmup=0, repeats=1)
    with pytest.raises(InputError, match=r"^benchmark size 32x4000000 \(H x W, batch 1\) needs about 4[0-9.]+ GiB of "
                                         r"memory on cpu, but only 4\.0 GiB is available; benchmark smaller sizes$"):
        run_benchmark({"neuflow": model}, config)
    assert not built  # refused before the first size ran
