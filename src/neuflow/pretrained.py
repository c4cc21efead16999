"""Named weights: a registry of the NeuFlow v1 weight files, their cache, and name -> path resolution.

Weights are data (:class:`WeightsInfo`): each entry names a file, where it comes from, what it was
trained on, its licence and the published metrics. ``neuflow weights list | fetch NAME | path NAME``
is the command line over this module.

Metric names of :attr:`WeightsInfo.metrics` (EPE in pixels, Fl-all in percent, as
:mod:`neuflow.metrics` defines them): ``<dataset>/<split or pass>/epe`` and ``kitti2015/train/fl_all``.
The official numbers are the NeuFlow v1 paper's (Zhang et al. 2024, tables I and IV; full
resolution, evaluated on training splits except FlyingThings3D's test split).

Nothing here downloads unless asked: :func:`resolve_weights` with ``download=True``, or
:func:`fetch_weights` (``neuflow weights fetch NAME``). Files are cached in :func:`weights_dir`:
``$NEUFLOW_HOME/weights``, by default ``~/.cache/neuflow/weights`` (``$XDG_CACHE_HOME`` honoured).
``$NEUFLOW_WEIGHTS_URL`` replaces the base URL of every file: ``$NEUFLOW_WEIGHTS_URL/<file name>``
(a mirror, for sites without GitHub access; ``file://`` URLs work too).

Example:
    >>> from neuflow.pretrained import resolve_weights
    >>> resolve_weights("synthetic").name                    # bundled with the package
    'neuflow_synthetic_v1.pt'
    >>> import neuflow                                    # fetches once (15 MB), then reads the cache:
    >>> model = neuflow.load_model("things", download=True)  # doctest: +SKIP
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Mapping

from .errors import CheckpointError, DownloadError, InputError, MissingFileError
from .options import REFINE_METHODS

#: Where the official v1 repository keeps its weight files (its root, branch main).
OFFICIAL_BASE_URL = "https://github.com/neufieldrobotics/NeuFlow/raw/main"
#: Environment variables: the cache folder, and a mirror replacing every file's base URL.
HOME_ENV, URL_ENV = "NEUFLOW_HOME", "NEUFLOW_WEIGHTS_URL"


@dataclass(frozen=True)
class WeightsInfo:
    """One named weight file.

    Attributes:
        name: the registry name (``neuflow.load_model(name)``, ``--weights NAME``).
        file_name: the file's name, in the cache or in the package.
        base_url: the folder URL the file is downloaded from (``base_url/file_name``); None when
            the file ships with the package.
        training_data: what the weights were trained on.
        license: the licence of the weights.
        metrics: published accuracy (names in the module docstring).
        metrics_source: where the metrics come from.
        sha256: the file's SHA-256, where known (a fetch always verifies by a strict state-dict load).
        description: one line for ``neuflow weights list``.
        refine: the stage after the network that ``refine="auto"`` (the default of
            :func:`neuflow.estimate_flow`, :class:`neuflow.FlowStream` and ``--refine``) runs with
            these weights: ``"variational"`` (:mod:`neuflow.variational`) or ``"none"``; chosen by
            measurement (``benchmarks/refine_eval.py``), the reason beside each entry.
    """

    name: str
    file_name: str
    base_url: str | None
    training_data: str
    license: str
    metrics: Mapping[str, float] = field(default_factory=dict)
    metrics_source: str = ""
    sha256: str | None = None
    description: str = ""
    refine: str = "none"

    def __post_init__(self) -> None:
        if self.refine not in REFINE_METHODS:
            raise InputError(f"WeightsInfo {self.name} refine must be one of {', '.join(REFINE_METHODS)}, "
                             f"got {self.refine!r}")

    @property
    def bundled(self) -> bool:
        """True for the file that ships inside the package (never downloaded)."""
        return self.base_url is None

    @property
    def url(self) -> str | None:
        """The download URL: ``$NEUFLOW_WEIGHTS_URL/<file name>`` when that is set, else the source's."""
        if self.bundled:
            return None
        base = os.environ.get(URL_ENV) or self.base_url
        return f"{base.rstrip('/')}/{self.file_name}"


_PAPER = "NeuFlow v1 paper (Zhang et al. 2024, arXiv:2403.10425)"
#: The registry, in listing order.
WEIGHTS: dict[str, WeightsInfo] = {w.name: w for w in (
    WeightsInfo(
        name="things", file_name="neuflow_things.pth", base_url=OFFICIAL_BASE_URL,
        training_data="FlyingChairs then FlyingThings3D (C+T)", license="Apache-2.0 (official NeuFlow repository)",
        metrics={"things/test_clean/epe": 3.846, "things/test_final/epe": 3.828, "sintel/train_clean/epe": 1.66,
                 "sintel/train_final/epe": 3.126, "kitti2015/train/epe": 12.4, "kitti2015/train/fl_all": 32.5},
        metrics_source=_PAPER + ", table I", description="official v1 weights, C+T: for generalisation",
        # refine: not measured (the file cannot be fetched offline). "none" by reasoning: trained on
        # FlyingThings3D with sub-pixel supervision, these weights lack less of what the stage adds, and
        # its brightness/gradient constancy fails where they are strong (motion blur, fog, occlusion
        # edges); "none" also keeps the published metrics, which are the network's alone. Measure
        # with benchmarks/refine_eval.py --weights things once fetched.
        refine="none"),
    WeightsInfo(
        name="sintel", file_name="neuflow_sintel.pth", base_url=OFFICIAL_BASE_URL,
        training_data="C+T, then a mix of Sintel, KITTI 2015, HD1K and FlyingThings3D",
        license="Apache-2.0 (official NeuFlow repository)",
        metrics={"things/test_clean/epe": 4.044, "things/test_final/epe": 4.025, "sintel/train_clean/epe": 0.987,
                 "sintel/train_final/epe": 1.294},
        metrics_source=_PAPER + ", table IV (Sintel numbers on data it was trained on)",
        description="official v1 weights fine-tuned on mixed data: for Sintel-like footage",
        refine="none"),  # not measured; the reasons given for "things" hold the more after fine-tuning
    WeightsInfo(
        name="synthetic", file_name="neuflow_synthetic_v1.pt", base_url=None,
        training_data="procedurally generated scenes only (neuflow.data.synthetic)",
        license="Apache-2.0 (this project)",
        metrics={"motorcycle/full/epe": 3.05, "motorcycle/half/epe": 2.45, "rigid/epe": 1.08,
                 "synthetic/val/epe": 11.05},
        metrics_source="measured by this project (docs/model_card.md)",
        description="bundled default, trained by this project; far less accurate than the official weights",
        # refine: measured (docs/model_card.md): the stage wins on Motorcycle full and half size, the
        # synthetic held-out split and the easy rigid split (benchmarks/refine_eval.py)
        refine="variational"),
)}
#: The weights ``load_model(None)`` uses.
DEFAULT_WEIGHTS = "synthetic"
#: Most bytes a fetch downloads (a NeuFlow v1 file is about 15 MB): a server that sends more is cut off.
MAX_DOWNLOAD_BYTES = 64 << 20
#: Most seconds a whole fetch may take (each wait for the server is bounded by ``timeout`` as well).
FETCH_DEADLINE = 900.0


def list_weights() -> list[str]:
    """Registry names, in listing order (``['things', 'sintel', 'synthetic']``)."""
    return list(WEIGHTS)


def weights_info(name: str) -> WeightsInfo:
    """The registry entry called ``name`` (case-insensitive).

    Raises:
        InputError: no such entry; the message lists the names.
    """
    info = WEIGHTS.get(str(name).lower()) if isinstance(name, str) else None
    if info is None:
        raise InputError(f"unknown weights name {name!r}; known names: {', '.join(WEIGHTS)} (neuflow weights list)")
    return info


def registry_name(weights: str | os.PathLike | None) -> str | None:
    """The registry entry a weights argument stands for, or None for weights the registry does not know.

    None is the default weights; a registry name is itself (unless a file of that spelling
    exists); a path is the entry whose file (bundled, or fetched into the cache) it is.

    Example:
        >>> registry_name(None), registry_name("Things"), registry_name("my_run/best.pt")
        ('synthetic', 'things', None)
    """
    if weights is None:
        return DEFAULT_WEIGHTS
    if isinstance(weights, str) and weights.lower() in WEIGHTS and not Path(weights).is_file():
        return weights.lower()
    if not isinstance(weights, (str, os.PathLike)):
        return None
    path = Path(weights)
    for name in WEIGHTS:
        known = weights_path(name)
        try:
            if known.is_file() and path.is_file() and os.path.samefile(path, known):
                return name
        except OSError:
            continue
    return None


def default_refine(name: str | None) -> str:
    """What ``refine="auto"`` means for the registry entry ``name`` (e.g. a model's
    ``weights_name``, set by :func:`neuflow.load_model`): its :attr:`WeightsInfo.refine`, and
    ``"none"`` for None or a name the registry does not know."""
    info = WEIGHTS.get(name) if isinstance(name, str) else None
    return info.refine if info is not None else "none"


def neuflow_home() -> Path:
    """``$NEUFLOW_HOME``, else ``$XDG_CACHE_HOME/neuflow``, else ``~/.cache/neuflow``."""
    home = os.environ.get(HOME_ENV)
    if home:
        return Path(home).expanduser()
    cache = os.environ.get("XDG_CACHE_HOME") or os.path.join("~", ".cache")
    return Path(cache).expanduser() / "neuflow"


def weights_dir() -> Path:
    """The folder fetched weight files are kept in: ``neuflow_home() / 'weights'``."""
    return neuflow_home() / "weights"


def weights_path(name: str) -> Path:
    """Where the file of ``name`` is (bundled) or would be once fetched (cache); it may not exist yet."""
    info = weights_info(name)
    if info.bundled:
        return Path(str(resources.files("neuflow") / "weights" / info.file_name))
    return weights_dir() / info.file_name


def is_available(name: str) -> bool:
    """True when ``name``'s file is on disk (bundled, or fetched earlier)."""
    return weights_path(name).is_file()


def fetch_command(name: str) -> str:
    return f"neuflow weights fetch {weights_info(name).name}"


def resolve_weights(weights: str | os.PathLike | None, *, download: bool = False,
                    progress: bool = True) -> Path:
    """The file behind a weights argument: a path, a registry name, or None (the default weights).

    Every loader calls this (:func:`neuflow.checkpoint.read_checkpoint`, hence ``load_model``,
    ``estimate_flow(weights=...)``, ``FlowStream``, every ``--weights`` and ``--init``), so a name
    works wherever a path does. An existing file wins over a registry name of the same spelling.

    Args:
        weights: a checkpoint path; ``"things"``, ``"sintel"`` or ``"synthetic"``; or None for
            :data:`DEFAULT_WEIGHTS`.
        download: fetch a registry file that is not in the cache yet (else raise).
        progress: show a progress bar while downloading.

    Returns:
        the path (for a path argument: the path as given, whether or not it exists).

    Raises:
        MissingFileError: a registry name whose file is not fetched yet (the message names the
            fetch command), or the bundled file is missing from this install.
    """
    if weights is None:
        name = DEFAULT_WEIGHTS
    elif isinstance(weights, str) and weights.lower() in WEIGHTS and not Path(weights).is_file():
        name = weights
    elif isinstance(weights, (str, os.PathLike)):
        path = Path(weights)
        if isinstance(weights, str) and not path.exists() and path.name == weights and not path.suffix:
            raise MissingFileError(f"checkpoint not found: {weights} (neither a file nor a weights name: "
                                   f"{', '.join(WEIGHTS)}; see neuflow weights list)")
        return path
    else:
        raise InputError(f"weights must be a path or a name ({', '.join(WEIGHTS)}), got {type(weights).__name__}")
    info = weights_info(name)
    path = weights_path(info.name)
    if path.is_file():
        return path
    if info.bundled:
        raise MissingFileError(f"this install has no bundled '{info.name}' weights ({path} is missing); pass a "
                               "checkpoint path (--weights PATH on the command line)")
    if download:
        return fetch_weights(info.name, progress=progress)
    raise MissingFileError(f"weights '{info.name}' are not downloaded yet: run `{fetch_command(info.name)}` "
                           f"(saves {info.file_name} from {info.url} into {path.parent}), or load it with "
                           f"neuflow.load_model({info.name!r}, download=True)")


def fetch_weights(name: str, *, force: bool = False, progress: bool = True, timeout: float = 60.0,
                  deadline: float = FETCH_DEADLINE) -> Path:
    """Download the registry file ``name`` into the cache (once) and return its path.

    The download goes to a temporary file next to its destination and is renamed into place
    only after every check has passed: at most :data:`MAX_DOWNLOAD_BYTES`, the byte count the
    server announced, the SHA-256 where the registry knows it, and the checks of every loader (the
    zip's declared sizes before ``torch.load(weights_only=True)``, tensors only, finite weights)
    followed by a strict load of the state dict into a NeuFlow v1. On any failure (HTTP error,
    truncated or wrong file, too slow, Ctrl-C) nothing is left behind. A file already cached is
    checked the same way (without downloading): a broken one is reported with the ``--force`` fix.

    Args:
        name: a registry name (the bundled ``synthetic`` is returned as is).
        force: download again even if the file is cached.
        progress: show a progress bar (stderr).
        timeout: seconds to wait for the server on each read.
        deadline: seconds the whole download may take.

    Raises:
        DownloadError: the file cannot be downloaded or is not the expected NeuFlow v1 weights, or
            the cached file is not usable.
    """
    from ._download import download_verified
    from ._fileio import sweep_leftovers

    info = weights_info(name)
    path = weights_path(info.name)
    if info.bundled:
        return resolve_weights(info.name)
    sweep_leftovers(path.parent)  # temporary files of a killed fetch
    if path.is_file() and not force:
        try:
            _verify_weights(path)
        except CheckpointError as exc:
            raise DownloadError(f"the cached file is not usable: {exc}; download it again with "
                                f"`{fetch_command(info.name)} --force`") from exc
        return path
    assert info.url is not None
    download_verified(info.url, path, sha256=info.sha256, verify=_verify_weights, progress=progress,
                      timeout=timeout, deadline=deadline, max_bytes=MAX_DOWNLOAD_BYTES,
                      hint=f"set {URL_ENV} to a mirror, or download {info.file_name} yourself and pass its path")
    return path


def _verify_weights(path: Path) -> None:
    """Raise CheckpointError unless ``path`` holds an official-layout state dict (``{'model': ...}`` or
    bare) that passes every loader's checks and loads strictly into a NeuFlow v1 (read with
    ``weights_only=True``)."""
    import torch

    from ._torchfile import check_archive, check_state
    from .models import NeuFlow

    check_archive(path)
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for corrupt/foreign files
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0].split(". ")[0]
        raise CheckpointError(f"{path} is not a readable PyTorch checkpoint: {first[:200]}") from exc
    state = obj.get("model", obj) if isinstance(obj, Mapping) else None
    if not isinstance(state, Mapping) or not state or not all(isinstance(v, torch.Tensor) for v in state.values()):
        keys = ", ".join(sorted(map(str, obj))[:6]) if isinstance(obj, Mapping) else type(obj).__name__
        raise CheckpointError(f"{path} has no state dict (expected {{'model': state_dict}}, the official layout; "
                              f"found {keys})")
    check_state(state, path)
    try:
        NeuFlow().load_state_dict(official_keys(state), strict=True)
    except RuntimeError as exc:
        detail = " ".join(line.strip() for line in str(exc).splitlines()[1:])[:300]
        raise CheckpointError(f"{path} does not match the NeuFlow v1 architecture: {detail}") from exc


# ----------------------------------------------------------------------------- state-dict key conventions
#: The official v1 top-level modules; keys under other first components carry a wrapper prefix.
OFFICIAL_MODULES = ("backbone", "cross_attn_s16", "flow_attn_s16", "merge_s8", "refine_s8", "conv_s8", "upsample_s1")


def official_keys(state: Mapping[str, Any]) -> dict[str, Any]:
    """Map the key layouts of other tools onto the official v1 names (the values are not touched).

    * ``DistributedDataParallel`` (``module.``), ``torch.compile`` (``_orig_mod.``) and
      Lightning modules that hold the network as an attribute (``model.``, ``net.``...): prefixes
      shared by every key are removed when official module names follow them (other keys are
      left as they are, for the strict load to report).
    * ptlflow's NeuFlow port names its modules and parameters as the official code
      (``backbone.block1_1.conv1.weight``, ``cross_attn_s16.layers.0.q_proj.weight``...); its
      Lightning checkpoints keep them under ``state_dict``, which
      :func:`neuflow.checkpoint.read_checkpoint` unwraps, so after this prefix rule they load as they are.

    Example:
        >>> list(official_keys({"model.module.conv_s8.conv1.weight": 0}))
        ['conv_s8.conv1.weight']
    """
    keys = {str(k): v for k, v in state.items()}
    stripped = keys
    for _ in range(4):
        heads = {k.split(".", 1)[0] for k in stripped}
        if len(heads) != 1 or not all("." in k for k in stripped) or heads <= set(OFFICIAL_MODULES):
            break
        head = next(iter(heads))
        stripped = {k[len(head) + 1:]: v for k, v in stripped.items()}
        if any(k.split(".", 1)[0] in OFFICIAL_MODULES for k in stripped):
            return stripped
    return keys  # no wrapper prefix in front of official names: left for the strict load to report
