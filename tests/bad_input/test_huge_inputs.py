"""Huge inputs: refused before anything is allocated (tried in a capped child process)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from .harness import case
from .huge_child import API_HUGE, HUGE

pytestmark = pytest.mark.slow  # every case reads the results of one child process (the huge fixture)


@pytest.fixture(scope="module")
def huge(tmp_path_factory) -> dict[str, str]:
    """The results of :mod:`.huge_child`, run once."""
    out = tmp_path_factory.mktemp("huge") / "results.json"
    env = dict(os.environ, OMP_NUM_THREADS="1")
    proc = subprocess.run([sys.executable, str(Path(__file__).with_name("huge_child.py")), str(out)], check=False,
                          env=env, capture_output=True, text=True, timeout=300)
    assert out.exists(), f"child died (rc {proc.returncode}):\n{proc.stderr[-3000:]}"
    return json.loads(out.read_text())


@case("api-huge", "estimate_flow", f"huge images ({API_HUGE}x{API_HUGE}, zero-stride tensors: no memory behind them)",
      "InputError", "GiB of memory on cpu, but only",
      note="refused before allocating, with the memory it would need and a hint to pass max_side/scale")
def test_api_huge(c, ctx, tmp_path, capsys, huge):
    assert huge["estimate_flow"].startswith("InputError: ") and c.expect in huge["estimate_flow"], huge["estimate_flow"]


@case("stream-huge", "FlowStream.push_many", f"huge frames ({API_HUGE}x{API_HUGE})", "InputError",
      "shrink them with max_side=... or scale=...")
def test_stream_huge(c, ctx, tmp_path, capsys, huge):
    assert huge["flowstream"].startswith("InputError: ") and c.expect in huge["flowstream"], huge["flowstream"]


@case("read-image-huge-header", "read_image", f"a 100-byte PNG whose header claims {HUGE}x{HUGE}",
      "FileFormatError", f"image header claims {HUGE}x{HUGE} (W x H) = 400000000 pixels, more than the limit of",
      note="refused from the header, before OpenCV allocates anything")
def test_read_image_huge_header(c, ctx, tmp_path, capsys, huge):
    assert huge["read_image"].startswith("FileFormatError: ") and c.expect in huge["read_image"], huge["read_image"]


@case("infer-huge-header", "neuflow infer", f"two PNGs whose headers claim {HUGE}x{HUGE}", "exit 2",
      f"image header claims {HUGE}x{HUGE} (W x H)")
def test_infer_huge_header(c, ctx, tmp_path, capsys, huge):
    assert huge.get("infer_rc") == "2", huge
    assert huge["infer_stderr"].startswith("neuflow infer: error: ") and c.expect in huge["infer_stderr"], huge
    assert huge["infer_outputs"] == "", huge
