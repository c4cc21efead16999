import pytest
import torch

import neuflow

@pytest.fixture(autouse=True)
def _threads():
    torch.set_num_threads(1)  # tests use tiny inputs: one thread has the least overhead
    torch.manual_seed(0)
    neuflow.clear_backend_cache()  # each test starts with no cached models (neuflow.backends.cache)


@pytest.fixture(scope="module")
def model():
    """The tiny NeuFlow variant (same code, small widths), seeded, in eval mode."""
    torch.manual_seed(0)
    return neuflow.neuflow_test().eval()
