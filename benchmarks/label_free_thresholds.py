"""The label-free declaration under other thresholds, re-derived from logged runs (no rerun needed).

    python benchmarks/label_free_thresholds.py 'LABEL=DIR[,DIR...]' ... [--floors 0.004 0.005] [--slack 2]

Each evaluation's declaration is recomputed by benchmarks/label_free.py's rule from the logged
``label_free/*`` signals (the median pair's residual since session 35), once per ``FIT_FLOOR``
given, with ``FIT_SLACK`` = ``--slack`` (defaults: today's, gsrl.confidence's, as are the other
constants):
per group of dirs, the declaring evaluations and the wrong ones, the runs with a wrong declaration,
and the recovered runs declared at the end (recall).
"""

from __future__ import annotations

import argparse

import label_free as lf

from gsrl.confidence import FIT_FLOOR, FIT_SLACK


def group_cells(jobs: list) -> str:
    """Declared (wrong) evaluations, runs with a wrong declaration, recall: one table's cells."""
    runs = [lf.run_figures(j) for j in jobs]
    recovered = [r for r in runs if r["recovered_at_end"]]
    declared, wrong = sum(r["declared"] for r in runs), sum(r["wrong"] for r in runs)
    wrong_runs = sum(r["wrong"] > 0 for r in runs)
    recall = sum(r["declared_at_end"] for r in recovered)
    return f"{declared} ({wrong}) | {wrong_runs}/{len(runs)} | {recall}/{len(recovered)}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("groups", nargs="+", help="LABEL=DIR[,DIR...]")
    parser.add_argument("--floors", nargs="+", type=float, default=[FIT_FLOOR], help="FIT_FLOOR values")
    parser.add_argument("--slack", type=float, default=FIT_SLACK, help="FIT_SLACK")
    args = parser.parse_args()
    lf.FIT_SLACK = args.slack
    groups = {g.split("=", 1)[0]: lf.finished_jobs(g.split("=", 1)[1].split(",")) for g in args.groups}
    rule = f"{args.slack:g} × floor +"
    header = " | ".join(f"{rule} {f}: declared (wrong) | runs wrong | recall" for f in args.floors)
    print(f"| group | {header} |\n|---|" + "---|---|---|" * len(args.floors))
    for label, jobs in groups.items():
        cells = []
        for floor in args.floors:
            lf.FIT_FLOOR = floor
            cells.append(group_cells(jobs))
        print(f"| {label} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
