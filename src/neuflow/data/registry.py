"""Datasets by name: one table of names, folder layouts, splits, passes and evaluation protocols.

Every tool that takes a dataset name builds it here, with :func:`build`: ``neuflow eval``
(through :func:`neuflow.evaluate.build_dataset`), ``neuflow data preview``, the training
stages (:mod:`neuflow.data.stages`), custom training mixtures and validation during training.

Every ``root`` goes through :func:`resolve_root`, which accepts

* the dataset's own folder (``datasets/Sintel``, holding ``training/`` and ``test/``), or
* a folder holding it under its official name (``FlyingChairs_release``, ``FlyingThings3D``,
  ``Sintel``, ``KITTI``, ``HD1K``) or under torchvision's (``FlyingChairs``, ``FlyingThings3D``,
  ``Sintel``, ``KittiFlow``, ``hd1k``).

Example:
    >>> sintel = build("sintel", "datasets", "train", "both")  # doctest: +SKIP
    >>> PROTOCOLS["things"].max_flow
    400.0
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..errors import InputError, MissingFileError

if TYPE_CHECKING:
    from torch.utils.data import Dataset

__all__ = ["DATASETS", "NAMES", "PROTOCOLS", "ROOT_NAMES", "VALIDATION", "DatasetInfo", "Protocol", "build",
           "dataset_info", "resolve_root"]


@dataclass(frozen=True)
class Protocol:
    """How a dataset is evaluated (spec section 8, docs/evaluation.md).

    Attributes:
        split: the split evaluated (None: the dataset has none).
        padding: ``"sintel"`` (even) or ``"kitti"`` (bottom) padding to a multiple of 16.
        max_flow: count only pixels with ``|gt|`` below this (None: all).
    """

    split: str | None
    padding: str
    max_flow: float | None


@dataclass(frozen=True)
class DatasetInfo:
    """One dataset of the registry.

    Attributes:
        name: the short name the CLIs and configs use.
        title: its name in messages.
        folders: its folder name under a ``datasets/`` root: the official one first, then
            torchvision's where it differs. Empty for datasets without a fixed layout.
        markers: paths inside the dataset's own folder that tell it is that folder.
        splits: the splits it accepts, the default first (empty: no split).
        passes: the render passes it accepts, the default first (empty: no pass).
        protocol: its evaluation protocol.
        needs_root: built from files under a root (False: bundled or generated data).
        sparse: its ground truth is sparse (KITTI-format PNGs with a valid channel); training
            augments it with :class:`~neuflow.data.transforms.SparseFlowAugmentor`.
        occlusion: its samples carry occlusion masks (``sample(i)["occlusion"]``).
    """

    name: str
    title: str
    folders: tuple[str, ...]
    markers: tuple[str, ...]
    splits: tuple[str, ...]
    passes: tuple[str, ...]
    protocol: Protocol
    needs_root: bool = True
    sparse: bool = False
    occlusion: bool = False


_PASSES = ("clean", "final", "both")

#: Every dataset by name, in the order the CLIs list them.
DATASETS: dict[str, DatasetInfo] = {info.name: info for info in (
    DatasetInfo("chairs", "FlyingChairs", folders=("FlyingChairs_release", "FlyingChairs"),
                markers=("FlyingChairs_train_val.txt", "data/00001_img1.ppm"), splits=("train", "val"), passes=(),
                protocol=Protocol("val", "sintel", None)),
    DatasetInfo("things", "FlyingThings3D", folders=("FlyingThings3D",),
                markers=("frames_cleanpass", "frames_finalpass", "optical_flow"), splits=("train", "test"),
                passes=_PASSES, protocol=Protocol("test", "sintel", 400.0)),
    DatasetInfo("sintel", "Sintel", folders=("Sintel",),
                markers=("training/clean", "training/final", "test/clean", "test/final"), splits=("train", "test"),
                passes=_PASSES, protocol=Protocol("train", "sintel", None)),
    DatasetInfo("kitti", "KITTI 2015", folders=("KITTI", "KittiFlow"), markers=("training/image_2", "testing/image_2"),
                splits=("train", "test"), passes=(), protocol=Protocol("train", "kitti", None), sparse=True),
    DatasetInfo("hd1k", "HD1K", folders=("HD1K", "hd1k"), markers=("hd1k_input", "hd1k_flow_gt"), splits=(),
                passes=(), protocol=Protocol(None, "kitti", None), sparse=True),
    DatasetInfo("folder", "your folder", folders=(), markers=(), splits=(), passes=(),
                protocol=Protocol(None, "sintel", None)),
    DatasetInfo("motorcycle", "Motorcycle", folders=(), markers=(), splits=(), passes=(),
                protocol=Protocol(None, "sintel", None), needs_root=False),
    DatasetInfo("synthetic", "the synthetic generator", folders=(), markers=(), splits=("train", "val"), passes=(),
                protocol=Protocol("val", "sintel", None), needs_root=False, occlusion=True),
)}

NAMES = tuple(DATASETS)
#: The datasets read from files under a root.
ROOT_NAMES = tuple(n for n, info in DATASETS.items() if info.needs_root)
#: Evaluation protocol of each dataset name.
PROTOCOLS: dict[str, Protocol] = {n: info.protocol for n, info in DATASETS.items()}
#: The official validation sets of training (``val.sets``): :func:`build` arguments of each.
VALIDATION: dict[str, dict[str, Any]] = {
    "chairs": {"split": "val"},
    "things": {"split": "test", "pass_name": "clean", "directions": ("into_future",)},
    "sintel": {"split": "train", "pass_name": "final"},
    "kitti": {"split": "train"},
}


def dataset_info(name: str) -> DatasetInfo:
    """The registry entry of ``name``; an unknown name raises :class:`~neuflow.errors.InputError`."""
    if name not in DATASETS:
        raise InputError(f"unknown dataset {name!r}; expected one of {', '.join(NAMES)}")
    return DATASETS[name]


def _is_dataset_folder(info: DatasetInfo, folder: Path) -> bool:
    return any((folder / marker).exists() for marker in info.markers)


def resolve_root(name: str, root: str | Path, *, datasets_root: bool = False) -> Path:
    """The folder of dataset ``name`` given a root: the dataset's own folder or a folder holding it.

    ``root`` itself is taken when it holds the dataset's layout; else ``root/<folder>`` for each of
    its folder names (official, then torchvision's). When none holds it, the result is ``root``
    (``datasets_root=False``) or ``root/<official folder>`` (``datasets_root=True``: ``root`` is
    the ``datasets/`` folder of the training stages), so the dataset's own error names the
    folder it expected.
    """
    info = dataset_info(name)
    root = Path(root)
    for candidate in (root, *(root / folder for folder in info.folders)):
        if _is_dataset_folder(info, candidate):
            return candidate
    return root / info.folders[0] if datasets_root and info.folders else root


def _check_choice(info: DatasetInfo, label: str, value: str | None, allowed: tuple[str, ...], field: str) -> str | None:
    if value is None:
        return allowed[0] if allowed else None
    if not allowed:
        users = [n for n, other in DATASETS.items() if getattr(other, field)]
        raise InputError(f"{label} applies to {', '.join(users)}, not {info.name} (got {value!r})")
    if value not in allowed:
        raise InputError(f"{info.name}: {label} must be one of {allowed}, got {value!r}")
    return value


def build(name: str, root: str | Path | None = None, split: str | None = None, pass_name: str | None = None,
          augmentor: Any = None, *, datasets_root: bool = False, kitti_flow: str = "flow_occ",
          directions: tuple[str, ...] = ("into_future", "into_past"), occlusion_filter: bool = False,
          scale: float = 1.0, count: int = 64, size: tuple[int, int] = (384, 512), seed: int = 0,
          synthetic_config: Any = None) -> Dataset:
    """The dataset called ``name``, following the dataset contract of :mod:`neuflow.data.datasets`.

    Args:
        name: a key of :data:`DATASETS`.
        root: the dataset's folder, or a folder holding it (see :func:`resolve_root`); needed by
            every dataset but ``motorcycle`` and ``synthetic``.
        split: one of the dataset's ``splits`` (default: the first, ``"train"``).
        pass_name: ``"clean"``, ``"final"`` or ``"both"`` (things, sintel; default ``"clean"``).
        augmentor: called on each sample's NumPy arrays (:mod:`neuflow.data.transforms`).
        datasets_root: ``root`` is the ``datasets/`` folder of the training stages.
        kitti_flow: ``"flow_occ"`` (all pixels) or ``"flow_noc"`` (non-occluded) for KITTI.
        directions, occlusion_filter: FlyingThings3D options (see its class).
        scale: Motorcycle resize factor.
        count, size, seed, synthetic_config: the synthetic generator's number of pairs, ``(H, W)``,
            seed and :class:`~neuflow.data.synthetic.SyntheticConfig` (None: the default).

    Raises:
        InputError: an unknown name, split or pass, or a missing root.
        MissingFileError: the root does not hold the dataset (names the folder it expected).
    """
    info = dataset_info(name)
    split = _check_choice(info, "split", split, info.splits, "splits")
    pass_name = _check_choice(info, "pass_name", pass_name, info.passes, "passes")
    if name == "motorcycle":
        if augmentor is not None:
            raise InputError("the motorcycle pair is an evaluation sample; it takes no augmentor")
        from .motorcycle import Motorcycle

        return Motorcycle(scale=scale)
    if name == "synthetic":
        from .synthetic import SyntheticConfig, SyntheticFlowDataset

        return SyntheticFlowDataset(count, size=size, seed=seed, split=split,
                                    config=synthetic_config or SyntheticConfig(), augmentor=augmentor)
    if root is None:
        raise InputError(f"dataset {name!r} needs --root, the folder holding it")
    from . import datasets as d

    folder = resolve_root(name, root, datasets_root=datasets_root)
    try:
        if name == "chairs":
            return d.FlyingChairs(folder, split, augmentor=augmentor)
        if name == "things":
            return d.FlyingThings3D(folder, split, pass_name, directions=directions,
                                    occlusion_filter=occlusion_filter, augmentor=augmentor)
        if name == "sintel":
            return d.Sintel(folder, split, pass_name, augmentor=augmentor)
        if name == "kitti":
            return d.KittiFlow(folder, split, flow_type=kitti_flow, augmentor=augmentor)
        if name == "hd1k":
            return d.HD1K(folder, augmentor=augmentor)
        return d.FolderFlowDataset(folder, augmentor=augmentor)
    except MissingFileError as exc:
        if not info.folders:
            raise
        raise MissingFileError(f"{exc}; the root may be the {info.title} folder itself or a folder holding it "
                               f"as {' or '.join(f'{f}/' for f in info.folders)}") from exc
