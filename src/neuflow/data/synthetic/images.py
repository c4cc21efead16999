"""Natural-image textures for the synthetic flow generator: a user folder and/or scikit-image's samples.

An image source is a string key: a file path, or ``"skimage:<name>"`` for one of the sample
images bundled with scikit-image (:data:`SKIMAGE_IMAGES`; the Motorcycle stereo pair used for
evaluation is deliberately not among them). Decoded images are cached per process.
"""

from __future__ import annotations

import functools
from pathlib import Path

import cv2
import numpy as np

from ...errors import FileFormatError, MissingFileError

#: Image suffixes read from a user texture folder.
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".ppm", ".bmp", ".webp", ".tif", ".tiff")

#: scikit-image sample images used by ``SyntheticConfig(builtin_images=True)``: photographs,
#: natural textures (brick, grass, gravel) and microscopy/astronomy images.
SKIMAGE_IMAGES = ("astronaut", "brick", "camera", "cat", "cell", "chelsea", "clock", "coffee", "coins", "grass",
                  "gravel", "hubble_deep_field", "immunohistochemistry", "moon", "page", "retina", "rocket")

_MAX_SIDE = 1024


@functools.lru_cache(maxsize=16)
def list_images(folder: str) -> tuple[str, ...]:
    """Sorted image files directly in ``folder`` (cached per process)."""
    path = Path(folder)
    if not path.is_dir():
        raise MissingFileError(f"texture image folder {folder!r} does not exist or is not a folder")
    files = tuple(sorted(str(p) for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES))
    if not files:
        raise MissingFileError(f"texture image folder {folder!r} holds no images "
                               f"(expected files ending in {', '.join(IMAGE_SUFFIXES)})")
    return files


def image_sources(folder: str | None, builtin: bool) -> tuple[str, ...]:
    """The image keys of a configuration: files of ``folder`` and, if ``builtin``, the scikit-image samples."""
    keys = list_images(folder) if folder is not None else ()
    return keys + tuple(f"skimage:{name}" for name in SKIMAGE_IMAGES) if builtin else keys


def _read_skimage(name: str) -> np.ndarray:
    try:
        import skimage.data
    except ImportError as exc:
        raise MissingFileError("builtin_images=True needs scikit-image, which is not installed; install it with: "
                               "pip install 'neuflow[eval]' (or set builtin_images=False)") from exc
    img = np.asarray(getattr(skimage.data, name)())
    if img.dtype != np.uint8:
        img = cv2.normalize(img.astype(np.float32), None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)
    return np.ascontiguousarray(img[..., :3])


@functools.lru_cache(maxsize=48)
def _load(key: str) -> np.ndarray:
    """Image ``key`` as uint8 RGB ``[h, w, 3]``, long side at most 1024."""
    if key.startswith("skimage:"):
        img = _read_skimage(key.split(":", 1)[1])
    else:
        bgr = cv2.imread(key, cv2.IMREAD_COLOR)
        if bgr is None:
            raise FileFormatError(f"texture image {key!r} cannot be decoded as an image")
        img = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    scale = _MAX_SIDE / max(img.shape[:2])
    return cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA) if scale < 1 else img


def image_texture(rng: np.random.Generator, h: int, w: int, sources: tuple[str, ...]) -> np.ndarray:
    """A random crop of a random image of ``sources``, resized to uint8 RGBA ``[h, w, 4]`` (alpha 255).

    The crop covers 30-100% of the largest crop of the image's aspect, is flipped half the time,
    and its colour channels are re-weighted half the time (grey images get a tint).
    """
    img = _load(sources[int(rng.integers(0, len(sources)))])
    ih, iw = img.shape[:2]
    scale = rng.uniform(0.3, 1.0) * min(ih / h, iw / w)
    ch, cw = max(2, min(ih, int(round(h * scale)))), max(2, min(iw, int(round(w * scale))))
    y0, x0 = int(rng.integers(0, ih - ch + 1)), int(rng.integers(0, iw - cw + 1))
    crop = cv2.resize(img[y0:y0 + ch, x0:x0 + cw], (w, h),
                      interpolation=cv2.INTER_AREA if scale > 1 else cv2.INTER_LINEAR)
    if rng.random() < 0.5:
        crop = crop[:, ::-1]
    rgba = cv2.cvtColor(crop, cv2.COLOR_RGB2RGBA)
    if rng.random() < 0.5:
        lut = np.empty((256, 1, 4), np.uint8)
        gains = rng.uniform(0.7, 1.3, 3)
        lut[:, 0, :3] = np.clip(np.rint(np.arange(256)[:, None] * gains), 0, 255)
        lut[:, 0, 3] = np.arange(256)
        rgba = cv2.LUT(rgba, lut)
    return rgba
