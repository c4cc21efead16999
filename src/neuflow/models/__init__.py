"""NeuFlow v1, assembled from its parts: backbone, attention, matching, refinement, upsampler.

The architectures are data (:data:`VARIANTS`); the builders that load weights into them are
:func:`neuflow.neuflow_v1` and :func:`neuflow.get_model` (:mod:`neuflow.builders`).
"""

from .neuflow import (VARIANT_ALIASES, VARIANTS, FrameFeatures, NeuFlow, build_variant, canonical_variant,
                      neuflow_test)
from .padding import Padding

__all__ = ["VARIANTS", "VARIANT_ALIASES", "FrameFeatures", "NeuFlow", "Padding", "build_variant", "canonical_variant",
           "neuflow_test"]
