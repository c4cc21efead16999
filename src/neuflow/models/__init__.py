"""NeuFlow v1, assembled from its parts: backbone, attention, matching, refinement, upsampler."""

from .neuflow import FrameFeatures, NeuFlow, neuflow_test, neuflow_v1
from .padding import Padding

__all__ = ["FrameFeatures", "NeuFlow", "Padding", "neuflow_test", "neuflow_v1"]
