"""A/B 11's table: each validated checkpoint with the CPU time its arm had used when it was written.

    python training/default-weights/ab_cpu_table.py runs/ab-v1v2/cpu.log runs/ab-v1v2/v1.json runs/ab-v1v2/v2.json

The JSON files are validate_checkpoints.py's ``--json`` rows; the arm of a row is the name of the
folder above its ``checkpoints/`` (``v1``, ``v2``), the name cpu_watch.py logged it under. A
checkpoint's CPU time is interpolated in the log at the file's modification time.
"""

from __future__ import annotations

import bisect
import json
import os
import sys
from pathlib import Path

SETS = ("synthetic_default", "stereo", "rigid", "motorcycle")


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


def main(argv: list[str]) -> int:
    samples: dict[str, list[tuple[float, float]]] = {}
    for line in Path(argv[0]).read_text().splitlines():
        t, name, cpu = line.split()
        samples.setdefault(name, []).append((float(t), float(cpu)))
    print("| arm | step | CPU h | " + " | ".join(SETS) + " | score |")
    print("| --- | --- | --- | " + " | ".join("---" for _ in SETS) + " | --- |")
    for path in argv[1:]:
        for row in json.loads(Path(path).read_text()):
            ckpt = Path(row["checkpoint"])
            arm = ckpt.parent.parent.name
            hours = cpu_at(samples[arm], os.path.getmtime(ckpt)) / 3600
            cells = [f"{row[f'{s}/epe']:.2f} / {row[f'{s}/outlier_1px']:.1f}" for s in SETS]
            print(f"| {arm} | {row['step']} | {hours:.2f} | " + " | ".join(cells) + f" | {row['select/score']:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
