"""Curate a texture library of real photographs from extracted Debian packages and scikit-image.

Run by ``get.sh`` (see there); it can also be run alone:

    python training/textures/curate.py --extracted DIR --out training/textures/library

For each candidate image it measures, on a copy whose long side is 512 pixels:

* ``flat``: the share of pixels whose 5x5 neighbourhood has a grey-level standard deviation under
  1.0 (illustrations, renders and vector art are mostly flat; photographs carry texture and sensor
  noise nearly everywhere);
* ``colours``: the number of distinct colours after quantising each channel to 5 bits
  (flat art uses few);
* ``edges``: the share of pixels on Canny edges (30, 90).

The decision is a hand-made list, :data:`PHOTOGRAPHS`: the measures alone do not tell a smooth
photograph (bokeh, fog, sky) from a smooth render, so every candidate was looked at once and the
photographs were listed by package path. The measures go into the manifest so that a new package
version can be checked quickly. Near-duplicates (the same picture at several resolutions: 32x32
grey thumbnails that differ by under 6 grey levels on average) keep only the largest file. It writes:

* ``OUT/<n>_<name>.jpg``: each kept photograph, long side at most 1600 pixels, JPEG quality 95;
* ``OUT/manifest.csv``: one row per candidate (kept or not) with its source package, package
  version, path inside the package, licence (from the package's ``copyright`` file), size, the
  three measures and the decision.
"""

from __future__ import annotations

import argparse
import csv
import re
import sys
from pathlib import Path

import cv2
import numpy as np

SUFFIXES = (".jpg", ".jpeg", ".png", ".webp")
#: scikit-image sample images that are photographs (the Motorcycle stereo pair is excluded: it is
#: an evaluation pair).
SKIMAGE_PHOTOS = ("astronaut", "camera", "cat", "chelsea", "coffee", "rocket", "brick", "grass", "gravel")
LONG_SIDE = 1600
#: The photographs among the packages' images, by package and path inside the package (looked at one
#: by one). Everything else in these packages is illustration, render, vector art or a logo.
PHOTOGRAPHS = {
    "mate-backgrounds": [f"usr/share/backgrounds/mate/nature/{n}.jpg" for n in (
        "Aqua", "Blinds", "Dune", "FreshFlower", "Garden", "GreenMeadow", "LadyBird", "RainDrops", "Storm",
        "TwoWings", "Wood", "YellowFlower")],
    "plasma-workspace-wallpapers": [f"usr/share/wallpapers/{n}/contents/images/" for n in (
        "BytheWater", "ColdRipple", "ColorfulCups", "DarkestHour", "EveningGlow", "FallenLeaf", "Grey",
        "OneStandsOut", "Path", "Volna", "summer_1am")],
}


def measure(img: np.ndarray) -> dict[str, float]:
    """``flat``, ``colours`` and ``edges`` of an RGB uint8 image (see the module docstring)."""
    scale = 512 / max(img.shape[:2])
    small = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA) if scale < 1 else img
    grey = cv2.cvtColor(small, cv2.COLOR_RGB2GRAY).astype(np.float32)
    mean = cv2.blur(grey, (5, 5))
    std = np.sqrt(np.maximum(cv2.blur(grey * grey, (5, 5)) - mean * mean, 0))
    q = (small >> 3).astype(np.int32)
    colours = len(np.unique(q[..., 0] * 1024 + q[..., 1] * 32 + q[..., 2]))
    edges = cv2.Canny(grey.astype(np.uint8), 30, 90) > 0
    return {"flat": float((std < 1.0).mean()), "colours": float(colours), "edges": float(edges.mean())}


def is_photo(row: dict) -> bool:
    """Whether a candidate is on the :data:`PHOTOGRAPHS` list (scikit-image's are all photographs)."""
    if row["source"] == "python:scikit-image":
        return True
    return any(row["path"].startswith(p) for p in PHOTOGRAPHS.get(row["source"].split(":", 1)[1], ()))


def licences(package_root: Path) -> str:
    """The distinct ``License:`` names in the package's Debian copyright file(s)."""
    names: list[str] = []
    for path in sorted(package_root.glob("usr/share/doc/*/copyright")):
        for line in path.read_text(errors="replace").splitlines():
            match = re.match(r"License:\s*(\S.*)", line)
            if match and match.group(1).strip() not in names:
                names.append(match.group(1).strip())
    return "; ".join(names) or "see the package's copyright file"


def candidates(extracted: Path) -> list[dict]:
    """Every image file of every extracted package under ``extracted/<package>_<version>/``."""
    rows = []
    for root in sorted(p for p in extracted.iterdir() if p.is_dir()):
        package, _, version = root.name.partition("_")
        licence = licences(root)
        for path in sorted(root.rglob("*")):
            if (path.suffix.lower() in SUFFIXES and "screenshot" not in path.name and path.is_file()
                    and not path.is_symlink()):
                rows.append({"source": f"debian:{package}", "version": version,
                             "path": str(path.relative_to(root)), "licence": licence, "file": path})
    return rows


def read_rgb(path: Path) -> np.ndarray | None:
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    return None if bgr is None else cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--extracted", type=Path, required=True, help="folder of dpkg -x trees, one per package")
    parser.add_argument("--out", type=Path, required=True, help="library folder to (re)write")
    parser.add_argument("--no-skimage", action="store_true", help="leave out scikit-image's sample photographs")
    args = parser.parse_args(argv)

    rows = candidates(args.extracted)
    images: list[np.ndarray | None] = [read_rgb(r["file"]) for r in rows]
    if not args.no_skimage:
        import skimage
        import skimage.data
        for name in SKIMAGE_PHOTOS:
            img = np.asarray(getattr(skimage.data, name)())
            img = cv2.cvtColor(img, cv2.COLOR_GRAY2RGB) if img.ndim == 2 else img[..., :3]
            rows.append({"source": "python:scikit-image", "version": skimage.__version__,
                         "path": f"skimage.data.{name}", "licence": "see skimage/data/README.txt (CC0 or public "
                         "domain, per image)", "file": None})
            images.append(np.ascontiguousarray(img))

    kept: list[int] = []
    thumbs: list[np.ndarray] = []
    for i, (row, img) in enumerate(zip(rows, images)):
        if img is None:
            row.update(decision="unreadable")
            continue
        row.update(width=img.shape[1], height=img.shape[0], **{k: round(v, 4) for k, v in measure(img).items()})
        if not is_photo(row):
            row.update(decision="not a photograph (not on the list)")
            continue
        thumb = cv2.resize(cv2.cvtColor(img, cv2.COLOR_RGB2GRAY), (32, 32), interpolation=cv2.INTER_AREA)
        twin = next((j for j, t in zip(kept, thumbs) if np.abs(t.astype(int) - thumb).mean() < 6), None)
        if twin is not None:
            if img.size > images[twin].size:  # keep the larger of the two copies
                rows[twin].update(decision=f"duplicate of {row['path']}")
                k = kept.index(twin)
                kept[k], thumbs[k] = i, thumb
                row.update(decision="kept")
            else:
                row.update(decision=f"duplicate of {rows[twin]['path']}")
            continue
        kept.append(i)
        thumbs.append(thumb)
        row.update(decision="kept")

    args.out.mkdir(parents=True, exist_ok=True)
    for old in args.out.glob("*.jpg"):
        old.unlink()
    for n, i in enumerate(sorted(kept)):
        img = images[i]
        scale = LONG_SIDE / max(img.shape[:2])
        if scale < 1:
            img = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        path = rows[i]["path"]
        stem = path.rsplit(".", 1)[0] if path.lower().endswith(SUFFIXES) else path
        stem = re.sub(r"[^A-Za-z0-9]+", "_", stem.removeprefix("usr/share/")).strip("_")[-60:]
        name = f"{n:03d}_{stem}.jpg"
        cv2.imwrite(str(args.out / name), cv2.cvtColor(img, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 95])
        rows[i]["library_file"] = name

    fields = ["library_file", "decision", "source", "version", "path", "licence", "width", "height",
              "flat", "colours", "edges"]
    with open(args.out / "manifest.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)
    print(f"{len(kept)} photographs kept of {len(rows)} candidates -> {args.out} (manifest.csv lists every one)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
