"""How often the label-free declaration was wrong, against the ground truth of the same runs.

    python benchmarks/label_free.py multirun/DATE/TIME [more sweep dirs, or gsrl.bench --out dirs]

The declaration is re-derived from each evaluation's logged signals (``label_free/fit_residual``,
``floor``, ``drift``, ``alarm``) with gsrl.confidence's current thresholds, so runs logged under
other thresholds are judged by today's rule (runs logged before 2026-12-24 logged the RMS over probe
pairs as ``residual`` and ``floor``, not today's median pair: rerun those; runs logged before
session 38 have no ``fit_residual``, whose switched pairs they did not read: their ``residual``
stands in). Per configuration (a job's overrides minus ``seed``): the evaluations that declared
recovery while the ground-truth criterion failed at the same step (wrong declarations), the runs
with any, the runs declared at the end but not recovered, the recovered runs that were declared at
the end (recall), and the budget ``stop=declared`` uses (the first declaring evaluation: runs are
deterministic, so the budget run up to that step is the stopped run) against the steps to recovery.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

from gsrl.confidence import FIT_FLOOR, FIT_SLACK, STABLE, STREAK, fit_allowance
from gsrl.report import Job, configurations, job_dirs, read_job


def declarations(rows: list[dict]) -> list[bool]:
    """Per evaluation, whether today's rule declares: fit and stability met and no alarm, STREAK in a row."""
    flags, streak = [], 0
    for r in rows:
        residual = r.get("label_free/fit_residual", r.get("label_free/residual", math.nan))
        drift = r.get("label_free/drift", math.nan)
        allowed = fit_allowance(r.get("label_free/floor", 0.0), FIT_FLOOR, FIT_SLACK)
        met = residual <= allowed and drift <= STABLE and r.get("label_free/alarm") == 0.0
        streak = streak + 1 if met else 0
        flags.append(streak >= STREAK)
    return flags


def run_figures(job) -> dict:
    """One run: its declaring evaluations, the wrong ones, its first declaration and its outcome."""
    flags = declarations(job.rows)
    declared = [r for f, r in zip(flags, job.rows) if f]
    return {
        "declared": len(declared),
        "wrong": sum(r.get("eval/recovered") != 1.0 for r in declared),
        "first_declared": declared[0]["env_steps"] if declared else None,
        "declared_at_end": bool(flags and flags[-1]),
        "recovered_at_end": bool(job.summary.get("recovered_at_end")),
        "steps_to_recovery": job.summary.get("steps_to_recovery"),
    }


def configuration_row(label: str, runs: list[dict]) -> str:
    """A markdown row of the table :func:`main` prints."""
    recovered = [r for r in runs if r["recovered_at_end"]]
    firsts = [r["first_declared"] for r in runs if r["first_declared"] is not None]
    steps = [r["steps_to_recovery"] for r in runs if r["steps_to_recovery"] is not None]
    ratio = f"{np.median(firsts) / np.median(steps):.2f}" if firsts and steps else "n/a"
    cells = [
        f"`{label}`",
        str(len(runs)),
        f"{sum(r['declared'] for r in runs)} ({sum(r['wrong'] for r in runs)})",
        str(sum(r["wrong"] > 0 for r in runs)),
        str(sum(r["declared_at_end"] and not r["recovered_at_end"] for r in runs)),
        f"{sum(r['declared_at_end'] for r in recovered)}/{len(recovered)}",
        f"{np.median(firsts):.0f}" if firsts else "never",
        ratio,
    ]
    return "| " + " | ".join(cells) + " |"


HEADER = (
    "| configuration | runs | evaluations declared (wrong) | runs with a wrong declaration "
    "| declared at the end, not recovered | recovered at the end and declared | median first declaration "
    "| ÷ median steps to recovery |\n|---|---|---|---|---|---|---|---|"
)


def bench_jobs(out: Path) -> list[Job]:
    """The jobs of a ``gsrl.bench`` output dir (``<configuration>/seed<N>/``, no ``.hydra``), each
    labelled by its configuration's dir name."""
    summaries = sorted(out.glob("**/seed*/summary.json"))
    return [
        read_job(s.parent, overrides=[f"bench={s.parent.parent.name}"])
        for s in summaries
        if not (s.parent / ".hydra").is_dir()
    ]


def finished_jobs(sweeps: list[str]) -> list[Job]:
    """Every finished job under the dirs: Hydra sweeps and ``gsrl.bench`` outputs alike."""
    jobs = [read_job(d) for sweep in sweeps for d in job_dirs(Path(sweep))]
    jobs += [j for sweep in sweeps for j in bench_jobs(Path(sweep))]
    return [j for j in jobs if j.summary is not None and j.summary.get("status") == "finished"]


def main(sweeps: list[str]) -> str:
    """Print and return the table over every finished job of the sweeps."""
    jobs = finished_jobs(sweeps)
    rows = [
        configuration_row(label, [run_figures(j) for j in group])
        for label, group in configurations(jobs).items()
    ]
    table = "\n".join([HEADER, *rows])
    print(table)
    return table


if __name__ == "__main__":
    main(sys.argv[1:])
