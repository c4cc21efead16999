"""The default weights' learning curve over all phases: Motorcycle and held-out synthetic EPE against
cumulative steps and cumulative training hours.

    python training/default-weights/learning_curve.py -o docs/images/learning_curve.png

Reads ``phase{1,2,3a,3,4,5,6}_log.jsonl`` beside this file (validation rows; the training rows give the
wall time). Phases continue each other, so steps and hours add up; the synthetic split changed with
the phases (motion range, crop), so its curve jumps where a phase starts (phase 6 validates on the
generator-default split, ``synthetic_default``, and adds the easy rigid split). Needs matplotlib.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

HERE = Path(__file__).resolve().parent
PHASES = ("phase1", "phase2", "phase3a", "phase3", "phase4", "phase5", "phase6", "phase7", "phase8")


def curve() -> list[dict]:
    """One row per validation: phase, cumulative step and hours, Motorcycle and synthetic EPE."""
    rows, step0, hours0 = [], 0, 0.0
    for phase in PHASES:
        path = HERE / f"{phase}_log.jsonl"
        if not path.exists():
            continue
        log = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
        train = [r for r in log if r.get("kind") == "train" and "elapsed_s" in r]
        start_step = min((r["step"] for r in log if r.get("kind") in ("train", "val")), default=0)
        base = log[0].get("step", 0) if log and log[0].get("kind") == "start" else start_step
        for r in log:
            if r.get("kind") != "val":
                continue
            near = min(train, key=lambda t: abs(t["step"] - r["step"])) if train else None
            rows.append({"phase": phase, "step": step0 + r["step"] - base,
                         "hours": hours0 + (near["elapsed_s"] if near else 0.0) / 3600,
                         "motorcycle": r.get("motorcycle/epe"),
                         "synthetic": r.get("synthetic/epe", r.get("synthetic_default/epe")),
                         "rigid": r.get("rigid/epe")})
        last = max((r["step"] for r in log if "step" in r), default=base)
        step0 += last - base
        hours0 += (train[-1]["elapsed_s"] if train else 0.0) / 3600
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("-o", "--output", required=True)
    args = parser.parse_args()
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = curve()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    for ax, x in zip(axes, ("step", "hours")):
        for key, style in (("motorcycle", "o-"), ("synthetic", "s--"), ("rigid", "^-")):
            pts = [(r[x], r[key]) for r in rows if r[key] is not None]
            ax.plot([p[0] for p in pts], [p[1] for p in pts], style, ms=3, label=f"{key} EPE")
        for target, label, va in ((2.63, "DIS medium, Motorcycle full", "top"), (2.9, "Motorcycle target", "bottom"),
                                  (0.35, "rigid target", "bottom")):
            ax.axhline(target, color="grey", lw=0.8, ls=":")
            ax.text(ax.get_xlim()[1], target, label, ha="right", va=va, fontsize=7, color="grey")
        ax.set_xlabel("training steps (all phases)" if x == "step" else "training hours on 2 CPU cores")
        ax.set_yscale("log")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("EPE (px)")
    axes[0].legend()
    fig.suptitle("Default weights: held-out synthetic split, Motorcycle (full size) and the rigid split, per validation")
    fig.tight_layout()
    Path(args.output).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.output, dpi=90)
    for r in rows:
        print(json.dumps(r))


if __name__ == "__main__":
    main()
