"""One aggregation of run summaries over seeds, shared by ``gsrl.bench`` and ``gsrl.report``.

A summary is a job's ``summary.json`` dict (None for a job that died before writing one). Failed
jobs count as seeds but enter no statistic; steps are quartiles over the seeds that got there.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Any

import numpy as np

MEAN_STD_KEYS = (
    "final_return",
    "final_agreement",
    "final_balanced_agreement",
    "source_return",
    "wall_s",
    "env_steps_per_s",
)


def count(n: int, noun: str) -> str:
    """``1 seed``, ``2 seeds``: a count a reader does not have to correct."""
    return f"{n} {noun}{'' if n == 1 else 's'}"


def quartiles(values: list[float]) -> list[float] | None:
    """25th, 50th and 75th percentiles, or None when no seed got there."""
    return [float(q) for q in np.percentile(values, [25, 50, 75])] if values else None


def mean_std(values: list[float]) -> list[float] | None:
    """[mean, std] over the seeds that have a value (a list: it reads back from JSON unchanged)."""
    return [float(np.mean(values)), float(np.std(values))] if values else None


def finished(summary: dict[str, Any] | None) -> bool:
    """Whether a job's figures count: it wrote a summary and did not fail."""
    return summary is not None and summary.get("status") != "failed"


def aggregate(summaries: list[dict[str, Any] | None]) -> dict[str, Any]:
    """Per configuration: recovered at end, met the criterion at some evaluation (quartiles of the
    steps to recovery), steps to return, means ± std of final return/agreement, wall time, throughput."""
    done = [s for s in summaries if finished(s)]

    def values(key: str) -> list[Any]:
        return [s[key] for s in done if s.get(key) is not None]

    return {
        "seeds": len(summaries),
        "failed": len(summaries) - len(done),
        "recovered_at_end": sum(bool(s.get("recovered_at_end")) for s in done),
        "ever_recovered": len(values("steps_to_recovery")),
        "steps_to_recovery_quartiles": quartiles(values("steps_to_recovery")),
        "ever_returned": len(values("steps_to_return")),
        "steps_to_return_quartiles": quartiles(values("steps_to_return")),
        **{key: mean_std(values(key)) for key in MEAN_STD_KEYS},
    }


def median_iqr(q: list[float] | None, seeds: int) -> str:
    """``2000 (1500–2500), 2 seeds``; one seed has no IQR; ``never`` when no seed got there."""
    if q is None:
        return "never"
    iqr = "" if seeds == 1 else f" ({q[0]:.0f}–{q[2]:.0f})"
    return f"{q[1]:.0f}{iqr}, {count(seeds, 'seed')}"


def plus_minus(value: list[float] | None, spec: str, seeds: int) -> str:
    """``mean ± std`` over the finished seeds; the value alone for one seed (its std says nothing)."""
    if value is None:
        return "n/a"
    return f"{value[0]:{spec}}" if seeds == 1 else f"{value[0]:{spec}} ± {value[1]:{spec}}"


def finished_seeds(s: dict[str, Any]) -> int:
    """How many of a configuration's seeds its means are over."""
    return s["seeds"] - s["failed"]


Column = tuple[str, Callable[[dict[str, Any]], str]]
COLUMNS: tuple[Column, ...] = (
    ("seeds", lambda s: f"{s['seeds']}" + (f" ({s['failed']} failed)" if s["failed"] else "")),
    ("recovered at end", lambda s: f"{s['recovered_at_end']}/{s['seeds']}"),
    (
        "median steps to recovery (IQR), seeds that met the criterion at some evaluation",
        lambda s: median_iqr(s["steps_to_recovery_quartiles"], s["ever_recovered"]),
    ),
    (
        "median steps to return (IQR), seeds that met the return criterion at some evaluation",
        lambda s: median_iqr(s["steps_to_return_quartiles"], s["ever_returned"]),
    ),
    ("final return", lambda s: plus_minus(s["final_return"], ".1f", finished_seeds(s))),
    ("final agreement", lambda s: plus_minus(s["final_agreement"], ".3f", finished_seeds(s))),
    (
        "final balanced agreement",
        lambda s: plus_minus(s["final_balanced_agreement"], ".3f", finished_seeds(s)),
    ),
    ("wall time per job (s)", lambda s: plus_minus(s["wall_s"], ".1f", finished_seeds(s))),
)
THROUGHPUT: tuple[Column, ...] = (
    ("source return", lambda s: plus_minus(s["source_return"], ".1f", finished_seeds(s))),
    ("env steps/s", lambda s: plus_minus(s["env_steps_per_s"], ".0f", finished_seeds(s))),
)


def markdown_table(stats: dict[str, dict[str, Any]], columns: tuple[Column, ...] = COLUMNS) -> str:
    """One row per configuration; means ± std over the seeds that did not fail."""
    lines = [
        "| configuration | " + " | ".join(header for header, _ in columns) + " |",
        "|---" * (len(columns) + 1) + "|",
    ]
    for label, s in stats.items():
        lines.append(f"| `{label}` | " + " | ".join(cell(s) for _, cell in columns) + " |")
    return "\n".join(lines)


def twins(labels: Iterable[str], twin_of: Callable[[str], str | None]) -> dict[str, str]:
    """Each GSRL configuration whose retraining twin (``twin_of`` it, None for none) was run too."""
    labels = list(labels)
    return {label: twin for label in labels if (twin := twin_of(label)) in labels}


def median_steps_to_return(s: dict[str, Any]) -> float | None:
    """The median over the seeds that met the return criterion at some evaluation."""
    q = s["steps_to_return_quartiles"]
    return None if q is None else q[1]


def retrain_ratios(stats: dict[str, dict[str, Any]], pairs: dict[str, str]) -> dict[str, float | None]:
    """How many times more env steps retraining needed to reach the source return than GSRL (ratio of
    the medians; None when a method never got there), per GSRL configuration of ``pairs``."""
    ratios = {}
    for label, twin in pairs.items():
        gsrl, retrain = median_steps_to_return(stats[label]), median_steps_to_return(stats[twin])
        ratios[label] = None if gsrl is None or retrain is None else retrain / gsrl
    return ratios


def ratio_lines(stats: dict[str, dict[str, Any]], pairs: dict[str, str]) -> list[str]:
    """One sentence per ratio of :func:`retrain_ratios`, with the two medians."""
    lines = []
    for label, ratio in retrain_ratios(stats, pairs).items():
        if ratio is None:
            lines.append(f"`{label}` vs retraining: no ratio (a method never reached the source return).")
            continue
        gsrl, retrain = median_steps_to_return(stats[label]), median_steps_to_return(stats[pairs[label]])
        lines.append(
            f"`{label}` vs retraining: retraining needed {ratio:.1f}× the env steps "
            f"to reach the source return (median {retrain:.0f} vs {gsrl:.0f})."
        )
    return lines
