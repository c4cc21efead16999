"""Rendering of layered synthetic scenes: warping, compositing, flow and occlusion.

Used by :mod:`neuflow.data.synthetic`. A scene is a list of :class:`Layer` (background first,
then foreground layers back to front). Poses and motions are 3x3 matrices on homogeneous pixel
coordinates with the OpenCV convention (pixel centres at integer coordinates).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import cv2
import numpy as np

from .layers import translation

_LEVELS = np.arange(256, dtype=np.float64)


@dataclass(frozen=True)
class Layer:
    """One layer of a scene: a texture patch with alpha, its placement in frame 0 and its motion."""

    rgba: np.ndarray    # uint8 [h, w, 4]: texture and alpha (all 255 for the background)
    pose0: np.ndarray   # 3x3: patch coordinates -> frame 0
    motion: np.ndarray  # 3x3: frame 0 -> frame 1


def _roi(shape: tuple[int, ...], pose: np.ndarray, size: tuple[int, int]) -> tuple[int, int, int, int] | None:
    """Bounding box ``(x0, y0, x1, y1)`` in a ``size`` frame of a patch of ``shape`` placed by ``pose``, or None."""
    h, w = size
    (a, b, c), (d, e, f), (g, k, m) = pose.tolist()
    xs, ys = [], []
    for px, py in ((0, 0), (shape[1] - 1, 0), (0, shape[0] - 1), (shape[1] - 1, shape[0] - 1)):
        den = g * px + k * py + m
        xs.append((a * px + b * py + c) / den)
        ys.append((d * px + e * py + f) / den)
    x0, x1 = max(0, math.floor(min(xs)) - 1), min(w, math.ceil(max(xs)) + 2)
    y0, y1 = max(0, math.floor(min(ys)) - 1), min(h, math.ceil(max(ys)) + 2)
    return None if x1 <= x0 or y1 <= y0 else (x0, y0, x1, y1)


def _warp(patch: np.ndarray, pose: np.ndarray, box: tuple[int, int, int, int]) -> np.ndarray:
    """Pixels of ``patch`` placed by ``pose`` (patch -> frame) inside the frame box ``(x0, y0, x1, y1)``.

    Outside the patch the border is replicated; foreground alpha is 0 there (masks have a 2-pixel empty rim).
    """
    x0, y0, x1, y1 = box
    m = translation(-x0, -y0) @ pose
    dsize = (x1 - x0, y1 - y0)
    if m[2, 0] == 0 and m[2, 1] == 0:
        return cv2.warpAffine(patch, m[:2] / m[2, 2], dsize, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return cv2.warpPerspective(patch, m, dsize, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


@functools.lru_cache(maxsize=8)
def _grid(h: int, w: int) -> np.ndarray:
    """Pixel coordinates float32 ``[h, w, 2]`` (x, y), read-only."""
    grid = np.stack(np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32)), -1)
    grid.setflags(write=False)
    return grid


def _flow_of(m: np.ndarray, box: tuple[int, int, int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Flow ``M(x) - x`` float32 ``[y1 - y0, x1 - x0]`` (u and v) at the pixels of the box ``(x0, y0, x1, y1)``."""
    x0, y0, x1, y1 = box
    x = np.arange(x0, x1, dtype=np.float32)[None, :]
    y = np.arange(y0, y1, dtype=np.float32)[:, None]
    m32 = m.astype(np.float32)
    if m[2, 0] == 0 and m[2, 1] == 0:
        m32 /= m32[2, 2]
        u = ((m32[0, 0] - 1) * x + m32[0, 2]) + m32[0, 1] * y
        v = m32[1, 0] * x + ((m32[1, 1] - 1) * y + m32[1, 2])
        return u, v
    den = m32[2, 0] * x + m32[2, 1] * y + m32[2, 2]
    return (m32[0, 0] * x + m32[0, 1] * y + m32[0, 2]) / den - x, (m32[1, 0] * x + m32[1, 1] * y + m32[1, 2]) / den - y


def _composite(region: np.ndarray, rgba: np.ndarray) -> np.ndarray:
    """Alpha-composite ``rgba`` uint8 ``[h, w, 4]`` over ``region`` uint8 ``[h, w, 4]`` in place; its alpha ``[h, w]``."""
    alpha = cv2.extractChannel(rgba, 3)
    # (a NumPy comparison: cv2.compare with a scalar fails on a 1x1 region)
    cv2.copyTo(rgba, (alpha == 255).view(np.uint8), region)
    edge = cv2.findNonZero(cv2.inRange(alpha, 1, 254))  # (x, y) of partly covered pixels, or None
    if edge is not None:
        edge = edge.reshape(-1, 2)
        xx, yy = edge[:, 0], edge[:, 1]
        a = alpha[yy, xx, None].astype(np.float32) * np.float32(1 / 255)
        under = region[yy, xx, :3].astype(np.float32)
        region[yy, xx, :3] = np.rint(under + a * (rgba[yy, xx, :3] - under)).astype(np.uint8)
    return alpha


def pose_at(layer: Layer, time: float) -> np.ndarray:
    """The layer's pose at ``time``: ``pose0`` at 0, ``motion @ pose0`` at 1, a straight-line path between."""
    if time == 0:
        return layer.pose0
    if time == 1:
        return layer.motion @ layer.pose0
    return ((1 - time) * np.eye(3) + time * layer.motion) @ layer.pose0


def render(layers: list[Layer], size: tuple[int, int], frame: float,
           gains: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Composite the scene at time ``frame`` (0 = frame 0, 1 = frame 1; other times for motion blur).

    Args:
        layers: the scene, background first.
        size: ``(H, W)``.
        frame: 0 (layers at ``pose0``), 1 (at ``motion @ pose0``) or a time in between or around
            (see :func:`pose_at`).
        gains: optional brightness factor per layer for this frame, float ``[len(layers)]``.

    Returns:
        image uint8 RGBA ``[H, W, 4]``, visible-layer labels uint8 ``[H, W]`` (0 = background), and for
        frame 0 the flow of the visible layer, float32 ``[H, W, 2]`` (None for frame 1).
    """
    h, w = size
    label = np.zeros(size, np.uint8)
    full = (0, 0, w, h)

    def placed(index: int, pose: np.ndarray, box: tuple[int, int, int, int]) -> np.ndarray:
        pixels = _warp(layers[index].rgba, pose, box)
        if gains is not None and gains[index] != 1:
            lut = np.empty((256, 1, 4), np.uint8)  # RGB times the gain, alpha unchanged
            lut[:, 0, :3] = np.clip(np.rint(_LEVELS * gains[index]), 0, 255)[:, None]
            lut[:, 0, 3] = _LEVELS
            pixels = cv2.LUT(pixels, lut)
        return pixels

    bg = layers[0]
    img = placed(0, pose_at(bg, frame), full)
    if frame == 0:
        u, v = _flow_of(bg.motion, full)  # [H, W] each, except for a motion constant along a row or column
        flow_u = u if u.shape == size else np.broadcast_to(u, size).copy()
        flow_v = v if v.shape == size else np.broadcast_to(v, size).copy()
    for index, layer in enumerate(layers[1:], start=1):
        pose = pose_at(layer, frame)
        box = _roi(layer.rgba.shape, pose, size)
        if box is None:
            continue
        roi = (slice(box[1], box[3]), slice(box[0], box[2]))
        alpha = _composite(img[roi], placed(index, pose, box))
        visible = cv2.threshold(alpha, 127, 1, cv2.THRESH_BINARY)[1].view(np.bool_)
        np.copyto(label[roi], index, where=visible)
        if frame == 0:
            u, v = _flow_of(layer.motion, box)
            np.copyto(flow_u[roi], u, where=visible)
            np.copyto(flow_v[roi], v, where=visible)
    flow = cv2.merge([flow_u, flow_v]) if frame == 0 else None
    return img, label, flow


def occlusion_mask(flow: np.ndarray, label0: np.ndarray, label1: np.ndarray) -> np.ndarray:
    """Pixels of frame 0 whose point leaves frame 1 or is covered there by a layer in front of its own."""
    h, w = label0.shape
    target = flow + _grid(h, w)
    # Nearest-neighbour lookup of the frame-1 label at x + flow; outside frame 1 reads 255 (in front of all).
    seen = cv2.remap(label1, target, None, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=255)
    return seen > label0
