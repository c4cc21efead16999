"""neuflow: NeuFlow v1 real-time optical flow.

Example:
    >>> import neuflow
    >>> flow = neuflow.estimate_flow(frame0, frame1)   # doctest: +SKIP  (H x W x 3 uint8 -> H x W x 2)

The public names are imported on first use (PEP 562), so that ``import neuflow`` and
``neuflow --version`` do not pay for importing PyTorch (1.5-3 s on a 2-core machine).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from ._version import __version__

from . import _limits

_limits.limit_opencv()  # before anything imports cv2: OpenCV reads its pixel limit once, at import

#: Where each public name lives (module relative to this package).
_PUBLIC = {
    "FlowStream": "api", "estimate_flow": "api", "warm_up": "api",
    "clear_backend_cache": "backends",
    "load_model": "checkpoint",
    "CheckpointError": "errors", "ExportError": "errors", "FileFormatError": "errors", "InputError": "errors",
    "MissingDependencyError": "errors", "MissingFileError": "errors", "NeuFlowError": "errors",
    "OutputError": "errors",
    "read_flow": "io", "read_image": "io", "write_flow": "io",
    "FrameFeatures": "models", "NeuFlow": "models", "Padding": "models", "neuflow_test": "models",
    "neuflow_v1": "models",
    "flow_to_color": "viz",
    "VariationalParams": "variational", "refine_flow": "variational",
}

__all__ = [
    "CheckpointError", "ExportError", "FileFormatError", "FlowStream", "FrameFeatures", "InputError",
    "MissingDependencyError", "MissingFileError", "NeuFlow", "NeuFlowError", "OutputError", "Padding", "__version__",
    "estimate_flow", "flow_to_color", "load_model", "neuflow_test", "neuflow_v1", "read_flow", "read_image",
    "warm_up", "write_flow", "clear_backend_cache", "VariationalParams", "refine_flow",
]

if TYPE_CHECKING:  # what the lazy names are, for type checkers and editors
    from .api import FlowStream, estimate_flow, warm_up
    from .backends import clear_backend_cache
    from .checkpoint import load_model
    from .errors import (CheckpointError, ExportError, FileFormatError, InputError, MissingDependencyError,
                         MissingFileError, NeuFlowError, OutputError)
    from .io import read_flow, read_image, write_flow
    from .models import FrameFeatures, NeuFlow, Padding, neuflow_test, neuflow_v1
    from .variational import VariationalParams, refine_flow
    from .viz import flow_to_color


def __getattr__(name: str) -> Any:
    module = _PUBLIC.get(name)
    if module is None:
        if not name.startswith("_"):  # a submodule, as before the names were lazy: neuflow.viz, neuflow.bench
            try:
                return importlib.import_module(f".{name}", __name__)
            except ModuleNotFoundError as exc:
                if exc.name != f"{__name__}.{name}":
                    raise
        raise AttributeError(f"module 'neuflow' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value  # looked up once
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_PUBLIC))
