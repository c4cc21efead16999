"""NeuFlow v2 deployed: conv+BatchNorm fusion (the fast PyTorch path), OpenVINO fp32 (and the routing of
bf16/int8), ONNX export checked by the bare ONNX Runtime session; int8 itself is in tests/isolated/int8_cases.py."""

from __future__ import annotations

import pytest
import torch
import torch.nn as nn

import neuflow
from neuflow.backends import open_backend
from neuflow.backends.pytorch import TorchBackend
from neuflow.core.precision import prepare_for_inference
from neuflow.hub.checkpoint import save_weights
from neuflow.models import NeuFlowV2, neuflow_v2_test
from neuflow.models.fusion import fuse_conv_batchnorm
from reference import formula_state_dict, load_case

ATOL = 1e-4


def _error(actual: torch.Tensor, expected: torch.Tensor) -> float:
    """The largest error, absolute where |expected| <= 1 and relative above (the fidelity tests' measure)."""
    expected = expected.float()
    return float(((actual.float() - expected).abs() / expected.abs().clamp(min=1.0)).max())


def _frames(h: int, w: int, b: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(1)
    img0 = torch.rand(b, 3, h, w, generator=g) * 255
    return img0, torch.roll(img0, shifts=(1, 2), dims=(2, 3))


def _batchnorms(model: nn.Module) -> int:
    return sum(type(m) is nn.BatchNorm2d for m in model.modules())


@pytest.fixture(scope="module")
def tiny():
    """The tiny v2 with running statistics that are not the identity (so that folding them is tested)."""
    torch.manual_seed(0)
    model = neuflow_v2_test()
    g = torch.Generator().manual_seed(2)
    with torch.no_grad():
        for m in model.modules():
            if isinstance(m, nn.BatchNorm2d):
                m.running_mean.uniform_(-0.2, 0.2, generator=g)
                m.running_var.uniform_(0.5, 2.0, generator=g)
                m.weight.uniform_(0.9, 1.1, generator=g)
                m.bias.uniform_(-0.1, 0.1, generator=g)
    return model.eval()


# ----------------------------------------------------------------------------- conv+BN fusion
def test_fusion_folds_every_conv_batchnorm_pair_and_keeps_the_flow(tiny):
    fused = prepare_for_inference(tiny, dtype=torch.float32, device=torch.device("cpu"), fuse=fuse_conv_batchnorm)
    assert _batchnorms(tiny) == 16 and _batchnorms(fused) == 0  # 7 blocks x 2 + the two 1/8 merges
    assert fuse_conv_batchnorm(fused) == 0  # folded once
    conv = fused.backbone.block_8_1.conv1
    assert conv.bias is not None and conv.weight.is_contiguous(memory_format=torch.channels_last)
    img0, img1 = _frames(48, 72, b=2)
    with torch.inference_mode():
        ref = tiny(img0, img1, output="both")
        got = fused(img0, img1, output="both")
    assert all(_error(g, r) <= ATOL for g, r in zip(got, ref))
    with pytest.raises(ValueError, match="eval mode"):
        fuse_conv_batchnorm(neuflow_v2_test().train())


def test_fused_channels_last_official_model_reproduces_the_official_vectors():
    """The fast path of the full model with official-layout weights, against the official code's flow
    (tests/data/v2_case_a) and the unfused model, in float32."""
    model = NeuFlowV2()
    model.load_state_dict(formula_state_dict(11, "v2_state_dict_schema.json"), strict=True)
    model.eval()
    ref = load_case("v2_case_a_eval_b1_64x96.npz")
    img0, img1 = (torch.from_numpy(ref[k]).float() for k in ("img0", "img1"))
    backend = TorchBackend(model, device=torch.device("cpu"), precision="fp32", owned=False)
    assert backend.network is model  # a caller's fp32 model runs as it is ...
    fused = prepare_for_inference(model, dtype=torch.float32, device=torch.device("cpu"), fuse=fuse_conv_batchnorm)
    with torch.inference_mode():
        plain, fast = model(img0, img1)[-1], fused(img0, img1)[-1]
    assert _error(fast, plain) <= ATOL
    assert _error(fast, torch.from_numpy(ref["flow_0"])) <= ATOL
    assert float(fast.abs().max()) > 1.0  # a real flow


@pytest.mark.filterwarnings("ignore:precision 'bf16' is emulated")
def test_torch_backend_fuses_the_converted_network_never_the_callers(tiny, tmp_path):
    bf16 = open_backend(tiny, backend="torch", device="cpu", precision="bf16")
    assert bf16.network is not tiny and _batchnorms(bf16.network) == 0 and _batchnorms(tiny) == 16
    assert open_backend(tiny, backend="torch", device="cpu", precision="fp32").network is tiny  # as it is
    autocast = open_backend(tiny, backend="torch", device="cpu", precision="bf16", cast="autocast")
    assert autocast.network is tiny  # float32 weights under autocast: the model itself, unfused
    # a network loaded for the backend is its own: converted (folded, channels-last) in place where needed
    save_weights(tmp_path / "tiny_v2.pt", tiny)
    loaded = []
    import neuflow.hub.builders as builders

    real = builders.load_resolved
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(builders, "load_resolved", lambda *a, **k: loaded.append(real(*a, **k)) or loaded[-1])
        own = open_backend(weights=tmp_path / "tiny_v2.pt", backend="torch", device="cpu", precision="bf16")
        plain = open_backend(weights=tmp_path / "tiny_v2.pt", backend="torch", device="cpu", precision="fp32")
    assert own.network is loaded[0] and _batchnorms(own.network) == 0  # no copy
    assert next(own.network.parameters()).dtype == torch.bfloat16
    assert plain.network is loaded[1] and _batchnorms(plain.network) == 16  # fp32: runs as loaded
    img0, img1 = _frames(40, 56)
    with torch.inference_mode():
        ref = tiny(img0, img1)[-1]
    got = own.pair(img0, img1)[-1]
    assert got.dtype == torch.float32 and (got - ref).norm(dim=1).mean() < 0.5 + 0.1 * ref.norm(dim=1).mean()
    f0, f1 = own.encode(img0), own.encode(img1, context=False)
    torch.testing.assert_close(own.decode(f0, f1)[-1], got, atol=1e-3, rtol=1e-3)  # stream mode = pair


# ----------------------------------------------------------------------------- OpenVINO and ONNX
def test_open_backend_routes_v2_to_openvino_and_int8(tiny):
    pytest.importorskip("openvino")
    from neuflow.backends.openvino import OpenVinoBackend

    ov = open_backend(tiny, backend="openvino", device="cpu", precision="fp32")
    assert isinstance(ov, OpenVinoBackend) and isinstance(ov.network, NeuFlowV2) and ov.precision == "fp32"
    assert (ov.network.iters_s16, ov.network.iters_s8) == (tiny.iters_s16, tiny.iters_s8)
    auto = open_backend(tiny, device="cpu", prefer_openvino=True)  # neuflow infer's choice for long inputs
    assert auto.name == "openvino"
    assert open_backend(tiny, device="cpu").name == "torch"  # a short run stays with PyTorch
    pytest.importorskip("nncf")
    assert open_backend(tiny, device="cpu", precision="int8").precision == "int8"


def test_export_metadata_names_the_family_and_its_iterations(tiny):
    from neuflow.inference.export import export_metadata

    model = neuflow_v2_test()
    model.iters_s16, model.iters_s8 = 2, 5
    assert export_metadata(model) == {"neuflow_architecture": "neuflow_v2", "neuflow_iters_s16": "2",
                                      "neuflow_iters_s8": "5"}
    assert export_metadata(neuflow.models.neuflow_test()) == {"neuflow_architecture": "neuflow_v1",
                                                             "neuflow_refine_passes": "1"}


@pytest.mark.slow  # compiles four graphs
def test_openvino_fp32_equals_pytorch_for_v2(tiny):
    pytest.importorskip("openvino")
    from neuflow.backends.openvino import OpenVinoBackend

    fast = OpenVinoBackend(tiny, precision="fp32", threads=1)
    for size in ((64, 96), (72, 100)):  # a multiple of 16 and a padded size
        img0, img1 = _frames(*size)
        with torch.inference_mode():
            ref = tiny(img0, img1)[-1]
        assert _error(fast(img0, img1)[-1], ref) <= ATOL
    img0, img1 = _frames(64, 96)
    with torch.inference_mode():
        ref_s8 = tiny(img0, img1, output="s8")[-1]
    f0, f1 = fast.encode(img0), fast.encode(img1, context=False)
    assert _error(fast.decode(f0, f1, output="s8")[-1], ref_s8) <= ATOL
    assert float(ref_s8.abs().max()) > 0.1


@pytest.mark.slow  # exports and checks an ONNX graph
def test_cli_exports_a_v2_file_that_bare_onnxruntime_runs(tiny, tmp_path, capsys):
    onnx = pytest.importorskip("onnx")
    ort = pytest.importorskip("onnxruntime")
    from neuflow.cli import main

    model = neuflow_v2_test()
    model.load_state_dict(tiny.state_dict())
    model.eval().iters_s8 = 3  # the counts frozen into the graph: here --iters-s8's, else the file's defaults
    save_weights(tmp_path / "v2.pt", tiny)
    out = tmp_path / "v2.onnx"
    assert main(["export", "onnx", "--weights", str(tmp_path / "v2.pt"), "-o", str(out), "--height", "48",
                 "--width", "64", "--iters-s8", "3"]) == 0
    meta = {p.key: p.value for p in onnx.load(str(out)).metadata_props}
    assert meta["neuflow_architecture"] == "neuflow_v2" and (meta["neuflow_iters_s16"], meta["neuflow_iters_s8"]) == \
        ("1", "3") and meta["neuflow_exporter"] == "dynamo"
    img0, img1 = _frames(48, 64)
    session = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    got = session.run(["flow"], {"img0": img0.numpy(), "img1": img1.numpy()})[0]
    with torch.inference_mode():
        ref = model(img0, img1)[-1]
        other = model(img0, img1, iters_s8=8)[-1]
    assert _error(torch.from_numpy(got), ref) <= 1e-3 and float(ref.abs().max()) > 0.1
    assert float((torch.from_numpy(got) - other).abs().max()) > 1e-2  # really the 3 iterations
    from neuflow.backends import OnnxBackend, family
    assert family(OnnxBackend(out)) == "neuflow_v2"  # its memory estimate counts v2's correlation volumes
    save_weights(tmp_path / "v1.pt", neuflow.models.neuflow_test())
    assert main(["export", "onnx", "--weights", str(tmp_path / "v1.pt"), "-o", str(tmp_path / "v1.onnx"),
                 "--height", "48", "--width", "64", "--iters-s8", "3"]) == 2  # one line, before any export
    assert "--iters-s8 sets NeuFlow v2's iteration counts; these weights are NeuFlow v1's" in capsys.readouterr().err
