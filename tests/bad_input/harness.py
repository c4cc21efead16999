"""The harness of the bad-input cases: the case table, the CLI runner and the checks."""

from __future__ import annotations

import resource
import signal
import sys
from dataclasses import dataclass
from pathlib import Path

import cv2
import pytest

from neuflow.cli import main

H, W = 48, 64


# ----------------------------------------------------------------------------- the case table
@dataclass(frozen=True)
class Case:
    id: str
    entry: str        # "estimate_flow", "neuflow infer", ...
    bad: str          # the bad input, in words
    outcome: str      # "InputError", "exit 2", "converted", ...
    expect: str       # text the message must contain ("" when nothing is refused)
    xfail: str = ""   # why the code does not do this yet (a bug in a file the test does not own)
    note: str = ""    # what else the user sees (kept files, warnings...)
    tested_in: str = ""  # "tests/FILE.py::test_name" for a row whose test lives elsewhere
    module: str = ""     # the module of this package that holds the case


#: Every case of the imported case modules (:mod:`.gen_doc` orders them into the rows of docs/bad-input.md).
CASES: list[Case] = []


def case(id, entry, bad, outcome, expect="", *, xfail="", note=""):
    """Register the decorated test function as the case ``id``; its ``c`` fixture is the :class:`Case`."""
    def register(fn):
        fn.case = Case(id, entry, bad, outcome, expect, xfail, note, module=fn.__module__.rsplit(".", 1)[-1])
        CASES.append(fn.case)
        return pytest.mark.xfail(strict=True, reason=xfail)(fn) if xfail else fn
    return register


def elsewhere(id, entry, bad, outcome, expect="", *, test, note=""):
    """A row of the table whose test is ``test`` (``"tests/FILE.py::name"``) in another module.

    `test_table.py` checks that this test exists and
    asserts ``expect``.
    """
    module = sys._getframe(1).f_globals["__name__"].rsplit(".", 1)[-1]
    CASES.append(Case(id, entry, bad, outcome, expect, note=note, tested_in=test, module=module))


# ----------------------------------------------------------------------------- checks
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
