"""Whether two sets of runs give the same numbers, bit for bit (a restructure's acceptance).

    python benchmarks/compare_runs.py BEFORE_DIR AFTER_DIR

Each dir holds run dirs of the same names (e.g. one per preset × configuration). Compared: every
``summary.json`` key but the clock, the output dir and the config, and every ``metrics.csv`` cell but
the wall-time column, as text (full float repr).
"""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

CLOCK = {"wall_s", "env_steps_per_s", "output_dir", "config"}


def rows(run: Path) -> list[dict]:
    with (run / "metrics.csv").open() as fh:
        return [{k: v for k, v in r.items() if not k.startswith("time/")} for r in csv.DictReader(fh)]


def compare(before: Path, after: Path) -> bool:
    """Print one line per run and return whether every run is identical."""
    same = True
    for run in sorted(p for p in before.iterdir() if p.is_dir()):
        a, b = (
            json.loads((run / "summary.json").read_text()),
            json.loads((after / run.name / "summary.json").read_text()),
        )
        keys = (set(a) | set(b)) - CLOCK
        differing = sorted(k for k in keys if a.get(k) != b.get(k))
        rows_same = rows(run) == rows(after / run.name)
        same &= not differing and rows_same
        print(
            f"{run.name}: {len(keys)} summary keys, differing: {differing or 'none'}; "
            f"metrics.csv identical: {rows_same}"
        )
    print("ALL IDENTICAL" if same else "DIFFERENCES")
    return same


if __name__ == "__main__":
    sys.exit(0 if compare(Path(sys.argv[1]), Path(sys.argv[2])) else 1)
