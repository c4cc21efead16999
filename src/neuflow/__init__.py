"""neuflow: NeuFlow v1 real-time optical flow.

Example:
    >>> import neuflow
    >>> flow = neuflow.estimate_flow(frame0, frame1)   # doctest: +SKIP  (H x W x 3 uint8 -> H x W x 2)
"""

from ._version import __version__

from . import _limits

_limits.limit_opencv()  # before anything imports cv2: OpenCV reads its pixel limit once, at import

from .api import FlowStream, estimate_flow, warm_up
from .backends import clear_backend_cache
from .checkpoint import load_model
from .errors import (CheckpointError, ExportError, FileFormatError, InputError, MissingDependencyError,
                     MissingFileError, NeuFlowError, OutputError)
from .io import read_flow, read_image, write_flow
from .models import FrameFeatures, NeuFlow, Padding, neuflow_test, neuflow_v1
from .viz import flow_to_color

__all__ = [
    "CheckpointError", "ExportError", "FileFormatError", "FlowStream", "FrameFeatures", "InputError",
    "MissingDependencyError", "MissingFileError", "NeuFlow", "NeuFlowError", "OutputError", "Padding", "__version__",
    "estimate_flow", "flow_to_color", "load_model", "neuflow_test", "neuflow_v1", "read_flow", "read_image",
    "warm_up", "write_flow", "clear_backend_cache",
]
