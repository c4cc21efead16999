"""The API's model cache (neuflow.backends.cache) and the default single-pair backend (switching)."""

import os
import threading

import numpy as np
import pytest
import torch

import neuflow
import neuflow.checkpoint
import neuflow.precision
from neuflow.backends import FunctionBackend, SwitchingBackend, TorchBackend, open_backend
from neuflow.backends import cache as backend_cache
from neuflow.checkpoint import save_weights
from neuflow.errors import InputError


def _frames(h=64, w=96, seed=0):
    rng = np.random.default_rng(seed)
    img0 = rng.integers(0, 255, (h, w, 3), dtype=np.uint8)
    return img0, np.roll(img0, 2, axis=1)


@pytest.fixture
def weights(tmp_path, model):
    path = tmp_path / "tiny.pt"
    save_weights(path, model)
    return path


@pytest.fixture
def count_loads(monkeypatch):
    calls = []
    real = neuflow.checkpoint.load_model

    def counting(*args, **kwargs):
        calls.append(args)
        return real(*args, **kwargs)
    monkeypatch.setattr(neuflow.checkpoint, "load_model", counting)
    return calls


def test_cached_flow_equals_uncached(weights):
    img0, img1 = _frames()
    uncached = open_backend(weights=weights, backend="torch", device="cpu", precision="fp32")
    with torch.inference_mode():
        x0, x1 = (torch.from_numpy(i).permute(2, 0, 1)[None].float() for i in (img0, img1))
        expected = uncached.pair(x0, x1)[-1][0].permute(1, 2, 0).numpy()
    for _ in range(2):
        flow = neuflow.estimate_flow(img0, img1, weights=weights, device="cpu", precision="fp32", backend="torch")
        np.testing.assert_array_equal(flow, expected)
    assert backend_cache.cache_size() == 1


def test_repeated_calls_load_once(weights, count_loads):
    img0, img1 = _frames()
    for _ in range(3):
        neuflow.estimate_flow(img0, img1, weights=weights, device="cpu", precision="bf16", backend="torch")
    stream = neuflow.FlowStream(weights=weights, device="cpu", precision="bf16")
    stream.push_many([img0, img1])
    assert len(count_loads) == 1  # FlowStream and estimate_flow share the entry (same key)
    neuflow.estimate_flow(img0, img1, weights=weights, device="cpu", precision="fp32", backend="torch")
    assert len(count_loads) == 2  # another precision: another entry
    stat = weights.stat()  # a rewritten file is loaded again
    os.utime(weights, ns=(stat.st_atime_ns, stat.st_mtime_ns + 10 ** 9))
    neuflow.estimate_flow(img0, img1, weights=weights, device="cpu", precision="fp32", backend="torch")
    assert len(count_loads) == 3
    neuflow.clear_backend_cache()
    neuflow.estimate_flow(img0, img1, weights=weights, device="cpu", precision="fp32", backend="torch")
    assert len(count_loads) == 4


def test_lru_keeps_a_few_entries(weights, count_loads, monkeypatch):
    monkeypatch.setattr(backend_cache, "MAX_ENTRIES", 2)
    img0, img1 = _frames()
    for padding_precision in ("fp32", "bf16", "fp32"):
        neuflow.estimate_flow(img0, img1, weights=weights, device="cpu", precision=padding_precision, backend="torch")
    assert len(count_loads) == 2 and backend_cache.cache_size() == 2


def test_two_threads_share_one_load(weights, count_loads):
    img0, img1 = _frames()
    expected = neuflow.estimate_flow(img0, img1, weights=weights, device="cpu", precision="fp32", backend="torch")
    neuflow.clear_backend_cache()
    count_loads.clear()
    results, errors = [], []

    def work():
        try:
            for _ in range(3):
                results.append(neuflow.estimate_flow(img0, img1, weights=weights, device="cpu", precision="fp32",
                                                     backend="torch"))
        except Exception as exc:  # reported below
            errors.append(exc)
    threads = [threading.Thread(target=work) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors and len(results) == 6
    assert len(count_loads) == 1
    for flow in results:
        np.testing.assert_array_equal(flow, expected)


def test_passed_model_copy_is_cached_and_follows_changes(monkeypatch):
    model = neuflow.neuflow_test().train()
    before = {k: v.clone() for k, v in model.state_dict().items()}
    prepares = []
    real = neuflow.precision.prepare_for_inference
    monkeypatch.setattr("neuflow.backends.pytorch.prepare_for_inference",
                        lambda *a, **k: prepares.append(1) or real(*a, **k))
    img0, img1 = _frames()
    first = neuflow.estimate_flow(img0, img1, model=model, device="cpu", precision="bf16", backend="torch")
    again = neuflow.estimate_flow(img0, img1, model=model, device="cpu", precision="bf16", backend="torch")
    np.testing.assert_array_equal(first, again)
    assert len(prepares) == 1  # the bf16 copy is made once
    assert model.training  # the caller's model is never switched or changed
    for k, v in model.state_dict().items():
        assert torch.equal(v, before[k]), k
    # an in-place change of the weights (an optimiser step) is seen: the copy is made again
    with torch.no_grad():
        for p in model.parameters():
            p.mul_(0.5)
    changed = neuflow.estimate_flow(img0, img1, model=model, device="cpu", precision="bf16", backend="torch")
    neuflow.clear_backend_cache()
    uncached = neuflow.estimate_flow(img0, img1, model=model, device="cpu", precision="bf16", backend="torch")
    assert len(prepares) == 3
    np.testing.assert_array_equal(changed, uncached)
    # a train-mode model in fp32 runs as a cached eval-mode copy, the same flow as an eval-mode model
    fp32 = neuflow.estimate_flow(img0, img1, model=model, device="cpu", precision="fp32", backend="torch")
    eval_flow = neuflow.estimate_flow(img0, img1, model=model.eval(), device="cpu", precision="fp32", backend="torch")
    np.testing.assert_allclose(fp32, eval_flow, atol=1e-5)


def test_entries_go_with_their_model():
    img0, img1 = _frames()
    model = neuflow.neuflow_test().eval()
    neuflow.estimate_flow(img0, img1, model=model, device="cpu", precision="bf16", backend="torch")
    assert backend_cache.cache_size() == 1
    del model
    import gc

    gc.collect()
    assert backend_cache.cache_size() == 0


def test_switching_backend_moves_to_the_compiled_backend(model):
    calls = []

    def other(img0, img1):
        calls.append(tuple(img0.shape))
        return torch.zeros(img0.shape[0], 2, *img0.shape[-2:])
    built = []
    switching = SwitchingBackend(TorchBackend(model, device="cpu", precision="fp32"),
                                 lambda: built.append(1) or FunctionBackend(other), switch_after=3)
    x = torch.rand(1, 3, 64, 96) * 255
    with torch.inference_mode():
        for _ in range(2):
            assert switching.pair(x, x)[-1].abs().sum() > 0  # PyTorch for the first calls of a size
        assert not calls and not built
        switching.pair(x, x)  # the third call of the size runs the other backend, from then on
        switching.pair(x, x)
        assert calls == [(1, 3, 64, 96)] * 2 and built == [1]
        y = torch.rand(1, 3, 64, 128) * 255
        switching.pair(y, y)  # another size starts counting again
        assert len(calls) == 2
        assert switching.warm_up((1, 3, 64, 128))
        switching.pair(y, y)
        assert calls[-1] == (1, 3, 64, 128)


def test_switching_backend_stays_on_torch_when_its_model_is_gone(model):
    switching = SwitchingBackend(TorchBackend(model, device="cpu", precision="fp32"), lambda: None, switch_after=1)
    x = torch.rand(1, 3, 64, 96) * 255
    with torch.inference_mode():
        flow = switching.pair(x, x)[-1]
    assert flow.shape == (1, 2, 64, 96) and not switching.warm_up((1, 3, 64, 96))


def test_int8_needs_openvino_on_the_cpu(model):
    img0, img1 = _frames()
    with pytest.raises(InputError, match="precision 'int8' runs on the OpenVINO backend on the CPU; got backend "
                                         "'torch'"):
        neuflow.estimate_flow(img0, img1, model=model, device="cpu", precision="int8", backend="torch")
    with pytest.raises(InputError, match="precision 'int8' runs on the OpenVINO backend"):
        TorchBackend(model, device="cpu", precision="int8")


@pytest.fixture
def openvino_calls(monkeypatch):
    """Counts of OpenVINO graph conversions and pair calls."""
    pytest.importorskip("openvino")
    from neuflow.backends.openvino import OpenVinoFlowModel

    calls = {"convert": 0, "pair": 0}
    convert, pair = OpenVinoFlowModel._convert, OpenVinoFlowModel.pair

    def counting_convert(self, *args, **kwargs):
        calls["convert"] += 1
        return convert(self, *args, **kwargs)

    def counting_pair(self, *args, **kwargs):
        calls["pair"] += 1
        return pair(self, *args, **kwargs)
    monkeypatch.setattr(OpenVinoFlowModel, "_convert", counting_convert)
    monkeypatch.setattr(OpenVinoFlowModel, "pair", counting_pair)
    return calls


def test_warm_up_compiles_once_for_a_passed_model(emulated_bf16, openvino_calls):
    """On a CPU without bf16 a caller's eval-mode model runs as is in fp32; its warmed-up graph is kept."""
    model = neuflow.neuflow_test().eval()
    assert neuflow.warm_up(64, 96, model=model, device="cpu") == "openvino"
    assert openvino_calls == {"convert": 1, "pair": 1} and backend_cache.cache_size() == 1
    img0, img1 = _frames()
    flow = neuflow.estimate_flow(img0, img1, model=model, device="cpu")
    assert openvino_calls == {"convert": 1, "pair": 2}  # the warmed-up graph ran: nothing compiled again
    on_torch = neuflow.estimate_flow(img0, img1, model=model, device="cpu", backend="torch")
    np.testing.assert_allclose(flow, on_torch, atol=1e-3)  # OpenVINO fp32 against PyTorch fp32
    del model
    import gc

    gc.collect()
    assert backend_cache.cache_size() == 0  # the entry went with its model: the cache held it weakly


def test_switch_after_50_calls_for_a_passed_model(emulated_bf16, openvino_calls, model):
    img0, img1 = _frames()
    for _ in range(SwitchingBackend(TorchBackend(model), lambda: None).switch_after - 1):
        neuflow.estimate_flow(img0, img1, model=model, device="cpu")
    assert openvino_calls == {"convert": 0, "pair": 0} and backend_cache.cache_size() == 1
    neuflow.estimate_flow(img0, img1, model=model, device="cpu")  # the 50th call compiles and runs OpenVINO
    neuflow.estimate_flow(img0, img1, model=model, device="cpu")
    assert openvino_calls == {"convert": 1, "pair": 2}


def test_weakly_held_model_gone(model):
    backend = TorchBackend(neuflow.neuflow_test().eval(), device="cpu", precision="fp32", weak_model=True)
    with pytest.raises(RuntimeError, match="the model of this TorchBackend has been deleted"):
        backend.network
    kept = TorchBackend(model, device="cpu", precision="bf16", weak_model=True)  # a bf16 copy: its own, held
    assert kept.network is not model and next(kept.network.parameters()).dtype == torch.bfloat16


def test_stream_keeps_its_model_alive(emulated_bf16):
    """The cache holds a caller's fp32 model weakly; a FlowStream made with a temporary model still runs."""
    stream = neuflow.FlowStream(neuflow.neuflow_test().eval(), device="cpu")
    import gc

    gc.collect()
    img0, img1 = _frames()
    assert stream.push(img0) is None and stream.push(img1).shape == (64, 96, 2)
