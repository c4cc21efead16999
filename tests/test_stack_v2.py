"""NeuFlow v2 through the house: registry entries, builders, the one loader, a fetch by name from a loopback
server, the API (estimate_flow, FlowStream) and the command line (infer, eval), on small sizes."""

from __future__ import annotations

import dataclasses
import http.server
import io
from pathlib import Path

import numpy as np
import pytest
import torch

import neuflow
from helpers import loopback_server
from neuflow.cli import main
from neuflow.core.errors import CheckpointError, DownloadError, InputError
from neuflow.hub import registry
from neuflow.hub.builders import get_model, list_models, load_model
from neuflow.hub.checkpoint import save_weights
from neuflow.hub.digests import git_blob_sha1
from neuflow.hub.registry import NeuFlowWeights
from neuflow.io import read_flow, write_image
from neuflow.models import NeuFlowV2, neuflow_v2_test

V2_NAMES = ["v2_things", "v2_sintel", "v2_mixed"]
#: The official repository's tree (github.com/neufieldrobotics/NeuFlow_v2, main): file -> git blob SHA-1.
OFFICIAL_BLOBS = {"neuflow_things.pth": "a1cff3c49d80fc1dde3c655119c0e23898a1b0f6",
                  "neuflow_sintel.pth": "36a2f3a2a7d9896237655c459fc845096100c92e",
                  "neuflow_mixed.pth": "2152e111910de87297af42923d6ed679958b713d"}


# ----------------------------------------------------------------------------- registry and builders
def test_registry_entries_of_the_official_v2_files(monkeypatch):
    monkeypatch.delenv("NEUFLOW_WEIGHTS_URL", raising=False)
    assert registry.list_weights("neuflow_v2") == V2_NAMES and registry.list_weights("neuflow_v2_test") == []
    for name, member in zip(V2_NAMES, (NeuFlowWeights.V2_THINGS, NeuFlowWeights.V2_SINTEL, NeuFlowWeights.V2_MIXED)):
        info = registry.weights_info(name)
        assert member.value is info and NeuFlowWeights(name.upper()) is member
        assert info.builder == "neuflow_v2" and info.num_params == 9_029_536 and "Apache-2.0" in info.license
        assert info.iterations == {"iters_s16": 1, "iters_s8": 8} and info.training_data
        assert info.url == f"https://github.com/neufieldrobotics/NeuFlow_v2/raw/main/{info.source_file_name}"
        assert info.git_blob_sha1 == OFFICIAL_BLOBS[info.source_file_name]
        assert info.file_name == f"neuflow_{name}.pth"  # apart from v1's files of the same upstream name
    things = registry.weights_info("v2_things")
    assert things.metrics == {"sintel/train_clean/epe": 1.24, "sintel/train_final/epe": 2.67,
                              "kitti2015/train/epe": 4.33, "kitti2015/train/fl_all": 15.3}
    assert NeuFlowWeights.V2_THINGS.meta["iterations"] == {"iters_s16": 1, "iters_s8": 8}
    monkeypatch.setenv("NEUFLOW_WEIGHTS_URL", "https://mirror.example/nf")
    assert things.url == "https://mirror.example/nf/neuflow_v2_things.pth"  # a mirror serves the registry's names
    assert len({info.file_name for info in registry.WEIGHTS.values()}) == len(registry.WEIGHTS)


def test_builders_and_listing():
    assert list_models() == ["neuflow_v1", "neuflow_v2"] and neuflow.neuflow_v2 is neuflow.hub.builders.neuflow_v2
    model = neuflow.neuflow_v2()
    assert isinstance(model, NeuFlowV2) and model.training and model.weights_info is None
    assert sum(p.numel() for p in model.parameters()) == 9_029_536 and (model.iters_s16, model.iters_s8) == (1, 8)
    assert isinstance(get_model("neuflow_v2"), NeuFlowV2)
    assert get_model("neuflow_v2_test").config["feature_dim_s16"] == 16
    assert neuflow.neuflow_v2(feature_dim_s1=8).config["feature_dim_s1"] == 8
    with pytest.raises(InputError, match=r"^weights 'things' are for neuflow_v1, not neuflow_v2; weights for "
                                         r"neuflow_v2: v2_things, v2_sintel, v2_mixed$"):
        neuflow.neuflow_v2(weights="things")
    with pytest.raises(InputError, match=r"^weights 'v2_things' are for neuflow_v2, not neuflow_v1"):
        neuflow.neuflow_v1(weights=NeuFlowWeights.V2_THINGS)
    with pytest.raises(neuflow.MissingFileError, match=r"weights 'v2_things' are not downloaded yet: run "
                                                       r"`neuflow weights fetch v2_things`"):
        neuflow.neuflow_v2(weights="v2_things")


def test_a_bare_state_dict_is_built_by_its_keys(tmp_path):
    """No model_config: a v2 state dict is recognised by its modules; the official dimensions are assumed,
    so the tiny variant's bare weights are reported against NeuFlow v2 (and a project file loads)."""
    tiny = neuflow_v2_test()
    torch.save(tiny.state_dict(), tmp_path / "bare.pt")
    with pytest.raises(CheckpointError, match=r"bare.pt does not match the NeuFlow v2 architecture: .*shape "
                                              r"mismatches"):
        load_model(tmp_path / "bare.pt")
    save_weights(tmp_path / "tiny.pt", tiny)
    assert isinstance(load_model(tmp_path / "tiny.pt"), NeuFlowV2)


# ----------------------------------------------------------------------------- fetch by name (loopback)
def _official_v2_bytes() -> bytes:
    torch.manual_seed(0)
    buffer = io.BytesIO()
    torch.save({"model": NeuFlowV2().state_dict()}, buffer)
    return buffer.getvalue()


class _Handler(http.server.BaseHTTPRequestHandler):
    routes: dict[str, bytes] = {}

    def do_GET(self):  # noqa: N802 (http.server's name)
        body = self.routes.get(self.path)
        self.send_response(200 if body is not None else 404)
        self.send_header("Content-Length", str(len(body or b"")))
        self.end_headers()
        self.wfile.write(body or b"")

    def log_message(self, *args):
        pass


HUB_PATH = "/Study-is-happy/neuflow-v2/resolve/main/model.safetensors"  # where huggingface.co serves the mixin's file


@pytest.fixture(scope="module")
def served():
    data = _official_v2_bytes()
    _Handler.routes = {"/good/neuflow_v2_things.pth": data}
    safetensors = pytest.importorskip("safetensors.torch")
    state = torch.load(io.BytesIO(data), weights_only=True)["model"]
    _Handler.routes["/hub" + HUB_PATH] = safetensors.save(state)
    _Handler.routes["/bad-hub" + HUB_PATH] = safetensors.save(state)[:-1000]  # truncated data, complete header
    with loopback_server(_Handler) as url:
        yield url, data


@pytest.fixture
def home(tmp_path, monkeypatch, served):
    monkeypatch.setenv("NEUFLOW_HOME", str(tmp_path / "home"))
    monkeypatch.setenv("NEUFLOW_WEIGHTS_URL", f"{served[0]}/good/")
    return tmp_path / "home" / "weights"


def _leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir()) if folder.is_dir() else []


def test_fetch_refuses_a_file_that_is_not_the_official_blob(home):
    with pytest.raises(DownloadError, match=r"neuflow_v2_things.pth is not the expected file \(its git blob SHA-1 is "
                                            r"[0-9a-f]{40}, but the registry records a1cff3c4"):
        registry.fetch_weights("v2_things", progress=False)
    assert _leftovers(home) == []


def test_fetch_by_name_then_every_front_door(home, served, monkeypatch, tmp_path, capsys):
    url, data = served
    tmp = tmp_path / "served.pth"
    tmp.write_bytes(data)
    entry = dataclasses.replace(registry.WEIGHTS["v2_things"], git_blob_sha1=git_blob_sha1(tmp))
    monkeypatch.setitem(registry.WEIGHTS, "v2_things", entry)  # the served file stands for the official one
    path = registry.fetch_weights("v2_things", progress=False)
    assert path == home / "neuflow_v2_things.pth" and path.read_bytes() == data
    model = load_model("v2_things")
    assert isinstance(model, NeuFlowV2) and model.weights_info is entry and (model.iters_s16, model.iters_s8) == (1, 8)
    assert neuflow.neuflow_v2(weights="v2_things").weights_info is entry
    img = np.random.default_rng(0).integers(0, 255, (40, 56, 3), dtype=np.uint8)
    flow = neuflow.estimate_flow(img, np.roll(img, 2, axis=1), weights="v2_things", device="cpu", precision="fp32")
    assert flow.shape == (40, 56, 2) and np.isfinite(flow).all()
    stream = neuflow.FlowStream(weights="v2_things", device="cpu", precision="fp32")
    assert stream.push(img) is None and stream.push(img).shape == (40, 56, 2)
    write_image(tmp_path / "a.png", img)
    write_image(tmp_path / "b.png", np.roll(img, 2, axis=1))
    assert main(["infer", str(tmp_path / "a.png"), str(tmp_path / "b.png"), "-o", str(tmp_path / "out"),
                 "--weights", "v2_things", "--device", "cpu", "--precision", "fp32", "--refine", "none",
                 "--no-progress"]) == 0
    np.testing.assert_allclose(read_flow(tmp_path / "out" / "a.flo")[0], flow, atol=1e-4)
    assert main(["weights", "path", "v2_things"]) == 0 and capsys.readouterr().out.strip().endswith(
        "neuflow_v2_things.pth")


def test_v2_mixed_from_the_hugging_face_hub(home, served, monkeypatch, capsys):
    # the official README's infer_hf.py loads neuflow_mixed.pth's weights from the Hub repository
    # Study-is-happy/neuflow-v2 (a PyTorchModelHubMixin model: model.safetensors); HF_ENDPOINT points at a mirror
    url, data = served
    monkeypatch.delenv("HF_ENDPOINT", raising=False)
    assert registry.weights_info("v2_mixed").hub_url == "https://huggingface.co" + HUB_PATH
    assert [i.name for i in registry.WEIGHTS.values() if i.hub_repo] == ["v2_mixed"]
    monkeypatch.setenv("HF_ENDPOINT", f"{url}/bad-hub")
    with pytest.raises(DownloadError, match=r"^.*/model.safetensors is not the expected file \(the downloaded file is "
                                            r"not a readable safetensors file: .*\); nothing was saved"):
        registry.fetch_weights("v2_mixed", progress=False, source="hub")
    assert _leftovers(home) == []
    monkeypatch.setenv("HF_ENDPOINT", f"{url}/hub")
    assert main(["weights", "fetch", "v2_mixed", "--source", "hub", "--no-progress"]) == 0
    path = home / "neuflow_v2_mixed.safetensors"
    assert f"v2_mixed: {path} (downloaded from {url}/hub{HUB_PATH})" in capsys.readouterr().out
    assert registry.weights_path("v2_mixed") == path and registry.is_available("v2_mixed")
    record = home.parent / "digests" / "neuflow_v2_mixed.safetensors.sha256"  # recorded on first use
    assert main(["weights", "list"]) == 0
    listing = capsys.readouterr().out
    assert f"  hub       {url}/hub{HUB_PATH} (--source hub)" in listing
    assert f"  recorded  neuflow_v2_mixed.safetensors: {record.read_text().strip()} (at its first fetch: {record})" \
        in listing and listing.count("  recorded  ") == 1
    model = load_model("v2_mixed")
    official = torch.load(io.BytesIO(data), weights_only=True)["model"]
    assert isinstance(model, NeuFlowV2) and model.weights_info is registry.WEIGHTS["v2_mixed"]
    assert all(torch.equal(model.state_dict()[k], v) for k, v in official.items())
    assert main(["weights", "fetch", "v2_mixed", "--source", "hub", "--no-progress"]) == 0
    assert "already cached and checked; `neuflow weights fetch v2_mixed --source hub --force`" in capsys.readouterr().out
    assert main(["weights", "fetch", "v2_mixed", "v2_things", "--source", "hub", "--no-progress"]) == 2
    assert "--source hub: v2_things have no Hugging Face Hub source (entries with one: v2_mixed)" in \
        capsys.readouterr().err
    with pytest.raises(InputError, match="weights 'v2_sintel' have no Hugging Face Hub source"):
        registry.fetch_weights("v2_sintel", source="hub")
    with pytest.raises(InputError, match="source must be 'github' or 'hub', got 'gitlab'"):
        registry.fetch_weights("v2_mixed", source="gitlab")


def test_a_safetensors_file_is_read_by_the_loader(served, tmp_path, monkeypatch):
    safetensors = pytest.importorskip("safetensors.torch")
    official = torch.load(io.BytesIO(served[1]), weights_only=True)["model"]
    path = tmp_path / "v2.safetensors"
    safetensors.save_file({f"module.{k}": v.contiguous() for k, v in official.items()}, str(path))  # DDP's prefix
    model = load_model(path)  # the family from the keys, as for a bare .pth state dict
    assert isinstance(model, NeuFlowV2) and model.weights_info is None
    assert all(torch.equal(model.state_dict()[k], v) for k, v in official.items())
    bad = tmp_path / "nan.safetensors"
    state = {k: v.clone() for k, v in official.items()}
    next(v for v in state.values() if v.is_floating_point()).fill_(float("nan"))
    safetensors.save_file(state, str(bad))
    with pytest.raises(CheckpointError, match="NaN or infinite"):
        load_model(bad)
    import builtins
    real_import = builtins.__import__
    monkeypatch.setattr(builtins, "__import__", lambda name, *a, **k: (_ for _ in ()).throw(ImportError(name))
                        if name.startswith("safetensors") else real_import(name, *a, **k))
    with pytest.raises(CheckpointError, match=r"is a safetensors file: reading it needs the safetensors package "
                                              r"\(pip install safetensors, or pip install 'neuflow\[hub\]'\)"):
        load_model(path)


# ----------------------------------------------------------------------------- API and CLI on the tiny variant
@pytest.fixture(scope="module")
def tiny():
    torch.manual_seed(0)
    return neuflow_v2_test().eval()


@pytest.fixture(scope="module")
def frames():
    rng = np.random.default_rng(1)
    base = rng.integers(0, 255, (60, 90, 3), dtype=np.uint8)
    return [np.ascontiguousarray(base[i:i + 40, 2 * i:2 * i + 56]) for i in range(4)]


def test_estimate_flow_with_a_v2_model(tiny, frames):
    x = [torch.from_numpy(f).permute(2, 0, 1)[None].float() for f in frames[:2]]
    with torch.inference_mode():
        want = tiny(*x)[-1][0].permute(1, 2, 0).numpy()
        s8 = tiny(*x, output="s8")[0]
    got = neuflow.estimate_flow(frames[0], frames[1], model=tiny, precision="fp32", refine="none")
    np.testing.assert_allclose(got, want, atol=1e-4)
    half = neuflow.estimate_flow(frames[0], frames[1], model=tiny, precision="fp32", refine="none", output="s8")
    up = tiny.upsample_bilinear(s8, tiny.padding_for(40, 56))[0].permute(1, 2, 0).numpy()
    np.testing.assert_allclose(half, up, atol=1e-4)


def test_flow_stream_with_v2_encodes_each_frame_once_and_equals_pairs(tiny, frames):
    pairs = [neuflow.estimate_flow(frames[i], frames[i + 1], model=tiny, precision="fp32", refine="none")
             for i in range(len(frames) - 1)]
    seen = []
    hook = tiny.backbone.register_forward_hook(lambda module, args, out: seen.append(args[0].shape[0]))
    try:
        stream = neuflow.FlowStream(tiny, precision="fp32", refine="none")
        flows = [stream.push(f) for f in frames]
    finally:
        hook.remove()
    assert flows[0] is None and sum(seen) == len(frames)  # each frame's backbone once
    for got, want in zip(flows[1:], pairs):
        np.testing.assert_allclose(got, want, atol=1e-4)


def test_cli_infer_and_eval_with_a_v2_file(tiny, frames, tmp_path, capsys):
    weights = tmp_path / "tiny_v2.pt"
    save_weights(weights, tiny)
    write_image(tmp_path / "a.png", frames[0])
    write_image(tmp_path / "b.png", frames[1])
    assert main(["infer", str(tmp_path / "a.png"), str(tmp_path / "b.png"), "-o", str(tmp_path / "out"),
                 "--weights", str(weights), "--refine", "none", "--no-progress"]) == 0
    want = neuflow.estimate_flow(frames[0], frames[1], model=tiny, precision="fp32", refine="none")
    np.testing.assert_allclose(read_flow(tmp_path / "out" / "a.flo")[0], want, atol=1e-4)
    pytest.importorskip("neuflow.data.synthetic")
    capsys.readouterr()
    assert main(["eval", "--dataset", "synthetic", "--count", "2", "--size", "48x64", "--weights", str(weights),
                 "--no-progress"]) == 0
    assert "| all |" in capsys.readouterr().out


# OpenVINO (fp32, bf16, int8), the ONNX export and the fused PyTorch path with v2: tests/test_deploy_v2.py
