"""A/B 11's table: each validated checkpoint with the CPU time its arm had used when it was written.

    python training/default-weights/ab_cpu_table.py runs/ab-v1v2/cpu.log runs/ab-v1v2/v1.json runs/ab-v1v2/v2.json

The JSON files are validate_checkpoints.py's ``--json`` rows, or a run's ``log.jsonl`` (its
validation rows: the last step's, which the trainer runs on the same splits); the arm of a row is
the name of the folder above its ``checkpoints/`` (``v1``, ``v2``), the name cpu_watch.py logged it
under. A checkpoint's CPU time is interpolated in the log at the file's modification time; the
score is the mean of ``epe + outlier_1px / 100`` over synthetic_default, stereo and rigid.
"""

from __future__ import annotations

import bisect
import json
import os
import sys
from pathlib import Path

SETS = ("synthetic_default", "stereo", "rigid", "motorcycle")
SCORED = SETS[:3]


def score(row: dict) -> float:
    return sum(row[f"{s}/epe"] + row[f"{s}/outlier_1px"] / 100 for s in SCORED) / len(SCORED)


def cpu_at(log: list[tuple[float, float]], when: float) -> float:
    """Linear interpolation of ``(unix time, cpu seconds)`` samples at ``when``."""
    times = [t for t, _ in log]
    i = bisect.bisect_left(times, when)
    if i == 0:
        return log[0][1]
    if i == len(log):
        return log[-1][1]
    (t0, c0), (t1, c1) = log[i - 1], log[i]
    return c0 + (c1 - c0) * (when - t0) / max(t1 - t0, 1e-9)


def rows_of(path: Path) -> list[dict]:
    """validate_checkpoints.py's rows, or a run log's validation rows in that form."""
    if path.suffix == ".json":
        return json.loads(path.read_text())
    rows = [json.loads(line) for line in path.read_text().splitlines() if '"kind": "val"' in line]
    return [{**row, "checkpoint": str(path.parent / "checkpoints" / f"step_{row['step']:08d}.pt")} for row in rows]


def main(argv: list[str]) -> int:
    samples: dict[str, list[tuple[float, float]]] = {}
    for line in Path(argv[0]).read_text().splitlines():
        t, name, cpu = line.split()
        samples.setdefault(name, []).append((float(t), float(cpu)))
    print("| arm | step | CPU h | " + " | ".join(SETS) + " | score |")
    print("| --- | --- | --- | " + " | ".join("---" for _ in SETS) + " | --- |")
    for path in argv[1:]:
        for row in rows_of(Path(path)):
            ckpt = Path(row["checkpoint"])
            arm = ckpt.parent.parent.name
            hours = cpu_at(samples[arm], os.path.getmtime(ckpt)) / 3600
            cells = [f"{row[f'{s}/epe']:.2f} / {row[f'{s}/outlier_1px']:.1f}" for s in SETS]
            print(f"| {arm} | {row['step']} | {hours:.2f} | " + " | ".join(cells) + f" | {score(row):.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
