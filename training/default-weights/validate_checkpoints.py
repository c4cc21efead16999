"""Validate training checkpoints (or weights files) on the selection splits, as training validates.

Used for the A/B runs of training/default-weights/ab.md: every arm's checkpoints are measured on
the same fixed splits, whatever the run itself validated on. A checkpoint holding a weight average
(``optim.ema_decay > 0``) is measured with the average unless ``--raw``; ``--refine-passes 1 2 3``
measures each file with that many passes of the 1/8 refinement (``NeuFlow.refine_passes``; NeuFlow v1
only: a NeuFlow v2 file runs its own default iteration counts).

    python training/default-weights/validate_checkpoints.py runs/ab1-*/checkpoints/step_*.pt \\
        --json runs/ab1.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import torch

from neuflow.data.registry import DATASETS, VALIDATION, DatasetSpec
from neuflow.hub.checkpoint import model_from_config, read_checkpoint, trained_state
from neuflow.train.config import DataConfig, ValConfig
from neuflow.train.data import build_val_sets
from neuflow.train.validate import selection_score, validate


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoints", nargs="+", help="training checkpoints or weights files")
    parser.add_argument("--sets", nargs="+", default=["synthetic_default", "stereo", "rigid", "motorcycle"])
    parser.add_argument("--select", nargs="+", default=["synthetic_default", "stereo", "rigid"],
                        help="the sets of select/score")
    parser.add_argument("--count", type=int, default=64, help="pairs of each synthetic and the rigid split")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--raw", action="store_true", help="measure the trained weights, not their average")
    parser.add_argument("--refine-passes", type=int, nargs="+", default=[None],
                        help="passes of the 1/8 refinement to measure (default: what each file says)")
    parser.add_argument("--json", help="write the results here (a list of rows)")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    # --count: pairs of every set whose dataset is generated (the presets' own sizes and seeds)
    val = ValConfig(sets=tuple(DatasetSpec(name, options={"count": args.count})
                               if name in VALIDATION and "count" in DATASETS[VALIDATION[name].dataset].options
                               else name
                               for name in args.sets))
    sets = build_val_sets(val, DataConfig())
    rows = []
    for path, passes in ((p, n) for p in args.checkpoints for n in args.refine_passes):
        ckpt = read_checkpoint(path)
        state = ckpt["model"] if args.raw else trained_state(ckpt)
        model = model_from_config(ckpt.get("model_config") or {}, state, source=path).eval()
        if passes is not None:
            if not hasattr(model, "refine_passes"):
                parser.error(f"--refine-passes is a NeuFlow v1 count; {path} holds a {type(model).__name__}")
            model.refine_passes = passes
        t0 = time.monotonic()
        metrics, _ = validate(model, sets)
        if all(f"{s}/epe" in metrics for s in args.select):
            metrics["select/score"] = selection_score(metrics, tuple(args.select))
        row = {"checkpoint": path, "step": ckpt.get("step"), "weights": "ema" if state is ckpt.get("ema") else "raw",
               "refine_passes": getattr(model, "refine_passes", None), **metrics, "seconds": round(time.monotonic() - t0, 1)}
        rows.append(row)
        print(json.dumps({k: round(v, 4) if isinstance(v, float) else v for k, v in row.items()
                          if not k.endswith(("fl_all", "outlier_3px"))}), flush=True)
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(rows, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
