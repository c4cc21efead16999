"""The inference fast paths against the fp32 reference model."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import neuflow
from neuflow.precision import prepare_for_inference, resolve_device, resolve_precision
from reference import formula_state_dict, load_case


@pytest.fixture(scope="module")
def reference():
    model = neuflow.NeuFlow()
    model.load_state_dict(formula_state_dict(1))
    case = load_case("case_a_eval_b1_128x192.npz")
    return model.eval(), torch.from_numpy(case["img0"]).float(), torch.from_numpy(case["img1"]).float(), case


def test_fp32_channels_last_path_is_exact(reference):
    model, img0, img1, case = reference
    fast = prepare_for_inference(model, precision="fp32", device="cpu")
    with torch.inference_mode():
        flow = fast(img0, img1)[-1]
    assert flow.dtype == torch.float32
    np.testing.assert_allclose(flow.numpy(), case["flow_0"], atol=1e-4, rtol=1e-4)


def test_bf16_path_stays_close_to_fp32(reference):
    model, img0, img1, case = reference
    fast = prepare_for_inference(model, precision="bf16", device="cpu")
    with torch.inference_mode():
        flow = fast(img0, img1)[-1]
    assert flow.dtype == torch.float32 and next(fast.parameters()).dtype == torch.bfloat16
    epe = np.linalg.norm(flow.numpy() - case["flow_0"], axis=1).mean()
    magnitude = np.linalg.norm(case["flow_0"], axis=1).mean()
    assert epe < 0.05 * magnitude  # random weights amplify rounding; trained weights: see benchmarks/


def test_prepare_does_not_touch_the_original(reference):
    model = reference[0]
    prepare_for_inference(model, precision="bf16", device="cpu")
    assert next(model.parameters()).dtype == torch.float32


@pytest.mark.parametrize("native_bf16, auto_cpu", [(True, "bf16"), (False, "fp32")], ids=["amx", "no-amx"])
def test_resolve_precision(monkeypatch, native_bf16, auto_cpu):
    monkeypatch.setattr(neuflow.precision, "cpu_has_native_bf16", lambda: native_bf16)  # the host's CPU does not matter
    assert resolve_precision("fp32", "cpu") == "fp32"
    assert resolve_precision("auto", "cpu") == auto_cpu
    assert resolve_precision("auto", "cuda") == "fp16"
    with pytest.raises(neuflow.InputError, match="precision must be one of auto, fp32, bf16, fp16, int8, got 'int4'"):
        resolve_precision("int4", "cpu")
    with pytest.raises(neuflow.InputError, match="precision 'int8' runs on the OpenVINO backend"):
        resolve_precision("int8", "cpu")  # PyTorch has no int8 path
    with pytest.raises(neuflow.InputError, match="'fp16' needs a CUDA device"):
        resolve_precision("fp16", "cpu")


def test_resolve_device():
    assert resolve_device("cpu").type == "cpu"
    with pytest.raises(neuflow.InputError, match="unknown device 'gpu0'"):
        resolve_device("gpu0")
    if not torch.cuda.is_available():
        with pytest.raises(neuflow.InputError, match="no CUDA GPU is available"):
            resolve_device("cuda")
