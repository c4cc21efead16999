"""NeuFlow v1, assembled from its parts: backbone, attention, matching, refinement, upsampler."""

from .neuflow import VARIANT_ALIASES, VARIANTS, FrameFeatures, NeuFlow, build_variant, neuflow_test, neuflow_v1
from .padding import Padding

__all__ = ["VARIANTS", "VARIANT_ALIASES", "FrameFeatures", "NeuFlow", "Padding", "build_variant", "neuflow_test",
           "neuflow_v1"]
