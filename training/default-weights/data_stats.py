"""Where a training distribution puts its pixels, beside the Motorcycle pair (docs/data.md, phase 6).

For each source: the share of pixels whose motion is stereo-like (|v| < 0.5 px and |u| >= 1 px),
in magnitude bands, and near a motion boundary (within 4 px of two neighbouring pixels whose flows
differ by more than 1 px). Motorcycle is measured at full size and at the training crop's scale.

    python training/default-weights/data_stats.py --config configs/synthetic_v6.yaml --count 200
"""

from __future__ import annotations

import argparse
import json
import sys

import cv2
import numpy as np

from neuflow.data.synthetic import SyntheticFlowDataset
from neuflow.train import load_config
from neuflow.train.data import synthetic_config

BANDS = ((0, 2), (2, 10), (10, 30), (30, 60), (60, 1e9))


def pixel_shares(flows: list[np.ndarray], valids: list[np.ndarray]) -> dict[str, float]:
    """Shares (percent of valid pixels) of the module docstring's categories over ``flows`` ``[H, W, 2]``."""
    counts: dict[str, float] = {"stereo_like": 0, "boundary": 0, **{f"{lo}-{hi:g}px": 0 for lo, hi in BANDS}}
    total = 0
    for flow, valid in zip(flows, valids):
        mag = np.hypot(flow[..., 0], flow[..., 1])
        jump = np.zeros(mag.shape, bool)
        dx = np.abs(np.diff(flow, axis=1)).max(-1) > 1.0
        dy = np.abs(np.diff(flow, axis=0)).max(-1) > 1.0
        jump[:, 1:] |= dx
        jump[1:, :] |= dy
        near = cv2.dilate(jump.astype(np.uint8), np.ones((9, 9), np.uint8)) > 0
        total += int(valid.sum())
        counts["stereo_like"] += int((valid & (np.abs(flow[..., 1]) < 0.5) & (np.abs(flow[..., 0]) >= 1)).sum())
        counts["boundary"] += int((valid & near).sum())
        for lo, hi in BANDS:
            counts[f"{lo}-{hi:g}px"] += int((valid & (mag >= lo) & (mag < hi)).sum())
    return {k: round(100.0 * v / max(total, 1), 1) for k, v in counts.items()}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", action="append", default=[], help="training configs (synthetic data)")
    parser.add_argument("--count", type=int, default=100)
    args = parser.parse_args(argv)
    rows = {}
    from neuflow.data.motorcycle import Motorcycle

    _, _, flow, valid = Motorcycle()[0]
    rows["motorcycle (full size)"] = pixel_shares([flow.permute(1, 2, 0).numpy()], [valid.numpy() > 0.5])
    for path in args.config:
        cfg = load_config(path)
        ds = SyntheticFlowDataset(args.count, size=tuple(cfg.data.crop), seed=123, config=synthetic_config(cfg.data))
        samples = [ds.sample(i) for i in range(args.count)]
        rows[path] = pixel_shares([s["flow"] for s in samples], [s["valid"] for s in samples])
    print(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
