"""What an image file's header claims, read before anything is decoded (used by :mod:`neuflow.io`).

* :func:`check_header`: the size from the decoder's own header query (Pillow's lazy open, which
  reads only the header) against the pixel limit (:func:`neuflow._limits.max_image_pixels`), plus this
  module's parser of PNG/JPEG/BMP/PPM headers for the data a header implies (truncated files);
* :func:`apply_orientation`: the EXIF orientation, applied as viewers do.
"""

from __future__ import annotations

import re
import warnings
from pathlib import Path

import numpy as np
from PIL import Image

from . import _limits
from .errors import FileFormatError


def _be(buf: bytes, at: int, n: int) -> int:
    return int.from_bytes(buf[at:at + n], "big")


def _image_header(buf: bytes) -> tuple[int, int, int] | None:
    """``(width, height, bytes the header implies at least)`` of a PNG, JPEG, BMP or PPM, else None."""
    if buf[:8] == b"\x89PNG\r\n\x1a\n" and buf[12:16] == b"IHDR" and len(buf) >= 26:
        w, h, depth, color = _be(buf, 16, 4), _be(buf, 20, 4), buf[24], buf[25]
        samples = {0: 1, 2: 3, 3: 1, 4: 2, 6: 4}.get(color, 4)
        # deflate expands at most 1032:1, so a complete PNG holds at least raw/1032 bytes
        return w, h, h * ((w * samples * depth + 7) // 8 + 1) // 1032
    if buf[:2] == b"\xff\xd8":
        i = 2
        while i + 9 < len(buf) and buf[i] == 0xFF:
            marker = buf[i + 1]
            if marker == 0xFF or marker == 0x01 or 0xD0 <= marker <= 0xD8:
                i += 1 if marker == 0xFF else 2
            elif 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):  # start of frame
                return _be(buf, i + 7, 2), _be(buf, i + 5, 2), 0
            elif marker == 0xDA:  # start of scan before any frame header
                return None
            else:
                i += 2 + _be(buf, i + 2, 2)
        return None
    if buf[:2] == b"BM" and len(buf) >= 34:
        offset, w, h = (int.from_bytes(buf[a:a + 4], "little", signed=True) for a in (10, 18, 22))
        bits, compression = int.from_bytes(buf[28:30], "little"), int.from_bytes(buf[30:34], "little")
        stride = (abs(w) * bits + 31) // 32 * 4
        return abs(w), abs(h), (offset + stride * abs(h) if compression == 0 else 0)
    m = re.match(rb"P([1-6])(?:\s|#[^\n]*\n)+(\d{1,12})(?:\s|#[^\n]*\n)+(\d{1,12})", buf[:4096])
    if m:
        w, h, kind = int(m.group(2)), int(m.group(3)), m.group(1)
        return w, h, (w * h * (3 if kind == b"6" else 1) if kind in (b"5", b"6") else 0)
    return None


_ORIENTATION_TAG = 0x0112  # EXIF orientation, 1..8


def _orientation(im: Image.Image) -> int:
    """EXIF orientation of a lazily opened Pillow image (1 = as stored), from what its header holds."""
    try:
        if im.format == "TIFF":  # OpenCV's TIFF decoder applies the orientation itself
            return 1
        if im.format == "PNG":  # PngImageFile.getexif() decodes the image to find an eXIf after IDAT
            raw = im.info.get("exif")
            if not raw:
                return 1
            exif = Image.Exif()
            exif.load(raw)
        else:
            exif = im.getexif()
        value = int(exif.get(_ORIENTATION_TAG, 1))
    except Exception:  # a corrupt EXIF block: viewers show the image as stored
        return 1
    return value if 1 <= value <= 8 else 1


def _pillow_header(path: Path) -> tuple[int | None, int | None, int | None, int] | None:
    """``(width, height, pixels, orientation)`` from Pillow's lazy open, which reads the header only;
    None when Pillow does not identify the format. Above Pillow's own bomb limit only the pixel
    count is known (width and height None)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", Image.DecompressionBombWarning)
        try:
            with Image.open(path) as im:
                width, height = im.size
                return width, height, max(width, 1) * max(height, 1), _orientation(im)
        except Image.DecompressionBombError as exc:  # more than 2x Pillow's MAX_IMAGE_PIXELS
            found = re.search(r"\((\d+) pixels\)", str(exc))
            return None, None, int(found.group(1)) if found else None, 1
        except Exception:  # UnidentifiedImageError, or a header Pillow cannot parse
            return None


def _refuse_large(path: Path, width: int | None, height: int | None, pixels: int | None, limit: int) -> None:
    what = f"{width}x{height} (W x H) = {pixels} pixels" if width is not None else (
        f"{pixels} pixels" if pixels is not None else "more pixels than Pillow's limit")
    raise FileFormatError(f"{path}: image header claims {what}, more than the limit of {limit} "
                          f"(set {_limits.ENV_MAX_PIXELS} to raise it)")


def check_header(path: Path, buf: np.ndarray) -> int:
    """Refuse an image whose header claims more than the pixel limit, or more than its data holds,
    before anything is decoded; returns its EXIF orientation (1..8)."""
    limit = _limits.max_image_pixels()
    own = _image_header(buf[:65536].tobytes())  # a second opinion, and the data the header implies
    pil = _pillow_header(path)
    if pil is not None:
        width, height, pixels, orientation = pil
        if pixels is None or pixels > limit:
            if width is None and own is not None and own[0] * own[1] == pixels:
                width, height = own[0], own[1]
            _refuse_large(path, width, height, pixels, limit)
    else:
        orientation = 1
        cv_limit = _limits.OPENCV_PIXELS
        if own is None and (cv_limit is None or cv_limit > limit):
            raise FileFormatError(
                f"{path}: cannot read the image size of this format before decoding it (Pillow does not identify "
                f"it), and OpenCV's own limit is not known to be at most {limit} pixels; convert it to PNG, or "
                f"set OPENCV_IO_MAX_IMAGE_PIXELS={limit} before anything imports cv2")
    if own is not None:
        width, height, min_bytes = own
        if width * height > limit:
            _refuse_large(path, width, height, width * height, limit)
        if buf.size < min_bytes:
            raise FileFormatError(f"{path}: truncated or corrupt image: its header claims {width}x{height} (W x H), "
                                  f"which needs at least {min_bytes} bytes, but the file has {buf.size}")
    return orientation


def apply_orientation(image: np.ndarray, orientation: int) -> np.ndarray:
    """Rotate / mirror ``[H, W, ...]`` as EXIF orientation 1..8 says (what viewers and cv2.imread show)."""
    if orientation == 2:
        image = image[:, ::-1]
    elif orientation == 3:
        image = image[::-1, ::-1]
    elif orientation == 4:
        image = image[::-1]
    elif orientation == 5:
        image = image.swapaxes(0, 1)
    elif orientation == 6:
        image = np.rot90(image, -1)
    elif orientation == 7:
        image = image[::-1, ::-1].swapaxes(0, 1)
    elif orientation == 8:
        image = np.rot90(image, 1)
    return np.ascontiguousarray(image)
