"""Named weights (neuflow.pretrained): registry, cache, fetch against a loopback HTTP server, hub, ptlflow layout."""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import http.server
import io
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

import neuflow
from helpers import loopback_server
from neuflow import pretrained
from neuflow._download import download_verified
from neuflow.checkpoint import load_model, read_checkpoint
from neuflow.cli import main
from neuflow.errors import DownloadError, InputError, MissingFileError

REPO = Path(__file__).resolve().parents[1]


def _official_bytes(seed: int = 0) -> tuple[bytes, dict[str, torch.Tensor]]:
    """A file in the official layout ``{'model': state_dict}`` of a (random) NeuFlow v1."""
    torch.manual_seed(seed)
    state = neuflow.neuflow_v1().state_dict()
    buffer = io.BytesIO()
    torch.save({"model": state}, buffer)
    return buffer.getvalue(), state


@pytest.fixture(scope="module")
def official():
    return _official_bytes()


class _Handler(http.server.BaseHTTPRequestHandler):
    routes: dict[str, tuple[int, bytes, int | None]] = {}
    hits: list[str] = []

    def do_GET(self):  # noqa: N802 (http.server's name)
        self.hits.append(self.path)
        status, body, declared = self.routes.get(self.path, (404, b"not found", None))
        self.send_response(status)
        self.send_header("Content-Length", str(len(body) if declared is None else declared))
        self.end_headers()
        self.wfile.write(body)  # fewer bytes than declared: a connection closed early

    def log_message(self, *args):
        pass


@pytest.fixture(scope="module")
def server(official):
    data, _ = official
    not_state = io.BytesIO()
    torch.save({"optimizer": [1, 2, 3]}, not_state)
    wrong_keys = io.BytesIO()
    torch.save({"model": neuflow.neuflow_test().state_dict()}, wrong_keys)  # other shapes
    _Handler.routes = {
        "/good/neuflow_things.pth": (200, data, None),
        "/good/neuflow_sintel.pth": (200, data, None),
        "/truncated/neuflow_things.pth": (200, data[: len(data) // 3], len(data)),
        "/garbage/neuflow_things.pth": (200, b"<html>rate limited</html>", None),
        "/notstate/neuflow_things.pth": (200, not_state.getvalue(), None),
        "/wrongkeys/neuflow_things.pth": (200, wrong_keys.getvalue(), None),
    }
    with loopback_server(_Handler) as url:
        yield url


@pytest.fixture
def home(tmp_path, monkeypatch):
    monkeypatch.setenv("NEUFLOW_HOME", str(tmp_path / "home"))
    monkeypatch.delenv("NEUFLOW_WEIGHTS_URL", raising=False)
    return tmp_path / "home" / "weights"


def _mirror(monkeypatch, server, route):
    monkeypatch.setenv("NEUFLOW_WEIGHTS_URL", f"{server}/{route}/")  # a trailing slash is fine


def _leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir()) if folder.is_dir() else []


# ----------------------------------------------------------------------------- registry and cache
def test_registry_entries():
    assert pretrained.list_weights() == ["things", "sintel", "synthetic"]
    things = pretrained.weights_info("THINGS")
    assert things.url == "https://github.com/neufieldrobotics/NeuFlow/raw/main/neuflow_things.pth"
    assert pretrained.weights_info("sintel").url.endswith("/neuflow_sintel.pth")
    assert things.metrics["sintel/train_clean/epe"] == 1.66 and things.metrics["sintel/train_final/epe"] == 3.126
    assert things.sha256 is None and "Apache-2.0" in things.license and things.training_data
    synthetic = pretrained.weights_info("synthetic")
    assert synthetic.bundled and synthetic.url is None and pretrained.is_available("synthetic")
    with pytest.raises(InputError, match=r"unknown weights name 'raft'; known names: things, sintel, synthetic"):
        pretrained.weights_info("raft")


def test_cache_folder_follows_environment(tmp_path, monkeypatch):
    monkeypatch.delenv("NEUFLOW_HOME", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert pretrained.weights_dir() == tmp_path / "xdg" / "neuflow" / "weights"
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "user"))
    assert pretrained.weights_dir() == tmp_path / "user" / ".cache" / "neuflow" / "weights"
    monkeypatch.setenv("NEUFLOW_HOME", str(tmp_path / "nf"))
    assert pretrained.weights_path("things") == tmp_path / "nf" / "weights" / "neuflow_things.pth"


def test_mirror_url_replaces_every_base(monkeypatch):
    monkeypatch.setenv("NEUFLOW_WEIGHTS_URL", "https://mirror.example/nf/")
    assert pretrained.weights_info("things").url == "https://mirror.example/nf/neuflow_things.pth"
    assert pretrained.weights_info("sintel").url == "https://mirror.example/nf/neuflow_sintel.pth"


def test_name_not_fetched_names_the_command_and_downloads_nothing(home, server, monkeypatch):
    _mirror(monkeypatch, server, "good")
    _Handler.hits.clear()
    msg = (r"weights 'things' are not downloaded yet: run `neuflow weights fetch things` \(saves neuflow_things.pth "
           r"from http://.*/good/neuflow_things.pth into .*\), or load it with neuflow.load_model\('things', "
           r"download=True\)")
    with pytest.raises(MissingFileError, match=msg):
        load_model("things")
    img = np.zeros((64, 64, 3), np.uint8)
    with pytest.raises(MissingFileError, match=msg):
        neuflow.estimate_flow(img, img, weights="things")
    with pytest.raises(MissingFileError, match=msg):
        neuflow.FlowStream(weights="things")
    assert _Handler.hits == [] and _leftovers(home) == []


def test_bare_unknown_name_says_what_names_exist(tmp_path):
    with pytest.raises(MissingFileError, match=r"checkpoint not found: thingz \(neither a file nor a weights name: "
                                                r"things, sintel, synthetic"):
        load_model("thingz")


def test_synthetic_by_name_equals_default(home):
    a, b = load_model("synthetic"), load_model(None)
    for (k, v), w in zip(a.state_dict().items(), b.state_dict().values()):
        assert torch.equal(v, w), k
    assert pretrained.fetch_weights("synthetic") == pretrained.weights_path("synthetic")
    assert _leftovers(home) == []


def test_every_loader_takes_names(home):
    """read_checkpoint is what --init, resume and load_model share: it resolves names itself."""
    ckpt = read_checkpoint("synthetic")
    assert ckpt["format"] == "neuflow" and "model" in ckpt
    with pytest.raises(MissingFileError, match="neuflow weights fetch things"):
        read_checkpoint("things")


def test_existing_file_wins_over_a_name(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    Path("things").write_bytes(b"x")
    assert pretrained.resolve_weights("things") == Path("things")


# ----------------------------------------------------------------------------- fetch
def test_fetch_good_file_then_load_by_name(home, server, monkeypatch, official):
    _mirror(monkeypatch, server, "good")
    path = pretrained.fetch_weights("things", progress=False)
    assert path == home / "neuflow_things.pth" and _leftovers(home) == ["neuflow_things.pth"]
    assert path.read_bytes() == official[0]
    model = load_model("things")
    for k, v in official[1].items():
        assert torch.equal(model.state_dict()[k], v), k
    _Handler.hits.clear()
    assert pretrained.fetch_weights("things", progress=False) == path and _Handler.hits == []  # cached: no request
    img = np.random.default_rng(0).integers(0, 255, (32, 48, 3), dtype=np.uint8)
    assert neuflow.estimate_flow(img, img, weights="things", device="cpu", precision="fp32").shape == (32, 48, 2)
    assert neuflow.FlowStream(weights="things", device="cpu").push(img) is None


def test_load_model_download_true_fetches(home, server, monkeypatch):
    _mirror(monkeypatch, server, "good")
    model = load_model("sintel", download=True)
    assert isinstance(model, neuflow.NeuFlow) and _leftovers(home) == ["neuflow_sintel.pth"]


@pytest.mark.parametrize("route, message", [
    ("truncated", r"download of http://.*/neuflow_things.pth is truncated: got \d+ of \d+ bytes; nothing was saved"),
    ("garbage", r"neuflow_things.pth is not the expected file \(the downloaded file is not a readable PyTorch"),
    ("notstate", r"is not the expected file \(the downloaded file has no state dict"),
    ("wrongkeys", r"is not the expected file \(the downloaded file does not match the NeuFlow v1 architecture"),
    ("missing", r"cannot download http://127\.0\.0\.1:\d+/missing/neuflow_things.pth: HTTP 404 .*set "
                r"NEUFLOW_WEIGHTS_URL to a mirror"),
], ids=["truncated", "not-a-checkpoint", "not-a-state-dict", "wrong-keys", "http-404"])
def test_fetch_failures_leave_nothing(home, server, monkeypatch, route, message):
    _mirror(monkeypatch, server, route)
    with pytest.raises(DownloadError, match=message):
        pretrained.fetch_weights("things", progress=False)
    assert _leftovers(home) == []
    with pytest.raises(MissingFileError, match="not downloaded yet"):
        load_model("things")


def test_fetch_checks_a_known_sha256(home, server, monkeypatch, official):
    _mirror(monkeypatch, server, "good")
    entry = pretrained.WEIGHTS["things"]
    monkeypatch.setitem(pretrained.WEIGHTS, "things", dataclasses.replace(entry, sha256="0" * 64))
    with pytest.raises(DownloadError, match=r"has SHA-256 [0-9a-f]{64}, expected 0{64}: not the registered file"):
        pretrained.fetch_weights("things", progress=False)
    assert _leftovers(home) == []
    good = hashlib.sha256(official[0]).hexdigest()
    monkeypatch.setitem(pretrained.WEIGHTS, "things", dataclasses.replace(entry, sha256=good.upper()))
    assert pretrained.fetch_weights("things", progress=False).is_file()


def test_interrupted_download_leaves_nothing(tmp_path, server):
    def interrupt(path):
        assert path.is_file()  # the complete temporary file, about to be verified
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        download_verified(f"{server}/good/neuflow_things.pth", tmp_path / "w" / "f.pth", verify=interrupt,
                          progress=False)
    assert _leftovers(tmp_path / "w") == []


def test_unreachable_server(tmp_path, monkeypatch, home):
    monkeypatch.setenv("NEUFLOW_WEIGHTS_URL", "http://127.0.0.1:9")  # discard port: connection refused
    with pytest.raises(DownloadError, match=r"cannot reach http://127\.0\.0\.1:9/neuflow_things.pth"):
        pretrained.fetch_weights("things", progress=False, timeout=5)
    assert _leftovers(home) == []


# ----------------------------------------------------------------------------- CLI
def test_cli_weights_list_fetch_path(home, server, monkeypatch, capsys):
    assert main(["weights", "list"]) == 0
    out = capsys.readouterr().out
    assert "things:" in out and "sintel:" in out and "synthetic:" in out and "3.846" in out
    assert "not downloaded" in out and "bundled" in out
    assert main(["weights", "path", "things"]) == 2
    assert "run `neuflow weights fetch things`" in capsys.readouterr().err
    _mirror(monkeypatch, server, "good")
    assert main(["weights", "fetch", "things", "--no-progress"]) == 0
    assert f"things: {home / 'neuflow_things.pth'} (downloaded from {server}/good/neuflow_things.pth)" \
        in capsys.readouterr().out
    assert main(["weights", "path", "things"]) == 0
    assert capsys.readouterr().out.strip() == str(home / "neuflow_things.pth")
    assert main(["weights", "list"]) == 0
    digest = hashlib.sha256((home / "neuflow_things.pth").read_bytes()).hexdigest()
    assert f"file on disk: {digest}" in capsys.readouterr().out
    assert main(["weights", "fetch", "nope"]) == 2
    assert "unknown weights name 'nope'" in capsys.readouterr().err


def test_cli_fetch_failure_is_one_line(home, server, monkeypatch, capsys):
    _mirror(monkeypatch, server, "truncated")
    assert main(["weights", "fetch", "things", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("neuflow weights: error: download of") and len(err.strip().splitlines()) == 1
    assert _leftovers(home) == []


def test_cli_weights_name_on_other_commands(home, server, monkeypatch, tmp_path, capsys):
    _mirror(monkeypatch, server, "good")
    assert main(["weights", "fetch", "things", "--no-progress"]) == 0
    out = tmp_path / "demo.png"
    assert main(["demo", "-o", str(out), "--weights", "things", "--device", "cpu"]) == 0
    assert out.is_file()


def test_python_dash_m_neuflow():
    result = subprocess.run([sys.executable, "-m", "neuflow", "weights", "path", "synthetic"], capture_output=True,
                            text=True, timeout=120, env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip().endswith("neuflow_synthetic_v1.pt")


# ----------------------------------------------------------------------------- hub and other layouts
def test_torch_hub_local(home):
    model = torch.hub.load(str(REPO), "neuflow", source="local", weights="synthetic", trust_repo=True)
    assert isinstance(model, neuflow.NeuFlow) and not model.training
    with pytest.raises(MissingFileError, match="neuflow weights fetch sintel"):
        torch.hub.load(str(REPO), "neuflow", source="local", weights="sintel", trust_repo=True)


def test_ptlflow_lightning_checkpoint_loads(tmp_path, official):
    """ptlflow's NeuFlow uses the official module names (backbone, cross_attn_s16, ...); its Lightning
    .ckpt keeps them under 'state_dict' with hyper-parameters beside, here also behind a 'model.' prefix."""
    _, state = official
    for prefix in ("", "model.", "module.model."):
        ckpt = {"state_dict": {prefix + k: v for k, v in state.items()}, "pytorch-lightning_version": "1.9.5",
                "hyper_parameters": {"args": argparse.Namespace(lr=1e-4, feature_dim=90)}, "epoch": 3,
                "global_step": 1000}
        torch.save(ckpt, tmp_path / "neuflow-things.ckpt")
        model = load_model(tmp_path / "neuflow-things.ckpt")
        assert all(torch.equal(model.state_dict()[k], v) for k, v in state.items()), prefix
        assert read_checkpoint(tmp_path / "neuflow-things.ckpt")["epoch"] == 3


def test_official_keys_rule():
    assert list(pretrained.official_keys({"_orig_mod.backbone.block2.conv1.weight": 0})) == ["backbone.block2.conv1.weight"]
    mixed = {"model.backbone.x": 0, "loss_fn.y": 1}  # not one shared prefix: left for the strict load to report
    assert pretrained.official_keys(mixed) == mixed
    foreign = {"fc.weight": 0, "fc.bias": 1}  # no official names behind the prefix: the keys stay as they are
    assert pretrained.official_keys(foreign) == foreign
