"""The procedural training-pair generator: layered scenes with exact optical flow.

Modules: :mod:`.scene` (scene building, :func:`generate_pair`, :class:`SyntheticFlowDataset`),
:mod:`.config` (the distributions, as dataclasses), :mod:`.layers` (shapes, motions, photometry),
:mod:`.render` (warping and compositing, occlusion), :mod:`.textures` (procedural textures) and
:mod:`.images` (photograph textures). See docs/data.md for every distribution.
"""

from .scene import (DEFAULT_BACKGROUND_MOTION, DEFAULT_DISPLACEMENT_BINS, SPLITS, CameraConfig, MotionConfig,
                    PhotometricConfig, StereoConfig, SyntheticConfig, SyntheticFlowDataset, generate_pair)

__all__ = ["DEFAULT_BACKGROUND_MOTION", "DEFAULT_DISPLACEMENT_BINS", "CameraConfig", "MotionConfig", "PhotometricConfig",
           "StereoConfig", "SyntheticConfig", "SyntheticFlowDataset", "generate_pair", "SPLITS"]
