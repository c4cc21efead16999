"""neuflow: NeuFlow v1 real-time optical flow.

Example:
    >>> import neuflow
    >>> flow = neuflow.estimate_flow(frame0, frame1)   # doctest: +SKIP  (H x W x 3 uint8 -> H x W x 2)
"""

__version__ = "0.1.0"

from .api import FlowStream, estimate_flow
from .checkpoint import load_model
from .errors import CheckpointError, FileFormatError, InputError, MissingFileError, NeuFlowError
from .io import read_flow, read_image, write_flow
from .models import FrameFeatures, NeuFlow, Padding, neuflow_test, neuflow_v1
from .viz import flow_to_color

__all__ = [
    "CheckpointError", "FileFormatError", "FlowStream", "FrameFeatures", "InputError", "MissingFileError", "NeuFlow",
    "NeuFlowError", "Padding", "estimate_flow", "flow_to_color", "load_model", "neuflow_test", "neuflow_v1",
    "read_flow", "read_image", "write_flow",
]
