"""neuflow: NeuFlow v1 real-time optical flow."""

__version__ = "0.1.0"

from .errors import CheckpointError, FileFormatError, InputError, MissingFileError, NeuFlowError
from .models import FrameFeatures, NeuFlow, Padding, neuflow_test, neuflow_v1

__all__ = [
    "CheckpointError", "FileFormatError", "FrameFeatures", "InputError", "MissingFileError", "NeuFlow",
    "NeuFlowError", "Padding", "neuflow_test", "neuflow_v1",
]
