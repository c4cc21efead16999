import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).parent))  # the tests' own helper modules (reference.py)


@pytest.fixture(autouse=True)
def _threads():
    torch.set_num_threads(1)  # tests use tiny inputs: one thread has the least overhead
    torch.manual_seed(0)
