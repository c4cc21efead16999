"""Named weights: a registry of the NeuFlow v1 and v2 weight files, their cache, and name -> path resolution.

Weights are data (:class:`WeightsInfo`): each entry names a file, where it comes from, the builder
it is for and its parameter count, what it was trained on, its licence, the published metrics
and its default ``refine``. :class:`NeuFlowWeights` is the registry as an enum (``DEFAULT``
included). ``neuflow weights list | fetch NAME | path NAME`` is the command line over this module.

Weights flow one way: this module turns a name into a path (:func:`resolve`, once per load);
:mod:`neuflow.hub.checkpoint` reads and checks the file (a fetch verifies a download with its
:func:`~neuflow.hub.checkpoint.load_file`); :mod:`neuflow.hub.builders` builds the model.

Metric names of :attr:`WeightsInfo.metrics` (EPE in pixels, Fl-all in percent, as
:mod:`neuflow.flow.metrics` defines them): ``<dataset>/<split or pass>/epe`` and ``kitti2015/train/fl_all``
for the network alone; ``<dataset>/<split>/epe_variational`` with the variational stage after it (the
default path of weights whose ``refine`` is ``"variational"``). ``motorcycle/demo`` is ``neuflow demo``'s
bundled 320x216 pair; ``motorcycle/full`` and ``/half`` the 741x500 pair and its half size.
The official v1 numbers are the NeuFlow v1 paper's (Zhang et al. 2024, tables I and IV; full
resolution, evaluated on training splits except FlyingThings3D's test split); v2's, where the entry
has any, are named by its ``metrics_source``.

Nothing here downloads unless asked: :func:`resolve_weights` with ``download=True``, or
:func:`fetch_weights` (``neuflow weights fetch NAME``). Files are cached in :func:`weights_dir`:
``$NEUFLOW_HOME/weights``, by default ``~/.cache/neuflow/weights`` (``$XDG_CACHE_HOME`` honoured).
``$NEUFLOW_WEIGHTS_URL`` replaces the base URL of every file: ``$NEUFLOW_WEIGHTS_URL/<file name>``
(a mirror, for sites without GitHub access; ``file://`` URLs work too). Entries with a ``hub_repo``
(``v2_mixed``) can also be fetched from the Hugging Face Hub (``fetch_weights(name, source="hub")``,
``$HF_ENDPOINT`` honoured): a safetensors file, cached beside the source's under its own name.

Example:
    >>> from neuflow.hub.registry import NeuFlowWeights, resolve_weights
    >>> resolve_weights("synthetic").name                    # bundled with the package
    'neuflow_synthetic_v1.pt'
    >>> NeuFlowWeights.DEFAULT is NeuFlowWeights.SYNTHETIC, NeuFlowWeights.THINGS.info.num_params
    (True, 3847042)
    >>> import neuflow                                    # fetches once (15 MB), then reads the cache:
    >>> model = neuflow.load_model("things", download=True)  # doctest: +SKIP
"""

from __future__ import annotations

import os
from enum import Enum
from importlib import resources
from pathlib import Path
from typing import Any, NamedTuple, Union

from . import digests
from ..core.errors import CheckpointError, DownloadError, InputError, MissingFileError
from ..core.options import MODEL_VARIANTS, check_choice
from .weights_info import HOME_ENV, HUB_ENV, URL_ENV, ImageTransform, WeightsInfo

#: Where the official v1 repository keeps its weight files (its root, branch main).
OFFICIAL_BASE_URL = "https://github.com/neufieldrobotics/NeuFlow/raw/main"
#: Where the official v2 repository keeps its weight files (its root, branch main).
OFFICIAL_V2_BASE_URL = "https://github.com/neufieldrobotics/NeuFlow_v2/raw/main"

_PAPER = "NeuFlow v1 paper (Zhang et al. 2024, arXiv:2403.10425)"


class NeuFlowWeights(Enum):
    """The weights registry, in the torchvision style: each member's value *is* its
    :class:`WeightsInfo` (file, builder, parameter count, metrics, ``refine``, ``refine_passes``),
    so ``neuflow_v1(weights=NeuFlowWeights.THINGS)`` and ``NeuFlowWeights.THINGS.value.metrics``
    read the same facts. ``NeuFlowWeights("things")`` looks a member up by its registry name
    (case-insensitive). ``DEFAULT`` is another name of the member :data:`DEFAULT_WEIGHTS` names.
    Metric names are those of the module docstring (EPE in pixels, Fl-all in percent, as
    :mod:`neuflow.flow.metrics` defines them).

    Example:
        >>> NeuFlowWeights.THINGS.value.metrics["sintel/train_clean/epe"]
        1.66
        >>> NeuFlowWeights.DEFAULT is NeuFlowWeights("Synthetic"), NeuFlowWeights.DEFAULT.meta["refine_passes"]
        (True, 2)
    """

    THINGS = WeightsInfo(
        name="things", file_name="neuflow_things.pth", base_url=OFFICIAL_BASE_URL, builder="neuflow_v1",
        num_params=3_847_042,
        # git blob SHA-1 of neuflow_things.pth in the official tree (commit 1881c3c, 2024-08-21)
        git_blob_sha1="0824e4ca29d905ffb72565f8361c648bf1f5ca00",
        training_data="FlyingChairs then FlyingThings3D (C+T)", license="Apache-2.0 (official NeuFlow repository)",
        metrics={"things/test_clean/epe": 3.846, "things/test_final/epe": 3.828, "sintel/train_clean/epe": 1.66,
                 "sintel/train_final/epe": 3.126, "kitti2015/train/epe": 12.4, "kitti2015/train/fl_all": 32.5},
        metrics_source=_PAPER + ", table I", description="official v1 weights, C+T: for generalisation",
        # refine: not measured (the file cannot be fetched offline). "none" by reasoning: trained on
        # FlyingThings3D with sub-pixel supervision, these weights lack less of what the stage adds, and
        # its brightness/gradient constancy fails where they are strong (motion blur, fog, occlusion
        # edges); "none" also keeps the published metrics, which are the network's alone. Measure
        # with benchmarks/refine_eval.py --weights things once fetched.
        refine="none")
    SINTEL = WeightsInfo(
        name="sintel", file_name="neuflow_sintel.pth", base_url=OFFICIAL_BASE_URL, builder="neuflow_v1",
        num_params=3_847_042,
        # git blob SHA-1 of neuflow_sintel.pth in the official tree (commit 1881c3c, 2024-08-21)
        git_blob_sha1="bcdc96c6c40a9ad0005dbed3bc742f8632119510",
        training_data="C+T, then a mix of Sintel, KITTI 2015, HD1K and FlyingThings3D",
        license="Apache-2.0 (official NeuFlow repository)",
        metrics={"things/test_clean/epe": 4.044, "things/test_final/epe": 4.025, "sintel/train_clean/epe": 0.987,
                 "sintel/train_final/epe": 1.294},
        metrics_source=_PAPER + ", table IV (Sintel numbers on data it was trained on)",
        description="official v1 weights fine-tuned on mixed data: for Sintel-like footage",
        refine="none")  # not measured; the reasons given for "things" hold the more after fine-tuning
    SYNTHETIC = WeightsInfo(
        name="synthetic", file_name="neuflow_synthetic_v1.pt", base_url=None, builder="neuflow_v1",
        num_params=3_847_042, sha256="e80b6a2c640bfd21661199a650d3777dede11559efb13c88a79cea81664673b7",
        training_data="procedurally generated scenes (neuflow.data.synthetic) and photographs moved by known "
                      "homographies (neuflow.data.rigid); no benchmark data",
        license="Apache-2.0 (this project)",
        # benchmarks/results/refine_synthetic_v1_phase8.json (benchmarks/refine_eval.py) to 2 decimals, and
        # `neuflow demo`'s two lines (the demo pair); tests/test_docs.py checks both, and every figure the
        # README and docs quote for these weights against these
        metrics={"motorcycle/full/epe": 2.75, "motorcycle/half/epe": 2.27, "rigid/epe": 0.74,
                 "synthetic/val/epe": 10.23, "motorcycle/full/epe_variational": 2.29,
                 "motorcycle/half/epe_variational": 1.39, "rigid/epe_variational": 0.21,
                 "synthetic/val/epe_variational": 9.69, "motorcycle/demo/epe": 2.30,
                 "motorcycle/demo/epe_variational": 1.38},
        metrics_source="measured by this project (docs/model_card.md, "
                       "benchmarks/results/refine_synthetic_v1_phase8.json)",
        description="bundled default, trained by this project on a CPU; with the variational stage "
                    "(refine='auto') better than OpenCV DIS-medium on the pairs measured",
        # refine: measured (docs/model_card.md): the stage wins on Motorcycle full and half size, the
        # synthetic held-out split and the easy rigid split (benchmarks/refine_eval.py)
        refine="variational",
        # refine_passes: trained with one pass of the 1/8 refinement, exported and measured with two
        # (docs/model_card.md: the second pass brings most of the gain)
        refine_passes=2)
    # NeuFlow v2 (Zhang, Gupta, Jiang and Singh 2024): the official files, named like v1's upstream; their
    # digests are the git blob SHA-1s of github.com/neufieldrobotics/NeuFlow_v2's tree (main)
    V2_THINGS = WeightsInfo(
        name="v2_things", file_name="neuflow_v2_things.pth", source_file_name="neuflow_things.pth",
        base_url=OFFICIAL_V2_BASE_URL, builder="neuflow_v2", num_params=9_029_536,
        git_blob_sha1="a1cff3c49d80fc1dde3c655119c0e23898a1b0f6",
        training_data="FlyingThings3D clean and final passes (the official train.py 'things' stage)",
        license="Apache-2.0 (official NeuFlow v2 repository)",
        metrics={"sintel/train_clean/epe": 1.24, "sintel/train_final/epe": 2.67, "kitti2015/train/epe": 4.33,
                 "kitti2015/train/fl_all": 15.3},
        metrics_source="C+T results as reported for NeuFlow v2 in issue 31 (ptlflow's evaluation; "
                       "docs landscape, table 3.1)",
        description="official v2 weights, C+T: for generalisation (about 3x v1's compute)",
        refine="none", iterations={"iters_s16": 1, "iters_s8": 8})  # refine: not measured, v1's reasons
    V2_SINTEL = WeightsInfo(
        name="v2_sintel", file_name="neuflow_v2_sintel.pth", source_file_name="neuflow_sintel.pth",
        base_url=OFFICIAL_V2_BASE_URL, builder="neuflow_v2", num_params=9_029_536,
        git_blob_sha1="36a2f3a2a7d9896237655c459fc845096100c92e",
        training_data="the official train.py 'sintel' stage: Sintel clean and final, KITTI 2015, HD1K and "
                      "FlyingThings3D clean", license="Apache-2.0 (official NeuFlow v2 repository)",
        metrics={}, metrics_source="none published for this file in a form this project has checked",
        description="official v2 weights fine-tuned on mixed benchmark data: for Sintel-like footage",
        refine="none", iterations={"iters_s16": 1, "iters_s8": 8})
    V2_MIXED = WeightsInfo(
        name="v2_mixed", file_name="neuflow_v2_mixed.pth", source_file_name="neuflow_mixed.pth",
        base_url=OFFICIAL_V2_BASE_URL, builder="neuflow_v2", num_params=9_029_536,
        git_blob_sha1="2152e111910de87297af42923d6ed679958b713d",
        training_data="several datasets, not listed upstream (NeuFlow_v2#4 asks); the official README's "
                      "inference example", license="Apache-2.0 (official NeuFlow v2 repository)",
        metrics={}, metrics_source="none published for this file in a form this project has checked",
        description="official v2 weights trained on multiple datasets: the official demo's choice",
        refine="none", iterations={"iters_s16": 1, "iters_s8": 8},
        hub_repo="Study-is-happy/neuflow-v2")  # the official README: infer_hf.py loads neuflow_mixed.pth from the Hub
    DEFAULT = SYNTHETIC

    @classmethod
    def _missing_(cls, value: object) -> "NeuFlowWeights | None":
        if isinstance(value, str):
            for member in cls:
                if member.value.name == value.lower():
                    return member
        return None

    @property
    def meta(self) -> dict[str, Any]:
        """The entry's facts as plain data (:attr:`WeightsInfo.meta`)."""
        return self.value.meta

    @property
    def url(self) -> str | None:
        """Where the file is downloaded from (:attr:`WeightsInfo.url`); None for the bundled file."""
        return self.value.url

    def transforms(self) -> "ImageTransform":
        """What the network expects of its input, as a callable that makes it (torchvision's
        ``weights.transforms()``): see :class:`ImageTransform`."""
        return ImageTransform()


#: The registry by name, in listing order: derived from :class:`NeuFlowWeights` (the one place entries are written).
WEIGHTS: dict[str, WeightsInfo] = {m.value.name: m.value for m in NeuFlowWeights}
#: The weights ``load_model(None)`` uses (``NeuFlowWeights.DEFAULT``): the one place the default is named.
DEFAULT_WEIGHTS = "synthetic"
#: Most bytes a fetch downloads (a NeuFlow v1 file is about 15 MB): a server that sends more is cut off.
MAX_DOWNLOAD_BYTES = 64 << 20
#: Most seconds a whole fetch may take (each wait for the server is bounded by ``timeout`` as well).
FETCH_DEADLINE = 900.0


#: What the weights arguments take: a registry name, a member of :class:`NeuFlowWeights`, a path, or None.
WeightsArg = Union[str, NeuFlowWeights, os.PathLike, None]


class ResolvedWeights(NamedTuple):
    """What :func:`resolve` makes of a weights argument: the file, and the registry entry it is (or None)."""

    path: Path
    info: WeightsInfo | None

    @property
    def name(self) -> str | None:
        """The registry name of :attr:`info`, None for a file the registry does not know."""
        return None if self.info is None else self.info.name


def list_weights(model: str | None = None) -> list[str]:
    """Registry names, in listing order (``['things', 'sintel', 'synthetic']``); with ``model``, only
    those whose :attr:`WeightsInfo.builder` is that variant.

    Example:
        >>> list_weights("neuflow_test")
        []
    """
    if model is not None:
        check_choice("model", model, MODEL_VARIANTS)
    return [name for name, info in WEIGHTS.items() if model is None or info.builder == model]


def weights_info(name: str | NeuFlowWeights | WeightsInfo) -> WeightsInfo:
    """The registry entry called ``name`` (case-insensitive), of a :class:`NeuFlowWeights` member, or
    the entry itself.

    Raises:
        InputError: no such entry; the message lists the names.
    """
    if isinstance(name, WeightsInfo):
        return name
    if isinstance(name, NeuFlowWeights):
        return name.value
    info = WEIGHTS.get(str(name).lower()) if isinstance(name, str) else None
    if info is None:
        raise InputError(f"unknown weights name {name!r}; known names: {', '.join(WEIGHTS)} (neuflow weights list)")
    return info


def _entry_of_file(path: Path) -> WeightsInfo | None:
    """The registry entry whose file (bundled, or fetched into the cache) ``path`` is, or None."""
    for info in WEIGHTS.values():
        known = weights_path(info)
        try:
            if known.is_file() and path.is_file() and os.path.samefile(path, known):
                return info
        except OSError:
            continue
    return None


def _registry_spelling(weights: object) -> WeightsInfo | None:
    """The entry a name argument spells (a member, or a name with no file of that spelling), else None."""
    if isinstance(weights, NeuFlowWeights):
        return weights.value
    if isinstance(weights, str) and weights.lower() in WEIGHTS and not Path(weights).is_file():
        return WEIGHTS[weights.lower()]
    return None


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


#: Where :func:`fetch_weights` downloads from: the file's source repository (``base_url``, or
#: ``$NEUFLOW_WEIGHTS_URL``), or the Hugging Face Hub for the entries that have a ``hub_repo``.
FETCH_SOURCES = ("github", "hub")


def weights_path(name: str | NeuFlowWeights | WeightsInfo) -> Path:
    """Where the file of ``name`` is (bundled) or would be once fetched (cache); it may not exist yet.
    The source's file wins; the Hub's (:attr:`WeightsInfo.hub_file_name`) where only it is cached."""
    info = name if isinstance(name, WeightsInfo) else weights_info(name)
    if info.bundled:
        return Path(str(resources.files("neuflow") / "weights" / info.file_name))
    path = weights_dir() / info.file_name
    if not path.is_file() and info.hub_file_name and (weights_dir() / info.hub_file_name).is_file():
        return weights_dir() / info.hub_file_name
    return path


def default_weights_path() -> Path | None:
    """The file of the default weights (:data:`DEFAULT_WEIGHTS`), or None when this install lacks it."""
    path = weights_path(DEFAULT_WEIGHTS)
    return path if path.is_file() else None


def is_available(name: str | NeuFlowWeights) -> bool:
    """True when ``name``'s file is on disk (bundled, or fetched earlier)."""
    return weights_path(name).is_file()


def fetch_command(name: str | NeuFlowWeights) -> str:
    return f"neuflow weights fetch {weights_info(name).name}"


def weights_file(name: str | NeuFlowWeights | WeightsInfo, *, download: bool = False, progress: bool = True) -> Path:
    """The file of the registry entry ``name``, fetched first with ``download=True`` if it is not cached.

    Raises:
        InputError: no such entry.
        MissingFileError: the file is not fetched yet (the message names the fetch command), or
            the bundled file is missing from this install.
    """
    info = weights_info(name)
    path = weights_path(info)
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


def resolve(weights: WeightsArg, *, download: bool = False, progress: bool = True) -> ResolvedWeights:
    """The file behind a weights argument, and the registry entry it is: the one resolution of a load.

    :func:`neuflow.load_model` (hence ``estimate_flow(weights=...)``, ``FlowStream``, every
    ``--weights``) and ``--init`` call this once, then read the path with
    :mod:`neuflow.hub.checkpoint`. An existing file wins over a registry name of the same spelling.

    Args:
        weights: a checkpoint path; a registry name (``"things"``, ``"sintel"``, ``"synthetic"``)
            or :class:`NeuFlowWeights` member; or None for :data:`DEFAULT_WEIGHTS`.
        download: fetch a registry file that is not in the cache yet (else raise).
        progress: show a progress bar while downloading.

    Returns:
        ``(path, info)``: for a path argument the path as given, whether or not it exists, and
        the entry whose file it is (:class:`WeightsInfo`; None for other files).

    Raises:
        InputError: ``weights`` is of another type.
        MissingFileError: a registry name whose file is not fetched yet (the message names the
            fetch command), a bare word that is neither a file nor a name, or the bundled file
            is missing from this install.
    """
    if weights is None:
        path = default_weights_path()
        if path is None:
            raise MissingFileError("this install has no bundled default weights; pass a checkpoint path "
                                   "(--weights PATH on the command line)")
        return ResolvedWeights(path, _entry_of_file(path))  # DEFAULT_WEIGHTS, unless replaced by another file
    info = _registry_spelling(weights)
    if info is not None:
        return ResolvedWeights(weights_file(info, download=download, progress=progress), info)
    if not isinstance(weights, (str, os.PathLike)):
        raise InputError(f"weights must be a path, a name ({', '.join(WEIGHTS)}), a NeuFlowWeights member or None, "
                         f"got {type(weights).__name__}")
    path = Path(weights)
    if isinstance(weights, str) and not path.exists() and path.name == weights and not path.suffix:
        raise MissingFileError(f"checkpoint not found: {weights} (neither a file nor a weights name: "
                               f"{', '.join(WEIGHTS)}; see neuflow weights list)")
    return ResolvedWeights(path, _entry_of_file(path))


def resolve_weights(weights: WeightsArg, *, download: bool = False, progress: bool = True) -> Path:
    """The file behind a weights argument (:func:`resolve` without the entry's name).

    Example:
        >>> resolve_weights(None) == resolve_weights(NeuFlowWeights.DEFAULT) == weights_path("synthetic")
        True
    """
    return resolve(weights, download=download, progress=progress).path


def fetch_weights(name: str | NeuFlowWeights, *, force: bool = False, progress: bool = True, timeout: float = 60.0,
                  deadline: float = FETCH_DEADLINE, source: str = "github") -> Path:
    """Download the registry file ``name`` into the cache (once) and return its path.

    The download goes to a temporary file next to its destination and is renamed into place
    only after every check has passed: at most :data:`MAX_DOWNLOAD_BYTES`, the byte count the
    server announced, the SHA-256 and the git blob SHA-1 where the registry knows them, and the loader itself,
    :func:`neuflow.hub.checkpoint.load_file` (the zip's declared sizes before
    ``torch.load(weights_only=True)``, tensors only, finite weights, a strict load into the
    network, one test pair), so a file the fetch accepts is one every load accepts. On any failure
    (HTTP error, truncated or wrong file, too slow, Ctrl-C) nothing is left behind. A file already
    cached is checked the same way (without downloading): a broken one is reported with the
    ``--force`` fix. The first file accepted under a name has its SHA-256 recorded; another one
    is refused later, ``--force`` included, until that record is deleted (:mod:`neuflow.hub.digests`).

    Args:
        name: a registry name or :class:`NeuFlowWeights` member (the bundled ``synthetic`` is
            returned as is).
        force: download again even if the file is cached.
        progress: show a progress bar (stderr).
        timeout: seconds to wait for the server on each read.
        deadline: seconds the whole download may take.
        source: ``"github"`` (the file's source repository, or ``$NEUFLOW_WEIGHTS_URL``) or ``"hub"``
            (the Hugging Face Hub's copy, ``$HF_ENDPOINT`` honoured, for entries with a ``hub_repo``: a
            safetensors file, read with the ``safetensors`` package; the source's git blob digest
            does not apply to it, its SHA-256 is recorded on first use as for any file).

    Raises:
        InputError: ``source`` is unknown, or ``"hub"`` for an entry without a Hub repository.
        DownloadError: the file cannot be downloaded or is not the expected NeuFlow weights, or
            the cached file is not usable.
    """
    from .download import download_verified
    from ..core.fileio import sweep_leftovers

    info = weights_info(name)
    check_choice("source", source, FETCH_SOURCES)
    if info.bundled:
        return weights_file(info.name)
    hub = source == "hub"
    if hub and info.hub_repo is None:
        with_hub = ", ".join(i.name for i in WEIGHTS.values() if i.hub_repo) or "none"
        raise InputError(f"weights '{info.name}' have no Hugging Face Hub source (entries with one: {with_hub}); "
                         f"fetch them from their source: `{fetch_command(info.name)}`")
    file_name = info.hub_file_name if hub else info.file_name
    url, git_blob = (info.hub_url, None) if hub else (info.url, info.git_blob_sha1)
    path = weights_dir() / file_name
    sweep_leftovers(path.parent)  # temporary files of a killed fetch
    record = neuflow_home() / "digests" / f"{file_name}.sha256"  # trust on first use (neuflow.hub.digests)
    again = f"`{fetch_command(info.name)}{' --source hub' if hub else ''} --force`"
    if path.is_file() and not force:
        try:
            digests.check_git_blob(path, git_blob)
            _verify(path)
            digests.remember(record, digests.check_recorded(path, record, name=file_name))
        except CheckpointError as exc:
            raise DownloadError(f"the cached file is not usable: {exc}; download it again with {again}") from exc
        return path
    assert url is not None
    found: list[str] = []

    def verify(tmp: Path) -> None:
        digests.check_git_blob(tmp, git_blob)  # the digest its source's git records, where known
        found.append(digests.check_recorded(tmp, record, name=file_name))
        _verify(tmp)
    other = (f"set {HUB_ENV} to a Hub mirror, or fetch it from its source (without --source hub)" if hub else
             f"set {URL_ENV} to a mirror" + (", or fetch it from the Hugging Face Hub (--source hub)"
                                             if info.hub_repo else ""))
    download_verified(url, path, sha256=None if hub else info.sha256, verify=verify, progress=progress,
                      timeout=timeout, deadline=deadline, max_bytes=MAX_DOWNLOAD_BYTES,
                      hint=f"{other}, or download {file_name} yourself and pass its path")
    digests.remember(record, found[-1])
    return path


def _verify(path: Path) -> None:
    """Raise CheckpointError unless every load would accept ``path`` (the loader, run on it)."""
    from .checkpoint import load_file  # torch: imported when a file is read, so the command line starts without it

    load_file(path)
