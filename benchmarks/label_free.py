"""How often the label-free declaration was wrong, against the ground truth of the same runs.

    python benchmarks/label_free.py multirun/DATE/TIME [more sweep dirs]

For every configuration (a job's overrides minus ``seed``) of the sweeps: the evaluations that
declared recovery while the ground-truth criterion failed at the same step (wrong declarations),
the runs with any, the runs that recovered at the end without being declared (missed), and the
budget ``stop=declared`` would have used (the first declaring evaluation: runs are deterministic,
so a budget run up to that step is the stopped run) against the steps to recovery.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from gsrl.report import configurations, job_dirs, read_job


def run_figures(job) -> dict:
    """One run: its declaring evaluations, the wrong ones, and its first declaration."""
    rows = job.rows
    declared = [r for r in rows if r.get("label_free/declared") == 1.0]
    wrong = [r for r in declared if r.get("eval/recovered") != 1.0]
    return {
        "declared": len(declared),
        "wrong": len(wrong),
        "first_declared": declared[0]["env_steps"] if declared else None,
        "declared_at_end": bool(job.summary.get("declared_recovered")),
        "recovered_at_end": bool(job.summary.get("recovered_at_end")),
        "steps_to_recovery": job.summary.get("steps_to_recovery"),
    }


def configuration_line(label: str, runs: list[dict]) -> str:
    """A markdown row: runs, evaluations declared (wrong), runs with a wrong declaration, recall at
    the end, and stop=declared's median budget over the median steps to recovery."""
    recovered = [r for r in runs if r["recovered_at_end"]]
    recall = sum(r["declared_at_end"] for r in recovered)
    firsts = [r["first_declared"] for r in runs if r["first_declared"] is not None]
    steps = [r["steps_to_recovery"] for r in runs if r["steps_to_recovery"] is not None]
    ratio = f"{np.median(firsts) / np.median(steps):.2f}" if firsts and steps else "n/a"
    return (
        f"| `{label}` | {len(runs)} | {sum(r['declared'] for r in runs)} ({sum(r['wrong'] for r in runs)}) "
        f"| {sum(r['wrong'] > 0 for r in runs)} | {sum(r['declared_at_end'] and not r['recovered_at_end'] for r in runs)} "
        f"| {recall}/{len(recovered)} | {np.median(firsts) if firsts else 'never'} | {ratio} |"
    )


def main(sweeps: list[str]) -> str:
    jobs = [read_job(d) for sweep in sweeps for d in job_dirs(Path(sweep))]
    jobs = [j for j in jobs if j.summary is not None and j.summary.get("status") == "finished"]
    lines = [
        "| configuration | runs | evaluations declared (wrong) | runs with a wrong declaration "
        "| declared at the end, not recovered | recovered at the end and declared | median first "
        "declaration | ÷ median steps to recovery |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for label, group in configurations(jobs).items():
        lines.append(configuration_line(label, [run_figures(j) for j in group]))
    table = "\n".join(lines)
    print(table)
    return table


if __name__ == "__main__":
    main(sys.argv[1:])
