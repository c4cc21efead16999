"""precision="int8" (neuflow.backends.int8), run in a child pytest process.

NNCF's quantization leaves the process in a state in which a later, unrelated test crashed the
whole test run with SIGSEGV (a corrupted dict in the interpreter, seen 3 times in a row at the same
test; the suite passes without these cases). Until that is understood, the INT8 cases run in their
own process, and docs/inference.md tells users to quantize in a process of its own too.
"""

import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("openvino")
pytest.importorskip("nncf")

CASES = Path(__file__).parent / "isolated" / "int8_cases.py"


@pytest.mark.slow
def test_int8_cases_in_their_own_process():
    proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(CASES)],
                          capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-2000:]
    assert " passed" in proc.stdout and "failed" not in proc.stdout
