"""What the weights registry knows of one weight file (:class:`WeightsInfo`), and what the network takes
(:class:`ImageTransform`): the value type of :class:`neuflow.hub.registry.NeuFlowWeights`'s members.

Plain data, no PyTorch at import (the command line lists the registry without it).
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field
from typing import Any, Mapping

from ..core.options import MODEL_VARIANTS, REFINE_METHODS, check_choice, check_int

#: Environment variables: the cache folder, and a mirror replacing every file's base URL.
HOME_ENV, URL_ENV = "NEUFLOW_HOME", "NEUFLOW_WEIGHTS_URL"
#: The Hugging Face Hub's address, and the variable that replaces it (huggingface_hub's own, so a site's
#: Hub mirror serves neuflow too); the file a ``PyTorchModelHubMixin`` model keeps its weights in.
HUB_ENDPOINT, HUB_ENV, HUB_FILE = "https://huggingface.co", "HF_ENDPOINT", "model.safetensors"
_HEX40 = re.compile(r"^[0-9a-f]{40}$")


@dataclass(frozen=True, eq=False)
class WeightsInfo:
    """One named weight file.

    Attributes:
        name: the registry name (``neuflow.load_model(name)``, ``--weights NAME``).
        file_name: the file's name, in the cache, in the package, and on a mirror
            (``$NEUFLOW_WEIGHTS_URL/<file_name>``); unique across the registry.
        base_url: the folder URL the file is downloaded from (``base_url/source_file_name``); None when
            the file ships with the package.
        builder: the architecture the weights are for, a key of :data:`neuflow.models.VARIANTS`
            (``neuflow.get_model(builder, weights=name)``; ``"neuflow_v1"``: :func:`neuflow.neuflow_v1`,
            ``"neuflow_v2"``: :func:`neuflow.neuflow_v2`).
        num_params: the built model's parameter count (``sum(p.numel() for p in model.parameters())``).
        training_data: what the weights were trained on.
        license: the licence of the weights.
        metrics: published accuracy (names in the module docstring).
        metrics_source: where the metrics come from.
        sha256: the file's SHA-256, where known (a fetch always verifies by a strict state-dict load).
        git_blob_sha1: the SHA-1 its source's git repository records for the file, where known
            (``sha1(b"blob <size>\\0" + content)``, as ``git ls-tree`` shows it): a fetch refuses any
            other file (:func:`neuflow.hub.digests.git_blob_sha1`).
        source_file_name: the file's name at ``base_url`` where it differs from ``file_name`` (NeuFlow v2's
            official files have the names of v1's; ``file_name`` keeps them apart here).
        description: one line for ``neuflow weights list``.
        refine: the stage after the network that ``refine="auto"`` (the default of
            :func:`neuflow.estimate_flow`, :class:`neuflow.FlowStream` and ``--refine``) runs with
            these weights: ``"variational"`` (:mod:`neuflow.flow.variational`) or ``"none"``; chosen by
            measurement (``benchmarks/refine_eval.py``), the reason beside each entry.
        refine_passes: the passes of the network's 1/8 refinement these weights run with by default
            (``NeuFlow.forward(..., refine_passes=None)``): the number they were trained or measured
            with (the official model: 1). NeuFlow v1 only.
        hub_repo: the Hugging Face Hub repository that holds the same weights as a ``PyTorchModelHubMixin``
            model (its :data:`HUB_FILE`), where there is one: a second source,
            ``neuflow weights fetch NAME --source hub``, cached as :attr:`hub_file_name`.
        iterations: the iteration counts these weights run with by default, by the name of the
            network's ``forward`` argument, for families whose counts are not ``refine_passes``
            (NeuFlow v2: ``{"iters_s16": 1, "iters_s8": 8}``, the official defaults); the builder
            sets them on the model as its call defaults.

    Compared by identity: each entry is one object, the value of its :class:`NeuFlowWeights` member.
    """

    name: str
    file_name: str
    base_url: str | None
    builder: str
    num_params: int
    training_data: str
    license: str
    metrics: Mapping[str, float] = field(default_factory=dict)
    metrics_source: str = ""
    sha256: str | None = None
    description: str = ""
    refine: str = "none"
    refine_passes: int = 1
    git_blob_sha1: str | None = None
    source_file_name: str | None = None
    iterations: Mapping[str, int] = field(default_factory=dict)
    hub_repo: str | None = None

    def __post_init__(self) -> None:
        check_choice("refine", self.refine, REFINE_METHODS, subject=f"WeightsInfo {self.name}: ")
        check_choice("builder", self.builder, MODEL_VARIANTS, subject=f"WeightsInfo {self.name}: ")
        check_int("num_params", self.num_params, 1, subject=f"WeightsInfo {self.name}: ")
        check_int("refine_passes", self.refine_passes, 1, 8, subject=f"WeightsInfo {self.name}: ")
        for key, value in self.iterations.items():
            check_int(f"iterations[{key!r}]", value, 0, 32, subject=f"WeightsInfo {self.name}: ")
        assert self.git_blob_sha1 is None or _HEX40.match(self.git_blob_sha1), (self.name, self.git_blob_sha1)

    @property
    def meta(self) -> dict[str, Any]:
        """The entry's facts as plain data, as torchvision's ``weights.meta``: parameter count,
        training data, licence, metrics and their source, the stages it runs with by default."""
        return {"num_params": self.num_params, "training_data": self.training_data, "license": self.license,
                "metrics": dict(self.metrics), "metrics_source": self.metrics_source, "refine": self.refine,
                "refine_passes": self.refine_passes, "iterations": dict(self.iterations), "builder": self.builder,
                "description": self.description, "git_blob_sha1": self.git_blob_sha1, "hub_repo": self.hub_repo}

    @property
    def bundled(self) -> bool:
        """True for the file that ships inside the package (never downloaded)."""
        return self.base_url is None

    @property
    def url(self) -> str | None:
        """The download URL: ``$NEUFLOW_WEIGHTS_URL/<file name>`` when that is set, else the source's
        (``base_url/<source file name>``)."""
        if self.bundled:
            return None
        mirror = os.environ.get(URL_ENV)
        if mirror:
            return f"{mirror.rstrip('/')}/{self.file_name}"
        assert self.base_url is not None
        return f"{self.base_url.rstrip('/')}/{self.source_file_name or self.file_name}"


    @property
    def hub_url(self) -> str | None:
        """The file's URL on the Hugging Face Hub (``$HF_ENDPOINT`` in place of huggingface.co when
        set), or None where the entry has no Hub repository."""
        if self.hub_repo is None:
            return None
        endpoint = os.environ.get(HUB_ENV) or HUB_ENDPOINT
        return f"{endpoint.rstrip('/')}/{self.hub_repo}/resolve/main/{HUB_FILE}"

    @property
    def hub_file_name(self) -> str | None:
        """The cached name of the Hub's file (a safetensors file: another file than the ``.pth``)."""
        return None if self.hub_repo is None else f"{self.file_name.rsplit('.', 1)[0]}.safetensors"


class ImageTransform:
    """What the network takes, made from what a camera or a file gives: ``(img0, img1)`` NumPy
    ``uint8 [H, W, 3]`` RGB arrays (or ``[3, H, W]`` tensors, 0..255) -> two float32 tensors
    ``[1, 3, H, W]`` with values 0..255, the input of ``NeuFlow.forward``. The network normalises
    and pads inside, so nothing else is needed (torchvision's ``weights.transforms()``).

    Example:
        >>> import numpy as np
        >>> a = np.zeros((64, 96, 3), np.uint8)
        >>> [t.shape for t in NeuFlowWeights.DEFAULT.transforms()(a, a)]
        [torch.Size([1, 3, 64, 96]), torch.Size([1, 3, 64, 96])]
    """

    def __call__(self, img0: Any, img1: Any) -> tuple[Any, Any]:
        import numpy as np
        import torch

        def one(image: Any) -> Any:
            t = torch.from_numpy(np.ascontiguousarray(image)).permute(2, 0, 1) if isinstance(image, np.ndarray) \
                else torch.as_tensor(image)
            return (t.unsqueeze(0) if t.dim() == 3 else t).float()
        return one(img0), one(img1)

    def __repr__(self) -> str:
        return "ImageTransform(RGB 0..255 -> float32 [1, 3, H, W]; normalised and padded inside the network)"
