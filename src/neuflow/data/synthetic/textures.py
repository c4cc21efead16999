"""Procedural textures for the synthetic flow generator.

Every texture is a uint8 RGBA array ``[H, W, 4]`` (alpha 255) drawn from a NumPy ``Generator``.
The recipes mix a scalar field (multi-octave pyramid noise, domain-warped stripes, anti-aliased checkers,
gradients) through a random colour ramp, then add colour variation, soft shading, fine grain
and sharp clutter (shapes with hard edges; "dead leaves" for the clutter recipe), so that a texture has detail at
several scales, smooth parts and edges, as real images do. Natural images are mixed in by
:mod:`.images`.

Full-resolution white noise comes from a fixed bank (:func:`_noise_bank`) sampled at random
offsets: this keeps the generator fast on small CPUs and still deterministic, because the bank
is the same in every process.
"""

from __future__ import annotations

import functools

import cv2
import numpy as np

#: Texture recipe names, in the order of ``SyntheticConfig.texture_weights``.
TEXTURES = ("noise", "stripes", "checkers", "gradient", "clutter")

_BANK_SIDE = 1024


@functools.lru_cache(maxsize=1)
def _noise_bank() -> np.ndarray:
    """Fixed zero-mean noise ``[1024, 1024]`` float32 in [-0.5, 0.5] with standard deviation 0.2887.

    The same in every process. It is low-passed a little (Gaussian, sigma 0.7 px, then rescaled),
    like the optics of a camera, so that textures resampled at two sub-pixel phases still agree.
    """
    noise = np.random.default_rng(20240611).random((_BANK_SIDE, _BANK_SIDE), dtype=np.float32) - 0.5
    noise = cv2.GaussianBlur(noise, (0, 0), 0.7)
    return np.clip(noise * np.float32(0.2887 / noise.std()), -0.5, 0.5)


def white_noise(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """Zero-mean uniform noise ``[h, w]`` float32 in [-0.5, 0.5): a random crop of a fixed bank."""
    return _crop(rng, _noise_bank(), h, w)


#: Standard deviation of :func:`gaussian_noise_u8` around its mean of 128.
NOISE_BANK_STD = 32.0


@functools.lru_cache(maxsize=1)
def _gaussian_bank() -> np.ndarray:
    """Fixed Gaussian noise uint8 ``[1024, 1024, 4]``: RGB mean 128, std 32 (clipped at 4 std), alpha exactly 128.

    The same in every process, slightly low-passed (sigma 0.5 px, then rescaled). Added as
    ``img + g * (noise - 128)``, it leaves alpha unchanged.
    """
    noise = np.random.default_rng(20240612).standard_normal((_BANK_SIDE, _BANK_SIDE, 4), np.float32)
    noise = cv2.GaussianBlur(noise, (0, 0), 0.5)
    noise /= noise.std()
    noise[..., 3] = 0
    return cv2.convertScaleAbs(np.clip(noise * NOISE_BANK_STD + 128, 0, 255))


def gaussian_noise_u8(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """Gaussian noise uint8 RGBA ``[h, w, 4]`` (RGB mean 128, std :data:`NOISE_BANK_STD`; alpha 128): a random crop."""
    return _crop(rng, _gaussian_bank(), h, w)


def _crop(rng: np.random.Generator, bank: np.ndarray, h: int, w: int) -> np.ndarray:
    """A random ``[h, w]`` crop of ``bank`` (tiled when smaller), possibly flipped."""
    if h > bank.shape[0] or w > bank.shape[1]:
        bank = np.tile(bank, (-(-h // bank.shape[0]), -(-w // bank.shape[1])) + (1,) * (bank.ndim - 2))
    y0 = int(rng.integers(0, bank.shape[0] - h + 1))
    x0 = int(rng.integers(0, bank.shape[1] - w + 1))
    crop = bank[y0:y0 + h, x0:x0 + w]
    return crop[::-1] if rng.random() < 0.5 else crop


def pyramid_noise(rng: np.random.Generator, h: int, w: int, *, roughness: float, finest: int = 0,
                  coarsest_cells: float = 4.0) -> np.ndarray:
    """Multi-octave (fractal) noise ``[h, w]`` float32 in [0, 1]: mean 0.5, standard deviation 0.18 (clipped).

    Noise is added at every level of a Laplacian-style pyramid, from a coarse grid of about
    ``coarsest_cells`` cells on the long side down to level ``finest`` (0 = per-pixel grain), with
    amplitude ``2 ** (level * roughness)``: small ``roughness`` gives rough, grainy fields, large
    gives smooth, cloud-like ones. Each level is upsampled with ``cv2.pyrUp`` (Gaussian).
    """
    sizes = [(h, w)]
    while max(sizes[-1]) > coarsest_cells:
        sh, sw = sizes[-1]
        sizes.append(((sh + 1) // 2, (sw + 1) // 2))
    top = len(sizes) - 1
    acc = (rng.random(sizes[top], dtype=np.float32) - 0.5) * np.float32(2.0 ** (top * roughness))
    for level in range(top - 1, -1, -1):
        lh, lw = sizes[level]
        acc = cv2.pyrUp(acc, dstsize=(lw, lh))
        if level >= finest:
            amp = np.float32(2.0 ** (level * roughness))
            noise = white_noise(rng, lh, lw) if level <= 1 else rng.random((lh, lw), dtype=np.float32) - 0.5
            acc += amp * noise
    mean, std = cv2.meanStdDev(acc)
    scale = 0.18 / max(float(std[0, 0]), 1e-12)  # +-2.8 standard deviations span [0, 1]
    out = cv2.addWeighted(acc, scale, acc, 0.0, 0.5 - float(mean[0, 0]) * scale)
    return np.clip(out, 0.0, 1.0, out=out)


def random_colours(rng: np.random.Generator, n: int) -> np.ndarray:
    """``n`` random RGB colours float32 ``[n, 3]`` in 0..255, mostly muted, sometimes saturated."""
    hsv = np.empty((1, n, 3), np.float32)
    base_hue = rng.uniform(0, 360)
    hsv[0, :, 0] = (base_hue + rng.normal(0, 60 if rng.random() < 0.6 else 180, n)) % 360
    hsv[0, :, 1] = rng.beta(1.2, 2.2, n)
    hsv[0, :, 2] = rng.beta(2.0, 1.6, n)
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)[0] * 255.0


_LEVELS = np.linspace(0.0, 1.0, 256)


def colour_lut(rng: np.random.Generator) -> np.ndarray:
    """A random ramp of 2..5 colours: 256 opaque RGBA pixels packed as uint32 ``[256]``.

    Indexing it with a uint8 image ``[h, w]`` and viewing the result as uint8 gives RGBA ``[h, w, 4]``.
    """
    n = int(rng.integers(2, 6))
    stops = np.sort(rng.random(n))
    stops[0], stops[-1] = 0.0, 1.0
    colours = random_colours(rng, n)
    lum = colours.mean(1)
    if lum.max() - lum.min() < 60:  # too little contrast: darken the darkest stop, lighten the brightest
        colours[lum.argmin()] *= 0.5
        colours[lum.argmax()] = 0.5 * colours[lum.argmax()] + 127.5
    lut = np.full((256, 4), 255, np.uint8)
    for c in range(3):
        lut[:, c] = np.interp(_LEVELS, stops, colours[:, c]) + 0.5  # rounded by the uint8 cast
    return lut.view(np.uint32).ravel()


def _coords(h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    return np.arange(w, dtype=np.float32)[None, :], np.arange(h, dtype=np.float32)[:, None]


def _rotated(rng: np.random.Generator, h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates ``[h, w]`` in a randomly rotated frame."""
    x, y = _coords(h, w)
    a = rng.uniform(0, np.pi)
    c, s = np.float32(np.cos(a)), np.float32(np.sin(a))
    return x * c + y * s, y * c - x * s


def _field_noise(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    field = pyramid_noise(rng, h, w, roughness=float(rng.uniform(-0.2, 0.6)), finest=int(rng.choice(3, p=[0.6, 0.3, 0.1])),
                          coarsest_cells=float(rng.uniform(2, 12)))
    style = rng.random()
    if style < 0.35:  # patches with sharp boundaries (camouflage, stains, foliage)
        gain, threshold = np.float32(rng.uniform(3, 15)), np.float32(rng.uniform(0.35, 0.65))
        field = cv2.addWeighted(field, float(gain), field, 0.0, 0.5 - float(threshold * gain))
        np.clip(field, 0, 1, out=field)
    elif style < 0.5:  # ridges (veins, cracks)
        field = 1 - np.abs(2 * field - 1)
    return field


def _field_stripes(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    u, _ = _rotated(rng, h, w)
    period = rng.uniform(4, max(6.0, 0.25 * max(h, w)))
    warp = pyramid_noise(rng, h, w, roughness=1.2, finest=2) * np.float32(rng.uniform(0, 4) * period)
    phase = np.float32(2 * np.pi / period) * (u + warp)
    wave = np.sin(phase) * np.float32(rng.uniform(1, 8))
    return np.clip(wave, -1, 1, out=wave) * np.float32(0.5) + np.float32(0.5)


def _field_checkers(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    u, v = _rotated(rng, h, w)
    k = np.float32(np.pi / rng.uniform(4, max(6.0, 0.15 * max(h, w))))
    k2 = k * np.float32(rng.uniform(0.5, 2.0))
    if rng.random() < 0.5:
        u = u + pyramid_noise(rng, h, w, roughness=1.2, finest=3) * np.float32(rng.uniform(0, 3) / k)
    cells = np.sin(u * k) * np.sin(v * k2)
    return np.clip(cells * np.float32(rng.uniform(3, 20)), -1, 1) * np.float32(0.5) + np.float32(0.5)


def _field_gradient(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    if rng.random() < 0.5:
        u, _ = _rotated(rng, h, w)
        ramp = u
    else:
        x, y = _coords(h, w)
        cx, cy = rng.uniform(-0.2, 1.2) * w, rng.uniform(-0.2, 1.2) * h
        ramp = np.sqrt((x - np.float32(cx)) ** 2 + (y - np.float32(cy)) ** 2)
    ramp = cv2.normalize(np.ascontiguousarray(ramp, np.float32), None, 0.0, 1.0, cv2.NORM_MINMAX)
    detail = pyramid_noise(rng, h, w, roughness=float(rng.uniform(0.3, 0.9)))
    mix = np.float32(rng.uniform(0.15, 0.6))
    return ramp * (1 - mix) + detail * mix


def _draw_clutter(rng: np.random.Generator, img: np.ndarray, n: int, r_min: float, r_max: float,
                  large_first: bool = False) -> None:
    """Draw ``n`` random opaque shapes with hard (anti-aliased) edges onto ``img`` uint8 RGBA ``[h, w, 4]``, in place.

    Radii follow the scale-invariant density ``p(r) ~ r**-3`` on [r_min, r_max] (the "dead leaves"
    model of natural-image statistics); shapes are discs, thick lines, rectangles and polygons with
    colours from one random palette, jittered.
    """
    h, w = img.shape[:2]
    palette = random_colours(rng, int(rng.integers(3, 9)))
    colours = np.full((n, 4), 255.0)
    colours[:, :3] = (palette[rng.integers(0, len(palette), n)] * rng.uniform(0.8, 1.2, (n, 1))).clip(0, 255)
    colours = colours.tolist()
    centres = (rng.random((n, 2)) * (w, h)).astype(np.int32).tolist()
    ratio = (r_min / r_max) ** 2
    radii = np.maximum(1, r_min / np.sqrt(1 - rng.random(n) * (1 - ratio))).astype(np.int32)
    if large_first:
        radii = np.sort(radii)[::-1]
    offsets = (rng.uniform(-2, 2, (n, 2)) * radii[:, None]).astype(np.int32).tolist()
    kinds = rng.integers(0, 4, n).tolist()
    thickness = np.maximum(1, radii * rng.uniform(0.05, 0.3, n)).astype(np.int32).tolist()
    angles = np.sort(rng.uniform(0, 2 * np.pi, (n, 5)), axis=1)
    polys = (np.stack([np.cos(angles), np.sin(angles)], -1) * radii[:, None, None]).astype(np.int32)
    for i in range(n):
        (cx, cy), (dx, dy), r, colour = centres[i], offsets[i], int(radii[i]), colours[i]
        if kinds[i] == 0:
            cv2.circle(img, (cx, cy), r, colour, -1, cv2.LINE_AA)
        elif kinds[i] == 1:
            cv2.line(img, (cx, cy), (cx + dx, cy + dy), colour, thickness[i], cv2.LINE_AA)
        elif kinds[i] == 2:
            cv2.rectangle(img, (cx, cy), (cx + dx // 2, cy + dy // 2), colour, -1)
        else:
            cv2.fillPoly(img, [polys[i] + (cx, cy)], colour, cv2.LINE_AA)


def _dead_leaves(rng: np.random.Generator, img: np.ndarray, max_shapes: int = 110) -> None:
    """Cover ``img`` one to three times over with at most ``max_shapes`` shapes, large ones first."""
    h, w = img.shape[:2]
    coverage = rng.uniform(1.0, 3.0)
    r_max = max(3.0, min(h, w) / 3)
    # Smallest radius such that max_shapes shapes reach the coverage: E[pi r^2] = 2 pi r_min^2 ln(r_max / r_min).
    r_min = min(r_max / 2, max(1.0, float(np.sqrt(coverage * h * w / (max_shapes * 2 * np.pi * 3.0)))))
    mean_area = 2 * np.pi * r_min ** 2 * np.log(r_max / r_min) / (1 - (r_min / r_max) ** 2)
    _draw_clutter(rng, img, int(min(max_shapes, coverage * h * w / mean_area)), r_min, r_max, large_first=True)


_FIELDS = {"noise": _field_noise, "stripes": _field_stripes, "checkers": _field_checkers,
           "gradient": _field_gradient, "clutter": _field_noise}


def _modulation(rng: np.random.Generator, h: int, w: int) -> np.ndarray | None:
    """Smooth colour variation times soft shading, uint8 ``[h, w, 4]`` with 128 = 1 (alpha kept), or None."""
    tinted, shaded = rng.random() < 0.7, rng.random() < 0.6
    if not (tinted or shaded):
        return None
    sh, sw = max(2, h // 8), max(2, w // 8)
    mod = np.ones((sh, sw, 4), np.float32)
    if tinted:  # colour variation over about 48-pixel cells
        tint = rng.random((max(2, h // 48), max(2, w // 48), 3), dtype=np.float32) - np.float32(0.5)
        tint *= np.float32(rng.uniform(0.1, 0.4))
        mod[..., :3] += cv2.resize(tint, (sw, sh), interpolation=cv2.INTER_CUBIC)
    if shaded:  # brightness over a few large cells
        cells = int(rng.integers(2, 6))
        shade = rng.uniform(-1, 1, (cells, cells)).astype(np.float32) * np.float32(rng.uniform(0.2, 0.6))
        mod[..., :3] *= (1 + cv2.resize(shade, (sw, sh), interpolation=cv2.INTER_CUBIC))[..., None]
    small = cv2.convertScaleAbs(np.maximum(mod, 0, out=mod), alpha=128.0)
    return cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)


def procedural_texture(rng: np.random.Generator, h: int, w: int, kind: str) -> np.ndarray:
    """One procedural texture of recipe ``kind`` (one of :data:`TEXTURES`): uint8 RGBA ``[h, w, 4]``, alpha 255.

    Example:
        >>> tex = procedural_texture(np.random.default_rng(0), 64, 96, "stripes")
        >>> tex.shape, tex.dtype, int(tex[..., 3].min())
        ((64, 96, 4), dtype('uint8'), 255)
    """
    # Half the textures get their base (field and colours) at half resolution, upsampled: cheaper,
    # and a softer base under the full-resolution shapes and grain drawn next.
    coarse = min(h, w) >= 32 and rng.random() < 0.3
    bh, bw = ((h + 1) // 2, (w + 1) // 2) if coarse else (h, w)
    field = _FIELDS[kind](rng, bh, bw)
    if rng.random() < 0.75:  # fine grain, in the units of the colour ramp
        g = rng.uniform(0.01, 0.1)
        field = cv2.addWeighted(field, 1 - 2 * g, white_noise(rng, bh, bw), 2 * g, g)
    idx = cv2.convertScaleAbs(field, alpha=255.0)
    rgb = colour_lut(rng)[idx].view(np.uint8).reshape(bh, bw, 4)
    if coarse:
        rgb = cv2.resize(rgb, (w, h), interpolation=cv2.INTER_LINEAR)
    if kind == "clutter":
        _dead_leaves(rng, rgb)
    elif rng.random() < 0.25:  # a few scattered objects
        side = min(h, w)
        _draw_clutter(rng, rgb, int(rng.integers(3, 8) + h * w * rng.uniform(0.1, 1) / 1e4), 0.01 * side + 1,
                      0.1 * side + 2)
    mod = _modulation(rng, h, w)
    if mod is not None:
        rgb = cv2.multiply(rgb, mod, scale=1 / 128)
    if rng.random() < 0.5:  # grain over everything, drawn shapes included
        gain = float(rng.uniform(1, 6)) / NOISE_BANK_STD
        rgb = cv2.addWeighted(rgb, 1.0, gaussian_noise_u8(rng, h, w), gain, -128.0 * gain)
    return rgb
