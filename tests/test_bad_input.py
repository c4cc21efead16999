"""Every bad input of issue 8, tried on the Python API and on each CLI command.

The cases live in one list, :data:`CASES`; ``docs/bad-input.md`` is generated from it
(``python tests/test_bad_input.py > docs/bad-input.md``) and :func:`test_doc_matches_cases` fails
when the two differ. Each case asserts the one-line message (its ``expect`` text must appear in
it), the exception type or the CLI's exit code, and that no output or temporary file was left
(files written completely before the error are named in the case).

CLI commands run in-process through :func:`neuflow.cli.main`. Huge images are tried in a child
process whose address space is capped (RLIMIT_AS), so a tool that tries to allocate them fails there
instead of swapping the machine. A full disk is simulated by an ``os.fsync`` that fails with ENOSPC
(the atomic writers fsync before renaming) and by a real file-size limit (RLIMIT_FSIZE, EFBIG),
which reaches every writer, OpenCV's video writer included.
"""

from __future__ import annotations

import errno
import io
import json
import os
import pickle
import resource
import signal
import struct
import subprocess
import sys
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

import neuflow
from neuflow import errors
from neuflow.api import FlowStream, estimate_flow
from neuflow.checkpoint import load_model, save_weights
from neuflow.cli import main
from neuflow.io import read_flow, read_image, write_flow, write_image

H, W = 48, 64
DOC = Path(__file__).resolve().parents[1] / "docs" / "bad-input.md"


# ----------------------------------------------------------------------------- the case table
@dataclass(frozen=True)
class Case:
    id: str
    entry: str        # "estimate_flow", "neuflow infer", ...
    bad: str          # the bad input, in words
    outcome: str      # "InputError", "exit 2", "converted", ...
    expect: str       # text the message must contain ("" when nothing is refused)
    run: Callable
    xfail: str = ""   # why the code does not do this yet (a bug in a file the test does not own)
    note: str = ""    # what else the user sees (kept files, warnings...)


CASES: list[Case] = []


def case(id, entry, bad, outcome, expect="", *, xfail="", note=""):
    def register(fn):
        CASES.append(Case(id, entry, bad, outcome, expect, fn, xfail, note))
        return fn
    return register


# ----------------------------------------------------------------------------- shared inputs
@pytest.fixture(scope="module")
def ctx(tmp_path_factory):
    torch.manual_seed(0)
    root = tmp_path_factory.mktemp("shared")
    model = neuflow.neuflow_test().eval()
    weights = root / "tiny.pt"
    save_weights(weights, model)
    rng = np.random.default_rng(0)
    base = cv2.GaussianBlur(rng.integers(0, 255, (H + 20, W + 20, 3), dtype=np.uint8), (5, 5), 0)
    frames = [np.ascontiguousarray(base[i:i + H, 2 * i:2 * i + W]) for i in range(5)]
    garbage = root / "garbage.pt"
    garbage.write_bytes(b"this is not a checkpoint\n" * 40)
    foreign = root / "foreign.pt"
    torch.save({"fc.weight": torch.zeros(3, 4), "fc.bias": torch.zeros(3)}, foreign)
    return {"root": root, "model": model, "weights": str(weights), "frames": frames, "garbage": str(garbage),
            "foreign": str(foreign)}


def snapshot(folder: Path) -> set[str]:
    return {str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_file()} if folder.exists() else set()


def assert_nothing_new(folder: Path, before: set[str], *, allowed: set[str] = frozenset()) -> None:
    new = snapshot(folder) - before
    assert new <= set(allowed), f"files left behind: {sorted(new - set(allowed))}"
    temps = [p for p in snapshot(folder) if ".tmp" in Path(p).name or "write-test" in Path(p).name]
    assert not temps, f"temporary files left behind: {temps}"


def cli(capsys, *argv) -> tuple[int, str, str]:
    try:
        rc = main([str(a) for a in argv])
    except SystemExit as exc:  # argparse
        rc = exc.code
    out = capsys.readouterr()
    return rc, out.out, out.err


def expect_cli(c: Case, capsys, tmp_path: Path, *argv, rc: int = 2, allowed: set[str] = frozenset()) -> str:
    """Run the CLI; check exit code, the one error line and that nothing was left in ``tmp_path``."""
    before = snapshot(tmp_path)
    code, _, err = cli(capsys, *argv)
    lines = [line for line in err.splitlines() if line.strip() and ": warning: " not in line]
    command = c.entry.split()[1]
    assert code == rc, f"exit code {code}, stderr:\n{err}"
    assert len(lines) == 1, f"expected one error line, got:\n{err}"
    assert lines[0].startswith(f"neuflow {command}: error: "), lines[0]
    assert c.expect in lines[0], f"{c.expect!r} not in {lines[0]!r}"
    assert_nothing_new(tmp_path, before, allowed=allowed)
    return lines[0]


def expect_raise(c: Case, exc_type, fn, *args, **kwargs):
    with pytest.raises(exc_type) as info:
        fn(*args, **kwargs)
    message = str(info.value)
    assert "\n" not in message.strip(), f"not one line: {message!r}"
    assert c.expect in message, f"{c.expect!r} not in {message!r}"
    return message


def pair(tmp_path: Path, img0, img1, names=("a.png", "b.png")) -> list[Path]:
    paths = [tmp_path / names[0], tmp_path / names[1]]
    for p, img in zip(paths, (img0, img1)):
        if isinstance(img, bytes):
            p.write_bytes(img)
        else:
            cv2.imwrite(str(p), img)  # raw OpenCV write: keeps gray / BGRA / 16-bit as they are
    return paths


def infer_args(ctx, *inputs, out, extra=()):
    return ["infer", *inputs, "-o", out, "--weights", ctx["weights"], "--no-progress", *extra]


def png_header(width: int, height: int) -> bytes:
    """A small, well-formed PNG whose header claims ``width x height`` (the pixel data is missing)."""
    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\0" * 64)) + chunk(b"IEND", b"")


@pytest.fixture
def enospc(monkeypatch):
    """Every fsync fails with ENOSPC (the atomic writers fsync before they rename)."""
    def full(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    monkeypatch.setattr(os, "fsync", full)


class file_size_limit:
    """A real limit on file sizes (RLIMIT_FSIZE) for this process: writes past it fail with EFBIG."""

    def __init__(self, limit: int) -> None:
        self.limit = limit

    def __enter__(self):
        self.old = resource.getrlimit(resource.RLIMIT_FSIZE)
        self.handler = signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (self.limit, self.old[1]))

    def __exit__(self, *exc):
        resource.setrlimit(resource.RLIMIT_FSIZE, self.old)
        signal.signal(signal.SIGXFSZ, self.handler)


# ============================================================================= Python API
def api(c, ctx, img0, img1, exc=errors.InputError, **kw):
    return expect_raise(c, exc, estimate_flow, img0, img1, model=ctx["model"], device="cpu", **kw)


@case("api-size-mismatch", "estimate_flow", "images of different sizes (48x64 and 40x64)", "InputError",
      "all images must have the same size (H, W); got img0: (48, 64), img1: (40, 64)")
def _(c, ctx, tmp_path, capsys):
    api(c, ctx, ctx["frames"][0], ctx["frames"][1][:40])


@case("api-gray", "estimate_flow", "grayscale array [H, W]", "InputError",
      "img0 must be a NumPy array of shape [H, W, 3] (RGB), got shape [48, 64]",
      note="refused; `neuflow.io.read_image` converts grayscale files to RGB")
def _(c, ctx, tmp_path, capsys):
    api(c, ctx, ctx["frames"][0][:, :, 0], ctx["frames"][1])


@case("api-rgba", "estimate_flow", "RGBA array [H, W, 4]", "InputError",
      "img1 must be a NumPy array of shape [H, W, 3] (RGB), got shape [48, 64, 4]",
      note="refused; `read_image` drops alpha from RGBA files")
def _(c, ctx, tmp_path, capsys):
    api(c, ctx, ctx["frames"][0], np.dstack([ctx["frames"][1], ctx["frames"][1][:, :, :1]]))


@case("api-uint16", "estimate_flow", "16-bit array (uint16)", "InputError",
      "img0 must be uint8 (or float with values 0..255), got dtype uint16",
      note="refused; `read_image` scales 16-bit files to 8 bits")
def _(c, ctx, tmp_path, capsys):
    api(c, ctx, ctx["frames"][0].astype(np.uint16) * 257, ctx["frames"][1])


@case("api-too-small", "estimate_flow", "images smaller than the minimum (16x24)", "InputError",
      "images must be at least 32x32 pixels (H x W) at the size the network runs at; 16x24 resized gives 16x24")
def _(c, ctx, tmp_path, capsys):
    api(c, ctx, ctx["frames"][0][:16, :24], ctx["frames"][1][:16, :24])


@case("api-too-small-after-scale", "estimate_flow", "scale that shrinks 48x64 below the minimum (scale=0.5)",
      "InputError", "48x64 resized gives 24x32")
def _(c, ctx, tmp_path, capsys):
    api(c, ctx, ctx["frames"][0], ctx["frames"][1], scale=0.5)


@case("api-empty", "estimate_flow", "empty array (0x0x3)", "InputError", "img0 is empty (shape [0, 0, 3])")
def _(c, ctx, tmp_path, capsys):
    api(c, ctx, np.zeros((0, 0, 3), np.uint8), np.zeros((0, 0, 3), np.uint8))


@case("api-nan", "estimate_flow", "float image with a NaN pixel", "InputError", "img0 contains NaN or infinite values")
def _(c, ctx, tmp_path, capsys):
    img = ctx["frames"][0].astype(np.float32)
    img[3, 5, 1] = np.nan
    api(c, ctx, img, ctx["frames"][1].astype(np.float32))


@case("api-inf", "estimate_flow", "float image with an inf pixel", "InputError", "img1 contains NaN or infinite values")
def _(c, ctx, tmp_path, capsys):
    img = ctx["frames"][1].astype(np.float32)
    img[0, 0, 0] = np.inf
    api(c, ctx, ctx["frames"][0].astype(np.float32), img)


@case("api-not-array", "estimate_flow", "a file name instead of an array", "InputError",
      "img0 must be a NumPy array [H, W, 3] or a torch tensor [3, H, W], got str",
      note="read files with `neuflow.io.read_image` first")
def _(c, ctx, tmp_path, capsys):
    api(c, ctx, "a.png", ctx["frames"][1])


@case("api-bad-scale", "estimate_flow", "scale=nan", "InputError", "scale must be a positive number, got nan")
def _(c, ctx, tmp_path, capsys):
    api(c, ctx, ctx["frames"][0], ctx["frames"][1], scale=float("nan"))


@case("api-bad-weights", "estimate_flow", "weights= a file that is not a checkpoint", "CheckpointError",
      "is not a readable PyTorch checkpoint")
def _(c, ctx, tmp_path, capsys):
    expect_raise(c, errors.CheckpointError, estimate_flow, ctx["frames"][0], ctx["frames"][1],
                 weights=ctx["garbage"], device="cpu")


@case("stream-size-change", "FlowStream.push", "a frame whose size differs from the stream's", "InputError",
      "frame 2 has size 40x64 but the stream's frames are 48x64 (H x W); call reset() between streams")
def _(c, ctx, tmp_path, capsys):
    stream = FlowStream(ctx["model"], device="cpu")
    stream.push(ctx["frames"][0])
    stream.push(ctx["frames"][1])
    expect_raise(c, errors.InputError, stream.push, ctx["frames"][2][:40])


@case("stream-nan", "FlowStream.push", "a frame with NaN values", "InputError", "contains NaN or infinite values")
def _(c, ctx, tmp_path, capsys):
    stream = FlowStream(ctx["model"], device="cpu")
    stream.push(ctx["frames"][0])
    frame = ctx["frames"][1].astype(np.float32)
    frame[:] = np.nan
    expect_raise(c, errors.InputError, stream.push, frame)


# ----------------------------------------------------------------------------- huge images (capped child)
HUGE = 20000        # image files whose header claims HUGE x HUGE
API_HUGE = 50000    # tensors for the API: about 800 GB of network memory, more than any machine running this


def _huge_child() -> dict[str, str]:
    """Run the huge-image cases under an address-space cap of (size after imports + 1 GiB)."""
    import tempfile

    folder = Path(tempfile.mkdtemp(prefix="neuflow-huge-"))
    model = neuflow.neuflow_test().eval()
    weights = folder / "tiny.pt"
    save_weights(weights, model)
    for name in ("a.png", "b.png"):
        (folder / name).write_bytes(png_header(HUGE, HUGE))
    vm = int(Path("/proc/self/status").read_text().split("VmSize:")[1].split()[0]) * 1024
    resource.setrlimit(resource.RLIMIT_AS, (vm + (1 << 30), resource.getrlimit(resource.RLIMIT_AS)[1]))
    big = torch.zeros(1, 3, 1, 1).expand(1, 3, API_HUGE, API_HUGE)  # no memory behind it
    results = {}

    def attempt(key, fn):
        try:
            fn()
            results[key] = "returned"
        except BaseException as exc:  # noqa: BLE001 - reported to the parent
            results[key] = f"{type(exc).__name__}: {str(exc).strip().splitlines()[0][:400] if str(exc).strip() else ''}"

    attempt("estimate_flow", lambda: estimate_flow(big, big, model=model, device="cpu"))
    attempt("flowstream", lambda: FlowStream(model, device="cpu").push_many([big, big]))
    attempt("read_image", lambda: read_image(folder / "a.png"))
    out = io.StringIO()
    stderr, sys.stderr = sys.stderr, out
    try:
        attempt("infer", lambda: results.setdefault("infer_rc", str(main(
            ["infer", str(folder / "a.png"), str(folder / "b.png"), "-o", str(folder / "out"), "--weights",
             str(weights), "--no-progress"]))))
    finally:
        sys.stderr = stderr
    results["infer_stderr"] = out.getvalue().strip()
    results["infer_outputs"] = ",".join(sorted(snapshot(folder / "out")))
    return results


@pytest.fixture(scope="module")
def huge(tmp_path_factory) -> dict[str, str]:
    out = tmp_path_factory.mktemp("huge") / "results.json"
    env = dict(os.environ, OMP_NUM_THREADS="1")
    proc = subprocess.run([sys.executable, __file__, "--huge", str(out)], check=False, env=env, capture_output=True,
                          text=True, timeout=300)
    assert out.exists(), f"child died (rc {proc.returncode}):\n{proc.stderr[-3000:]}"
    return json.loads(out.read_text())


@case("api-huge", "estimate_flow", f"huge images ({API_HUGE}x{API_HUGE}, zero-stride tensors: no memory behind them)",
      "InputError", "GiB of memory on cpu, but only",
      note="refused before allocating, with the memory it would need and a hint to pass max_side/scale")
def _(c, ctx, tmp_path, capsys, huge):
    assert huge["estimate_flow"].startswith("InputError: ") and c.expect in huge["estimate_flow"], huge["estimate_flow"]


@case("stream-huge", "FlowStream.push_many", f"huge frames ({API_HUGE}x{API_HUGE})", "InputError",
      "shrink them with max_side=... or scale=...")
def _(c, ctx, tmp_path, capsys, huge):
    assert huge["flowstream"].startswith("InputError: ") and c.expect in huge["flowstream"], huge["flowstream"]


@case("read-image-huge-header", "read_image", f"a 100-byte PNG whose header claims {HUGE}x{HUGE}",
      "FileFormatError", f"image header claims {HUGE}x{HUGE} (W x H) = 400000000 pixels, more than the limit of",
      note="refused from the header, before OpenCV allocates anything")
def _(c, ctx, tmp_path, capsys, huge):
    assert huge["read_image"].startswith("FileFormatError: ") and c.expect in huge["read_image"], huge["read_image"]


@case("infer-huge-header", "neuflow infer", f"two PNGs whose headers claim {HUGE}x{HUGE}", "exit 2",
      f"image header claims {HUGE}x{HUGE} (W x H)")
def _(c, ctx, tmp_path, capsys, huge):
    assert huge.get("infer_rc") == "2", huge
    assert huge["infer_stderr"].startswith("neuflow infer: error: ") and c.expect in huge["infer_stderr"], huge
    assert huge["infer_outputs"] == "", huge


# ============================================================================= neuflow.io readers
@case("read-image-empty", "read_image", "empty file (0 bytes)", "FileFormatError",
      "cannot decode as an image (0 bytes): corrupt, truncated or not an image format OpenCV reads")
def _(c, ctx, tmp_path, capsys):
    (tmp_path / "e.png").write_bytes(b"")
    expect_raise(c, errors.FileFormatError, read_image, tmp_path / "e.png")


@case("read-image-truncated", "read_image", "truncated PNG (first half of the file)", "FileFormatError",
      "cannot decode as an image")
def _(c, ctx, tmp_path, capsys):
    data = cv2.imencode(".png", ctx["frames"][0])[1].tobytes()
    (tmp_path / "t.png").write_bytes(data[:len(data) // 2])
    expect_raise(c, errors.FileFormatError, read_image, tmp_path / "t.png")


@case("read-image-not-image", "read_image", "a text file named .jpg", "FileFormatError", "cannot decode as an image")
def _(c, ctx, tmp_path, capsys):
    (tmp_path / "t.jpg").write_text("hello\n")
    expect_raise(c, errors.FileFormatError, read_image, tmp_path / "t.jpg")


@case("read-image-missing", "read_image", "a path that does not exist", "MissingFileError", "nope.png does not exist")
def _(c, ctx, tmp_path, capsys):
    expect_raise(c, errors.MissingFileError, read_image, tmp_path / "nope.png")


@case("read-image-directory", "read_image", "a folder instead of a file", "MissingFileError",
      "is a directory, not a file")
def _(c, ctx, tmp_path, capsys):
    expect_raise(c, errors.MissingFileError, read_image, tmp_path)


@case("read-image-unreadable", "read_image", "a file without read permission (chmod 000)", "MissingFileError",
      "cannot read: Permission denied", note="as root (which ignores permissions) the test simulates the EACCES")
def _(c, ctx, tmp_path, capsys, monkeypatch):
    path = tmp_path / "locked.png"
    write_image(path, ctx["frames"][0])
    path.chmod(0)
    if os.geteuid() == 0:
        real = np.fromfile

        def denied(file, *args, **kwargs):
            if Path(file) == path:
                raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), str(path))
            return real(file, *args, **kwargs)
        monkeypatch.setattr(np, "fromfile", denied)
    expect_raise(c, errors.MissingFileError, read_image, path)


@case("read-image-gray", "read_image", "grayscale PNG", "converted",
      note="returned as RGB uint8 [H, W, 3] (the gray value repeated in the 3 channels)")
def _(c, ctx, tmp_path, capsys):
    gray = ctx["frames"][0][:, :, 0]
    cv2.imwrite(str(tmp_path / "g.png"), gray)
    out = read_image(tmp_path / "g.png")
    assert out.shape == (H, W, 3) and out.dtype == np.uint8
    assert (out == gray[:, :, None]).all()


@case("read-image-rgba", "read_image", "RGBA PNG", "converted", note="alpha dropped: RGB uint8 [H, W, 3]")
def _(c, ctx, tmp_path, capsys):
    rgb = ctx["frames"][0]
    bgra = np.dstack([rgb[:, :, ::-1], np.full((H, W), 7, np.uint8)])
    cv2.imwrite(str(tmp_path / "a.png"), bgra)
    assert (read_image(tmp_path / "a.png") == rgb).all()


@case("read-image-16bit", "read_image", "16-bit RGB PNG", "converted",
      note="scaled to 8 bits: round(v / 257), RGB uint8 [H, W, 3]")
def _(c, ctx, tmp_path, capsys):
    rgb16 = ctx["frames"][0].astype(np.uint16) * 257 + 100
    cv2.imwrite(str(tmp_path / "d.png"), np.ascontiguousarray(rgb16[:, :, ::-1]))
    out = read_image(tmp_path / "d.png")
    assert out.dtype == np.uint8 and (out == np.round(rgb16 / 257.0).astype(np.uint8)).all()


def flow_file(c, tmp_path, name, data: bytes):
    (tmp_path / name).write_bytes(data)
    expect_raise(c, errors.FileFormatError, read_flow, tmp_path / name)


@case("flo-bad-magic", "read_flow", ".flo with a wrong magic number", "FileFormatError",
      "not a Middlebury .flo file: magic number is 1.0 (bytes 0000803f), expected 202021.25")
def _(c, ctx, tmp_path, capsys):
    flow_file(c, tmp_path, "m.flo", struct.pack("<fii", 1.0, 2, 2) + b"\0" * 32)


@case("flo-negative-size", "read_flow", ".flo header with a negative width", "FileFormatError",
      "corrupt .flo header: size -5x2 (W x H) must be positive")
def _(c, ctx, tmp_path, capsys):
    flow_file(c, tmp_path, "n.flo", struct.pack("<fii", 202021.25, -5, 2))


@case("flo-huge-size", "read_flow", ".flo header claiming 10^9 pixels (a 12-byte file)", "FileFormatError",
      "pixels exceeds the limit of 268435456", note="refused from the header, before any allocation")
def _(c, ctx, tmp_path, capsys):
    flow_file(c, tmp_path, "h.flo", struct.pack("<fii", 202021.25, 31623, 31623))


@case("flo-truncated", "read_flow", "truncated .flo (data shorter than the header says)", "FileFormatError",
      "truncated .flo file: header says 4x3 (W x H), which needs 108 bytes, but the file has 60")
def _(c, ctx, tmp_path, capsys):
    flow_file(c, tmp_path, "t.flo", struct.pack("<fii", 202021.25, 4, 3) + b"\0" * 48)


@case("pfm-bad-type", "read_flow", ".pfm whose first line is not PF/Pf", "FileFormatError",
      "not a PFM file: first line is b'P6', expected b'PF' or b'Pf'")
def _(c, ctx, tmp_path, capsys):
    flow_file(c, tmp_path, "p.pfm", b"P6\n2 2\n255\n" + b"\0" * 12)


@case("pfm-bad-size", "read_flow", ".pfm with a non-numeric size line", "FileFormatError",
      "corrupt .pfm header: size line is b'two 2', expected 'WIDTH HEIGHT'")
def _(c, ctx, tmp_path, capsys):
    flow_file(c, tmp_path, "s.pfm", b"PF\ntwo 2\n-1\n")


@case("pfm-zero-scale", "read_flow", ".pfm with scale 0", "FileFormatError",
      "corrupt .pfm header: scale is 0.0, expected a non-zero number")
def _(c, ctx, tmp_path, capsys):
    flow_file(c, tmp_path, "z.pfm", b"PF\n1 1\n0\n" + b"\0" * 12)


@case("pfm-one-channel", "read_flow", "1-channel (Pf) .pfm as a flow", "FileFormatError",
      "a 1-channel PFM (Pf) is not a flow file")
def _(c, ctx, tmp_path, capsys):
    flow_file(c, tmp_path, "o.pfm", b"Pf\n1 1\n-1\n" + b"\0" * 4)


@case("kitti-8bit", "read_flow", "an 8-bit PNG read as KITTI flow", "FileFormatError",
      "not a KITTI flow PNG: pixels are uint8, expected 16-bit (uint16)")
def _(c, ctx, tmp_path, capsys):
    flow_file(c, tmp_path, "k.png", cv2.imencode(".png", ctx["frames"][0])[1].tobytes())


@case("npy-wrong-shape", "read_flow", ".npy holding an array of shape [4, 5]", "FileFormatError",
      "a .npy flow must be a numeric array of shape [H, W, 2], got shape [4, 5] and dtype float64")
def _(c, ctx, tmp_path, capsys):
    buf = io.BytesIO()
    np.save(buf, np.zeros((4, 5)))
    flow_file(c, tmp_path, "w.npy", buf.getvalue())


@case("npy-pickle", "read_flow", ".npy holding a pickled object array", "FileFormatError",
      "a .npy flow must be a numeric array of shape [H, W, 2], got shape [2, 2, 2] and dtype object",
      note="nothing is unpickled")
def _(c, ctx, tmp_path, capsys):
    buf = io.BytesIO()
    np.save(buf, np.full((2, 2, 2), None, dtype=object), allow_pickle=True)
    flow_file(c, tmp_path, "o.npy", buf.getvalue())


@case("npy-huge-header", "read_flow", ".npy header claiming shape (31623, 31623, 2) with no data", "FileFormatError",
      "size 31623x31623 (W x H) = 1000014129 pixels exceeds the limit of",
      note="refused from the header, before any allocation")
def _(c, ctx, tmp_path, capsys):
    header = repr({"descr": "<f4", "fortran_order": False, "shape": (31623, 31623, 2)}).encode()
    header += b" " * ((64 - (10 + len(header) + 1) % 64) % 64) + b"\n"
    flow_file(c, tmp_path, "h.npy", b"\x93NUMPY\x01\x00" + struct.pack("<H", len(header)) + header)


@case("npy-zip", "read_flow", "a .npz (zip) file named .npy", "FileFormatError", "not a .npy array file")
def _(c, ctx, tmp_path, capsys):
    buf = io.BytesIO()
    np.savez(buf, flow=np.zeros((2, 2, 2)))
    flow_file(c, tmp_path, "z.npy", buf.getvalue())


@case("npy-bad-header", "read_flow", ".npy with an unterminated header dict", "FileFormatError",
      "b.npy: corrupt .npy header")
def _(c, ctx, tmp_path, capsys):
    header = b"{'descr': '<f4', 'shape': (2,\n"
    flow_file(c, tmp_path, "b.npy", b"\x93NUMPY\x01\x00" + struct.pack("<H", len(header)) + header)


@case("flow-unknown-ext", "read_flow", "flow file with an unknown extension (.txt)", "FileFormatError",
      "unknown flow file extension '.txt', expected one of ('.flo', '.pfm', '.png', '.npy')")
def _(c, ctx, tmp_path, capsys):
    flow_file(c, tmp_path, "f.txt", b"1 2 3")


@case("flo-nan-values", "read_flow", ".flo holding NaN / inf / 1e10 values", "converted",
      note="read; those pixels come back invalid in the valid mask")
def _(c, ctx, tmp_path, capsys):
    flow = np.zeros((2, 3, 2), np.float32)
    flow[0, 0, 0], flow[0, 1, 1], flow[1, 2, 0] = np.nan, np.inf, 1e10
    write_flow(tmp_path / "n.flo", flow)
    _, valid = read_flow(tmp_path / "n.flo")
    assert valid.tolist() == [[False, False, True], [True, True, False]]


@case("write-flow-nan", "write_flow", "flow with NaN written as KITTI PNG", "converted",
      note="NaN pixels are written with valid = 0")
def _(c, ctx, tmp_path, capsys):
    flow = np.ones((2, 2, 2), np.float32)
    flow[1, 1] = np.nan
    write_flow(tmp_path / "k.png", flow)
    _, valid = read_flow(tmp_path / "k.png")
    assert valid.tolist() == [[True, True], [True, False]]


# ============================================================================= checkpoints
def ckpt_case(c, exc, path):
    expect_raise(c, exc, load_model, path)


@case("ckpt-garbage", "load_model", "a text file as checkpoint", "CheckpointError",
      "is not a readable PyTorch checkpoint (corrupt, truncated, or holding objects other than tensors and plain "
      "containers)")
def _(c, ctx, tmp_path, capsys):
    ckpt_case(c, errors.CheckpointError, ctx["garbage"])


@case("ckpt-truncated", "load_model", "a checkpoint cut in half", "CheckpointError",
      "is not a readable PyTorch checkpoint")
def _(c, ctx, tmp_path, capsys):
    data = Path(ctx["weights"]).read_bytes()
    (tmp_path / "half.pt").write_bytes(data[:len(data) // 2])
    ckpt_case(c, errors.CheckpointError, tmp_path / "half.pt")


@case("ckpt-foreign", "load_model", "a foreign network's state dict", "CheckpointError",
      "does not match the NeuFlow v1 architecture:",
      note="the message counts missing / unexpected keys and lists the first five")
def _(c, ctx, tmp_path, capsys):
    message = expect_raise(c, errors.CheckpointError, load_model, ctx["foreign"])
    assert "missing keys" in message and "2 unexpected keys (fc.weight, fc.bias)" in message


@case("ckpt-shape-mismatch", "load_model", "tiny-model weights claimed as the full model (no model_config)",
      "CheckpointError", "shape mismatches")
def _(c, ctx, tmp_path, capsys):
    torch.save({"model": torch.load(ctx["weights"], weights_only=True)["model"]}, tmp_path / "official_like.pth")
    ckpt_case(c, errors.CheckpointError, tmp_path / "official_like.pth")


@case("ckpt-code", "load_model", "a pickle that would run a command when unpickled", "CheckpointError",
      "is not a readable PyTorch checkpoint", note="refused by torch.load(weights_only=True): nothing is executed")
def _(c, ctx, tmp_path, capsys):
    marker = tmp_path / "pwned"

    class Evil:
        def __reduce__(self):
            return os.system, (f"touch {marker}",)
    (tmp_path / "evil.pt").write_bytes(pickle.dumps({"model": Evil()}))
    ckpt_case(c, errors.CheckpointError, tmp_path / "evil.pt")
    assert not marker.exists()


@case("ckpt-not-dict", "load_model", "a checkpoint holding a list", "CheckpointError",
      "holds a list, expected a dict with a NeuFlow state dict")
def _(c, ctx, tmp_path, capsys):
    torch.save([torch.zeros(1)], tmp_path / "list.pt")
    ckpt_case(c, errors.CheckpointError, tmp_path / "list.pt")


@case("ckpt-bad-config", "load_model", "project file with an unknown model_config entry", "CheckpointError",
      "unknown model_config entries")
def _(c, ctx, tmp_path, capsys):
    obj = torch.load(ctx["weights"], weights_only=True)
    obj["model_config"] = dict(obj["model_config"], wings=2)
    torch.save(obj, tmp_path / "cfg.pt")
    ckpt_case(c, errors.CheckpointError, tmp_path / "cfg.pt")


@case("ckpt-missing", "load_model", "a checkpoint path that does not exist", "MissingFileError", "checkpoint not found")
def _(c, ctx, tmp_path, capsys):
    ckpt_case(c, errors.MissingFileError, tmp_path / "nope.pt")


# ============================================================================= neuflow infer
@case("infer-size-mismatch", "neuflow infer", "two images of different sizes", "exit 2",
      "b.png is 40x64 but the first frame is 48x64 (H x W); frames must have one size (pass --resize-frames")
def _(c, ctx, tmp_path, capsys):
    a, b = pair(tmp_path, ctx["frames"][0], ctx["frames"][1][:40])
    expect_cli(c, capsys, tmp_path, *infer_args(ctx, a, b, out=tmp_path / "out"))


@case("infer-resize-frames", "neuflow infer", "frames of different sizes with --resize-frames", "converted",
      note="exit 0: later frames are resized to the first frame's size")
def _(c, ctx, tmp_path, capsys):
    a, b = pair(tmp_path, ctx["frames"][0], cv2.resize(ctx["frames"][1], (80, 60)))
    rc, _, err = cli(capsys, *infer_args(ctx, a, b, out=tmp_path / "out", extra=["--resize-frames"]))
    assert rc == 0, err
    assert read_flow(tmp_path / "out" / "a.flo")[0].shape == (H, W, 2)


@case("infer-gray-rgba-16bit", "neuflow infer", "a grayscale PNG paired with a 16-bit RGBA PNG", "converted",
      note="exit 0: converted as `read_image` does (gray repeated, alpha dropped, 16 bit scaled to 8)")
def _(c, ctx, tmp_path, capsys):
    rgba16 = np.dstack([ctx["frames"][1], ctx["frames"][1][:, :, :1]]).astype(np.uint16) * 257
    a, b = pair(tmp_path, ctx["frames"][0][:, :, 0], rgba16)
    rc, _, err = cli(capsys, *infer_args(ctx, a, b, out=tmp_path / "out"))
    assert rc == 0, err
    assert snapshot(tmp_path / "out") == {"a.flo"}


@case("infer-too-small", "neuflow infer", "images of 20x30 pixels", "exit 2",
      "images must be at least 32x32 pixels (H x W) at the size the network runs at; 20x30 resized gives 20x30")
def _(c, ctx, tmp_path, capsys):
    a, b = pair(tmp_path, ctx["frames"][0][:20, :30], ctx["frames"][1][:20, :30])
    expect_cli(c, capsys, tmp_path, *infer_args(ctx, a, b, out=tmp_path / "out"))


@case("infer-empty-file", "neuflow infer", "an empty (0-byte) image file", "exit 2",
      "b.png: cannot decode as an image (0 bytes)")
def _(c, ctx, tmp_path, capsys):
    a, b = pair(tmp_path, ctx["frames"][0], b"")
    expect_cli(c, capsys, tmp_path, *infer_args(ctx, a, b, out=tmp_path / "out"))


@case("infer-truncated", "neuflow infer", "a truncated PNG", "exit 2", "a.png: cannot decode as an image")
def _(c, ctx, tmp_path, capsys):
    data = cv2.imencode(".png", ctx["frames"][0])[1].tobytes()
    a, b = pair(tmp_path, data[:len(data) // 3], ctx["frames"][1])
    expect_cli(c, capsys, tmp_path, *infer_args(ctx, a, b, out=tmp_path / "out"))


@case("infer-not-image", "neuflow infer", "a text file named .png", "exit 2", "b.png: cannot decode as an image")
def _(c, ctx, tmp_path, capsys):
    a, b = pair(tmp_path, ctx["frames"][0], b"just some text\n")
    expect_cli(c, capsys, tmp_path, *infer_args(ctx, a, b, out=tmp_path / "out"))


@case("infer-missing", "neuflow infer", "an input path that does not exist", "exit 2", "input image not found:")
def _(c, ctx, tmp_path, capsys):
    a, _ = pair(tmp_path, ctx["frames"][0], ctx["frames"][1])
    expect_cli(c, capsys, tmp_path, *infer_args(ctx, a, tmp_path / "nope.png", out=tmp_path / "out"))


@case("infer-folder-in-pair", "neuflow infer", "a folder given beside an image", "exit 2",
      "is a folder: pass one folder on its own, or image files")
def _(c, ctx, tmp_path, capsys):
    a, _ = pair(tmp_path, ctx["frames"][0], ctx["frames"][1])
    (tmp_path / "dir").mkdir()
    expect_cli(c, capsys, tmp_path, *infer_args(ctx, a, tmp_path / "dir", out=tmp_path / "out"))


@case("infer-unreadable", "neuflow infer", "an image without read permission", "exit 2",
      "cannot read: Permission denied", note="as root the test simulates the EACCES")
def _(c, ctx, tmp_path, capsys, monkeypatch):
    a, b = pair(tmp_path, ctx["frames"][0], ctx["frames"][1])
    b.chmod(0)
    if os.geteuid() == 0:
        real = np.fromfile

        def denied(file, *args, **kwargs):
            if Path(file) == b:
                raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), str(b))
            return real(file, *args, **kwargs)
        monkeypatch.setattr(np, "fromfile", denied)
    expect_cli(c, capsys, tmp_path, *infer_args(ctx, a, b, out=tmp_path / "out"))


def frame_folder(ctx, tmp_path):
    folder = tmp_path / "frames"
    folder.mkdir()
    for i, img in enumerate(ctx["frames"]):
        write_image(folder / f"f{i}.png", img)
    (folder / "f2.png").write_bytes(b"broken")
    return folder


@case("infer-bad-frame-stop", "neuflow infer", "a folder with one broken frame (default --on-bad-frame stop)",
      "exit 2", "f2.png: cannot decode as an image (6 bytes): corrupt, truncated or not an image format OpenCV "
      "reads (pass --on-bad-frame skip to skip unreadable frames)",
      note="the flow of the pair before the broken frame (f0.flo) was already written, complete")
def _(c, ctx, tmp_path, capsys):
    folder = frame_folder(ctx, tmp_path)
    expect_cli(c, capsys, tmp_path, *infer_args(ctx, folder, out=tmp_path / "out"), allowed={"out/f0.flo"})
    assert read_flow(tmp_path / "out" / "f0.flo")[0].shape == (H, W, 2)


@case("infer-bad-frame-skip", "neuflow infer", "a folder with one broken frame, --on-bad-frame skip", "skipped",
      note="exit 0; stderr `neuflow infer: warning: skipping unreadable frame: ...f2.png: cannot decode...`; "
           "stdout `2 flow(s) written to OUT, 1 unreadable frame(s) skipped`; no flow across the gap")
def _(c, ctx, tmp_path, capsys):
    folder = frame_folder(ctx, tmp_path)
    rc, out, err = cli(capsys, *infer_args(ctx, folder, out=tmp_path / "out", extra=["--on-bad-frame", "skip"]))
    assert rc == 0, err
    assert "neuflow infer: warning: skipping unreadable frame: " in err and "f2.png: cannot decode" in err
    assert "2 flow(s) written to" in out and "1 unreadable frame(s) skipped" in out
    assert snapshot(tmp_path / "out") == {"f0.flo", "f3.flo"}


def mjpg_video(path: Path, frames, broken: int | None = None) -> None:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (W, H))
    assert writer.isOpened()
    for img in frames:
        writer.write(cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    writer.release()
    if broken is not None:  # wipe the JPEG of one frame (from its SOI marker on)
        data = bytearray(path.read_bytes())
        starts = [i for i in range(len(data) - 3) if data[i:i + 3] == b"\xff\xd8\xff"]
        start, end = starts[broken], starts[broken + 1]
        data[start:end] = b"\0" * (end - start)
        path.write_bytes(bytes(data))


@case("infer-video-not-video", "neuflow infer", "a text file named .avi", "exit 2",
      "cannot open video", note="`not a video, or a codec OpenCV cannot decode`")
def _(c, ctx, tmp_path, capsys):
    (tmp_path / "v.avi").write_text("not a video\n" * 50)
    expect_cli(c, capsys, tmp_path, *infer_args(ctx, tmp_path / "v.avi", out=tmp_path / "out"))


@case("infer-video-broken-stop", "neuflow infer", "a video with a broken frame (MJPG AVI, frame 2 wiped)", "exit 2",
      "frame 2 cannot be decoded (pass --on-bad-frame skip to skip unreadable frames)",
      note="the flow of the pair before the broken frame (v_000000.flo) was already written, complete")
def _(c, ctx, tmp_path, capsys):
    mjpg_video(tmp_path / "v.avi", ctx["frames"], broken=2)
    expect_cli(c, capsys, tmp_path, *infer_args(ctx, tmp_path / "v.avi", out=tmp_path / "out"),
               allowed={"out/v_000000.flo"})


@case("infer-video-broken-skip", "neuflow infer", "a video with a broken frame, --on-bad-frame skip", "skipped",
      note="exit 0; stderr `neuflow infer: warning: skipping unreadable frame: video V frame 2 cannot be decoded`; "
           "stdout counts the skipped frames (OpenCV may also fail on the frame after a broken one); "
           "no flow across a gap")
def _(c, ctx, tmp_path, capsys):
    mjpg_video(tmp_path / "v.avi", ctx["frames"], broken=2)
    rc, out, err = cli(capsys, *infer_args(ctx, tmp_path / "v.avi", out=tmp_path / "out",
                                           extra=["--on-bad-frame", "skip"]))
    assert rc == 0, err
    assert "frame 2 cannot be decoded" in err and "unreadable frame(s) skipped" in out
    outputs = snapshot(tmp_path / "out")
    assert "v_000000.flo" in outputs and "v_000001.flo" not in outputs  # no flow across the broken frame
    for name in outputs:
        assert read_flow(tmp_path / "out" / name)[0].shape == (H, W, 2)


@case("infer-garbage-weights", "neuflow infer", "--weights: a file that is not a checkpoint", "exit 2",
      "is not a readable PyTorch checkpoint")
def _(c, ctx, tmp_path, capsys):
    a, b = pair(tmp_path, ctx["frames"][0], ctx["frames"][1])
    args = infer_args(ctx, a, b, out=tmp_path / "out")
    args[args.index("--weights") + 1] = ctx["garbage"]
    expect_cli(c, capsys, tmp_path, *args)


@case("infer-foreign-weights", "neuflow infer", "--weights: another network's checkpoint", "exit 2",
      "does not match the NeuFlow v1 architecture")
def _(c, ctx, tmp_path, capsys):
    a, b = pair(tmp_path, ctx["frames"][0], ctx["frames"][1])
    args = infer_args(ctx, a, b, out=tmp_path / "out")
    args[args.index("--weights") + 1] = ctx["foreign"]
    expect_cli(c, capsys, tmp_path, *args)


@case("infer-no-default-weights", "neuflow infer", "no --weights while the install has no bundled weights", "exit 2",
      "this install has no bundled default weights; pass a checkpoint path (--weights PATH on the command line)")
def _(c, ctx, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(neuflow.checkpoint, "default_weights_path", lambda: None)
    a, b = pair(tmp_path, ctx["frames"][0], ctx["frames"][1])
    expect_cli(c, capsys, tmp_path, "infer", a, b, "-o", tmp_path / "out", "--no-progress")


@case("infer-bad-onnx", "neuflow infer", "--onnx: a file that is not an ONNX model", "exit 2",
      "is not a loadable ONNX model")
def _(c, ctx, tmp_path, capsys):
    pytest.importorskip("onnxruntime")
    a, b = pair(tmp_path, ctx["frames"][0], ctx["frames"][1])
    (tmp_path / "m.onnx").write_bytes(b"\0garbage" * 10)
    expect_cli(c, capsys, tmp_path, "infer", a, b, "-o", tmp_path / "out", "--backend", "onnxruntime", "--onnx",
               tmp_path / "m.onnx", "--no-progress")


@case("infer-output-under-file", "neuflow infer", "-o below a regular file (folder cannot be created)", "exit 2",
      "cannot write to output folder")
def _(c, ctx, tmp_path, capsys):
    a, b = pair(tmp_path, ctx["frames"][0], ctx["frames"][1])
    (tmp_path / "file").write_text("x")
    expect_cli(c, capsys, tmp_path, *infer_args(ctx, a, b, out=tmp_path / "file" / "out"))


@case("infer-output-readonly", "neuflow infer", "-o: a read-only folder", "exit 2",
      "cannot write to output folder", note="skipped as root (root writes anywhere)")
def _(c, ctx, tmp_path, capsys):
    if os.geteuid() == 0:
        pytest.skip("root ignores folder permissions")
    a, b = pair(tmp_path, ctx["frames"][0], ctx["frames"][1])
    (tmp_path / "ro").mkdir(mode=0o555)
    expect_cli(c, capsys, tmp_path, *infer_args(ctx, a, b, out=tmp_path / "ro"))


@case("infer-disk-full", "neuflow infer", "disk full while writing the .flo (ENOSPC)", "exit 2",
      "a.flo: No space left on device")
def _(c, ctx, tmp_path, capsys, enospc):
    a, b = pair(tmp_path, ctx["frames"][0], ctx["frames"][1])
    expect_cli(c, capsys, tmp_path, *infer_args(ctx, a, b, out=tmp_path / "out"))


@case("infer-file-too-large-npy", "neuflow infer", "a write that fails half-way (file size limit, EFBIG) in -f npy",
      "exit 2", "a.npy: File too large")
def _(c, ctx, tmp_path, capsys):
    a, b = pair(tmp_path, ctx["frames"][0], ctx["frames"][1])
    (tmp_path / "out").mkdir()
    with file_size_limit(4096):
        expect_cli(c, capsys, tmp_path, *infer_args(ctx, a, b, out=tmp_path / "out", extra=["-f", "npy"]))


@case("infer-file-too-large-mp4", "neuflow infer", "a write that fails half-way (file size limit, EFBIG) in -f mp4",
      "exit 2", "flow.mp4: the video is incomplete")
def _(c, ctx, tmp_path, capsys):
    frames = [np.ascontiguousarray(np.tile(f, (4, 4, 1))) for f in ctx["frames"]]  # 192x256: a few KB per frame
    folder = tmp_path / "frames"
    folder.mkdir()
    for i, img in enumerate(frames):
        write_image(folder / f"f{i}.png", img)
    (tmp_path / "out").mkdir()
    with file_size_limit(6000):
        expect_cli(c, capsys, tmp_path, *infer_args(ctx, folder, out=tmp_path / "out", extra=["-f", "mp4"]))


@case("infer-ctrl-c", "neuflow infer", "Ctrl-C while a flow file is being written", "exit 130",
      "neuflow infer: interrupted", note="the file being written is removed; flows finished before stay")
def _(c, ctx, tmp_path, capsys, monkeypatch):
    a, b = pair(tmp_path, ctx["frames"][0], ctx["frames"][1])

    def interrupted(fd):
        raise KeyboardInterrupt
    monkeypatch.setattr(os, "fsync", interrupted)
    before = snapshot(tmp_path)
    rc, _, err = cli(capsys, *infer_args(ctx, a, b, out=tmp_path / "out"))
    assert rc == 130 and err.strip() == c.expect, err
    assert_nothing_new(tmp_path, before)


@case("infer-batch-size", "neuflow infer", "--batch-size 0", "exit 2", "batch size must be >= 1, got 0")
def _(c, ctx, tmp_path, capsys):
    a, b = pair(tmp_path, ctx["frames"][0], ctx["frames"][1])
    expect_cli(c, capsys, tmp_path, *infer_args(ctx, a, b, out=tmp_path / "out", extra=["--batch-size", "0"]))


@case("infer-max-side", "neuflow infer", "--max-side 8 (below the minimum)", "exit 2",
      "max_side must be an integer >= 32, got 8")
def _(c, ctx, tmp_path, capsys):
    a, b = pair(tmp_path, ctx["frames"][0], ctx["frames"][1])
    expect_cli(c, capsys, tmp_path, *infer_args(ctx, a, b, out=tmp_path / "out", extra=["--max-side", "8"]))


@case("infer-one-image", "neuflow infer", "a single image (not a video)", "exit 2",
      "one input file must be a video")
def _(c, ctx, tmp_path, capsys):
    a, _ = pair(tmp_path, ctx["frames"][0], ctx["frames"][1])
    expect_cli(c, capsys, tmp_path, *infer_args(ctx, a, out=tmp_path / "out"))


# ============================================================================= neuflow demo
@case("demo-bad-extension", "neuflow demo", "-o picture.txt", "exit 2",
      "the demo picture must be a .png or .jpg file, got")
def _(c, ctx, tmp_path, capsys):
    expect_cli(c, capsys, tmp_path, "demo", "-o", tmp_path / "picture.txt", "--weights", ctx["weights"])


@case("demo-garbage-weights", "neuflow demo", "--weights: a file that is not a checkpoint", "exit 2",
      "is not a readable PyTorch checkpoint")
def _(c, ctx, tmp_path, capsys):
    expect_cli(c, capsys, tmp_path, "demo", "-o", tmp_path / "d.png", "--weights", ctx["garbage"])


@case("demo-output-under-file", "neuflow demo", "-o below a regular file", "exit 2", "cannot create output folder")
def _(c, ctx, tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    expect_cli(c, capsys, tmp_path, "demo", "-o", tmp_path / "file" / "d.png", "--weights", ctx["weights"])


@case("demo-disk-full", "neuflow demo", "disk full while writing the picture (ENOSPC)", "exit 2",
      "d.png: No space left on device")
def _(c, ctx, tmp_path, capsys, enospc):
    expect_cli(c, capsys, tmp_path, "demo", "-o", tmp_path / "d.png", "--weights", ctx["weights"])


# ============================================================================= neuflow export
@case("export-too-small", "neuflow export onnx", "--height 16", "exit 2",
      "height and width must be at least 32, got 16x64")
def _(c, ctx, tmp_path, capsys):
    expect_cli(c, capsys, tmp_path, "export", "onnx", "-o", tmp_path / "m.onnx", "--weights", ctx["weights"],
               "--height", 16, "--width", 64)


@case("export-bad-extension", "neuflow export onnx", "-o model.txt", "exit 2", "the output file must end in .onnx")
def _(c, ctx, tmp_path, capsys):
    expect_cli(c, capsys, tmp_path, "export", "onnx", "-o", tmp_path / "m.txt", "--weights", ctx["weights"],
               "--height", 32, "--width", 32)


@case("export-garbage-weights", "neuflow export onnx", "--weights: a file that is not a checkpoint", "exit 2",
      "is not a readable PyTorch checkpoint")
def _(c, ctx, tmp_path, capsys):
    expect_cli(c, capsys, tmp_path, "export", "onnx", "-o", tmp_path / "m.onnx", "--weights", ctx["garbage"],
               "--height", 32, "--width", 32)


@case("export-opset", "neuflow export onnx", "--opset 11", "exit 2", "opset must be >= 16")
def _(c, ctx, tmp_path, capsys):
    expect_cli(c, capsys, tmp_path, "export", "onnx", "-o", tmp_path / "m.onnx", "--weights", ctx["weights"],
               "--height", 32, "--width", 32, "--opset", 11)


@case("export-output-under-file", "neuflow export onnx", "-o below a regular file", "exit 2",
      "cannot create output folder")
def _(c, ctx, tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    expect_cli(c, capsys, tmp_path, "export", "onnx", "-o", tmp_path / "file" / "m.onnx", "--weights", ctx["weights"],
               "--height", 32, "--width", 32)


@case("export-file-too-large", "neuflow export onnx", "a write that fails half-way (file size limit, EFBIG)",
      "exit 2", "m.onnx: File too large")
def _(c, ctx, tmp_path, capsys):
    pytest.importorskip("onnx")
    with file_size_limit(20000):
        expect_cli(c, capsys, tmp_path, "export", "onnx", "-o", tmp_path / "m.onnx", "--weights", ctx["weights"],
                   "--height", 32, "--width", 32, "--no-check")


# ============================================================================= neuflow eval / train / data / bench
@case("eval-garbage-weights", "neuflow eval", "--weights: a file that is not a checkpoint", "exit 2",
      "is not a readable PyTorch checkpoint")
def _(c, ctx, tmp_path, capsys):
    expect_cli(c, capsys, tmp_path, "eval", "--dataset", "motorcycle", "--weights", ctx["garbage"], "--no-progress")


@case("eval-missing-root", "neuflow eval", "--root: a folder that does not exist", "exit 2",
      "expected the folder", note="names the folder the dataset layout needs, e.g. ROOT/training/clean")
def _(c, ctx, tmp_path, capsys):
    expect_cli(c, capsys, tmp_path, "eval", "--dataset", "sintel", "--root", tmp_path / "nope", "--weights",
               ctx["weights"], "--no-progress")


@case("train-no-config", "neuflow train", "no --config and no --resume", "exit 2",
      "neuflow train needs --config FILE (or --resume CHECKPOINT, which holds its config)")
def _(c, ctx, tmp_path, capsys):
    expect_cli(c, capsys, tmp_path, "train")


@case("eval-json-under-file", "neuflow eval", "--json below a regular file (after the evaluation ran)", "exit 2",
      "cannot create output folder")
def _(c, ctx, tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    expect_cli(c, capsys, tmp_path, "eval", "--dataset", "motorcycle", "--scale", 0.3, "--weights", ctx["weights"],
               "--no-progress", "--json", tmp_path / "file" / "r.json")


@case("train-missing-config", "neuflow train", "--config: a file that does not exist", "exit 2",
      "config file not found:")
def _(c, ctx, tmp_path, capsys):
    expect_cli(c, capsys, tmp_path, "train", "--config", tmp_path / "nope.yaml")


@case("train-bad-yaml", "neuflow train", "--config: a file that is not valid YAML", "exit 2",
      "bad.yaml is not valid YAML: expected ',' or ']', but got '<stream end>' (line 2, column 1)")
def _(c, ctx, tmp_path, capsys):
    (tmp_path / "bad.yaml").write_text("optim: [1, 2\n")
    expect_cli(c, capsys, tmp_path, "train", "--config", tmp_path / "bad.yaml")


@case("train-bad-value", "neuflow train", "--config with optim.lr: -1", "exit 2",
      "bad.yaml: config optim.lr must be > 0, got -1.0")
def _(c, ctx, tmp_path, capsys):
    (tmp_path / "bad.yaml").write_text("optim: {lr: -1}\n")
    expect_cli(c, capsys, tmp_path, "train", "--config", tmp_path / "bad.yaml")


@case("train-missing-resume", "neuflow train", "--resume: a checkpoint that does not exist", "exit 2",
      "no such checkpoint file")
def _(c, ctx, tmp_path, capsys):
    expect_cli(c, capsys, tmp_path, "train", "--resume", tmp_path / "nope.pt")


@case("train-export-garbage", "neuflow train --export", "a file that is not a checkpoint", "exit 2",
      "is not a readable PyTorch checkpoint")
def _(c, ctx, tmp_path, capsys):
    expect_cli(c, capsys, tmp_path, "train", "--export", ctx["garbage"], "-o", tmp_path / "w.pt")


@case("train-export-not-training", "neuflow train --export", "inference weights instead of a training checkpoint",
      "exit 2", "is not a neuflow training checkpoint")
def _(c, ctx, tmp_path, capsys):
    expect_cli(c, capsys, tmp_path, "train", "--export", ctx["weights"], "-o", tmp_path / "w.pt")


@case("data-missing-root", "neuflow data preview", "--root: a folder that does not exist", "exit 2",
      "expected the folder")
def _(c, ctx, tmp_path, capsys):
    expect_cli(c, capsys, tmp_path, "data", "preview", "--dataset", "sintel", "--root", tmp_path / "nope", "-o",
               tmp_path / "p.png")


@case("data-no-root", "neuflow data preview", "--dataset without --root", "exit 2", "--dataset needs --root DIR")
def _(c, ctx, tmp_path, capsys):
    expect_cli(c, capsys, tmp_path, "data", "preview", "--dataset", "sintel", "-o", tmp_path / "p.png")


@case("bench-garbage-weights", "neuflow bench", "--weights: a file that is not a checkpoint", "exit 2",
      "is not a readable PyTorch checkpoint")
def _(c, ctx, tmp_path, capsys):
    expect_cli(c, capsys, tmp_path, "bench", "--weights", ctx["garbage"], "--sizes", "32x32", "--peers",
               "--no-memory", "--no-flops", "--no-yardstick", "--warmup", 0, "--repeats", 1)


@case("bench-too-small", "neuflow bench", "--sizes 16x16", "exit 2",
      "benchmark sizes must be at least 32x32 (H x W), got 16x16")
def _(c, ctx, tmp_path, capsys):
    expect_cli(c, capsys, tmp_path, "bench", "--model", "neuflow_test", "--sizes", "16x16", "--peers", "--no-memory",
               "--no-flops", "--no-yardstick", "--warmup", 0, "--repeats", 1)


# ----------------------------------------------------------------------------- the test and the doc
@pytest.mark.parametrize("c", [pytest.param(c, id=c.id, marks=[pytest.mark.xfail(strict=True, reason=c.xfail)]
                                            if c.xfail else []) for c in CASES])
def test_bad_input(c, ctx, tmp_path, capsys, request):
    extra = {name: request.getfixturevalue(name) for name in ("huge", "monkeypatch", "enospc")
             if name in c.run.__code__.co_varnames[:c.run.__code__.co_argcount]}
    c.run(c, ctx, tmp_path, capsys, **extra)


def test_case_ids_are_unique():
    ids = [c.id for c in CASES]
    assert len(ids) == len(set(ids))


def markdown() -> str:
    def cell(text: str) -> str:
        return text.replace("|", "\\|").replace("\n", " ")

    lines = [
        "# Bad input: what the user sees",
        "",
        "Every bad input tried by `tests/test_bad_input.py`, the entry point it was given to, and what the user",
        "sees. This file is generated from the test's case list (`python tests/test_bad_input.py >",
        "docs/bad-input.md`); `test_doc_matches_cases` fails when the two differ.",
        "",
        "- **Python API**: the exception type; its message (one line) contains the quoted text.",
        "- **CLI** (`neuflow COMMAND`): the exit code, and stderr holds one line `neuflow COMMAND: error: MESSAGE`",
        "  containing the quoted text. Exit 2 for every neuflow error, 1 for other OS errors, 130 on Ctrl-C.",
        "- **converted**: accepted and converted as the note says; **skipped**: the run goes on with a warning.",
        "- Unless a note names a file, the test also checks that no output file and no temporary file was left:",
        "  every writer is atomic (a temporary file in the target folder, renamed when complete).",
        "- **NOT YET** rows are known gaps: the test exists and is marked `xfail(strict=True)`; the row says",
        "  what happens today. Fuzzing of every file reader is in `tests/test_fuzz.py`.",
        "",
        "| Bad input | Entry point | Outcome | Message contains | Notes |",
        "| --- | --- | --- | --- | --- |",
    ]
    for c in CASES:
        outcome = f"NOT YET (should be {c.outcome})" if c.xfail else c.outcome
        notes = "; ".join(x for x in (c.note, f"today: {c.xfail}" if c.xfail else "") if x)
        expect = f"`{cell(c.expect)}`" if c.expect else ""
        lines.append(f"| {cell(c.bad)} | `{c.entry}` | {outcome} | {expect} | {cell(notes)} |")
    lines += [
        "",
        "## Untrusted files",
        "",
        "`tests/test_fuzz.py` feeds `read_flo`, `read_pfm`, `read_kitti_flow`, `read_image`, `read_flow` (`.npy`)",
        "and `read_checkpoint` random bytes, valid files with bit flips / truncations / spliced bytes, and edited",
        "header fields (sizes up to 2^32, foreign magic numbers, bad dtypes), about 120 examples each, in a child",
        "process capped at 1 GiB of extra address space. Each reader returns data in its documented layout or",
        "raises `FileFormatError` (`CheckpointError` for checkpoints); a `.flo`/`.pfm`/`.npy`/PNG header that",
        "claims 10^9 pixels is refused before anything is allocated; checkpoints load with",
        "`torch.load(weights_only=True)`, so a pickle that would run a command is refused.",
        "",
        "## Training faults",
        "",
        "`tests/test_train_faults.py`: a run killed with SIGKILL at a random moment resumes from its last",
        "checkpoint (every checkpoint on disk loads) with the same losses as an uninterrupted run; SIGINT (and",
        "SIGTERM, in `tests/test_train.py`) saves a checkpoint and exits 130; a sample that raises stops the run",
        "with that sample's one-line error (NOT YET when the sample is loaded in a data-loader worker process:",
        "torch's multi-line `Caught ... in DataLoader worker process 0` message comes through).",
    ]
    return "\n".join(lines) + "\n"


def test_doc_matches_cases():
    stale = "docs/bad-input.md is stale: python tests/test_bad_input.py > docs/bad-input.md"
    assert DOC.read_text() == markdown(), stale


if __name__ == "__main__":
    if sys.argv[1:2] == ["--huge"]:
        torch.set_num_threads(1)
        Path(sys.argv[2]).write_text(json.dumps(_huge_child()))
    else:
        sys.stdout.write(markdown())
