"""Human-readable results: the one-run summary ``launch.py`` prints, and the report on a whole sweep.

    python -m gsrl.report multirun/DATE/TIME     # any sweep dir: basic, joblib, submitit or optuna

reads every job's ``.hydra/overrides.yaml``, ``summary.json``, ``metrics.csv`` and
``policy_maps.npz`` and writes beside them: ``report.md`` (one table row per configuration, the same
figures in ``report.json``), ``return_vs_env_steps.png``, ``return_vs_episodes.png`` and
``policy_maps_<configuration>.png``.
A configuration is a job's overrides minus ``seed``; only files are read, so it works offline.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from hydra.experimental.callback import Callback
from omegaconf import DictConfig


def print_summary(summary: dict[str, Any]) -> None:
    """The few numbers a user wants after a run, and where the rest is."""
    fmt = lambda v, spec: "n/a" if v is None else format(v, spec)  # noqa: E731
    steps = summary.get("steps_to_recovery")
    print(
        f"[gsrl] {summary['status']}: source return {fmt(summary['source_return'], '.1f')}, "
        f"final return {fmt(summary['final_return'], '.1f')}, "
        f"agreement {fmt(summary['final_agreement'], '.3f')}, "
        f"steps to recovery {'never' if steps is None else steps}, "
        f"recovered at end {summary['recovered_at_end']}, "
        f"{fmt(summary['env_steps_per_s'], '.0f')} env steps/s\n"
        f"[gsrl] outputs: {summary['output_dir']}"
    )


@dataclass
class Job:
    """One job of a sweep, as it left its output dir (``summary`` is None if it died before logging)."""

    dir: Path
    overrides: list[str]
    summary: dict[str, Any] | None
    rows: list[dict[str, float]] = field(default_factory=list)

    @property
    def failed(self) -> bool:
        return self.summary is None or self.summary["status"] == "failed"

    @property
    def seed(self) -> int:
        return int(self.summary["config"]["seed"]) if self.summary else -1


def job_dirs(sweep: Path) -> list[Path]:
    """Every Hydra job dir under ``sweep`` (it holds ``.hydra/overrides.yaml``), in job order."""
    dirs = [p.parent.parent for p in sweep.glob("**/.hydra/overrides.yaml")]
    return sorted(dirs, key=lambda d: [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", str(d))])


BOOLEANS = {"True": 1.0, "False": 0.0}


def cell(value: str | None) -> float:
    """A metrics.csv cell as a number: booleans as 0/1, empty cells (no update yet) as NaN."""
    if value in ("", None):
        return math.nan
    return BOOLEANS[value] if value in BOOLEANS else float(value)


def read_job(path: Path, rows: bool = True) -> Job:
    """A job's overrides, summary and (``rows``) evaluation rows from metrics.csv."""
    overrides = yaml.safe_load((path / ".hydra" / "overrides.yaml").read_text()) or []
    summary_file = path / "summary.json"
    summary = json.loads(summary_file.read_text()) if summary_file.is_file() else None
    job = Job(path, [str(o) for o in overrides], summary)
    if rows and (path / "metrics.csv").is_file():
        with (path / "metrics.csv").open() as fh:
            job.rows = [{k: cell(v) for k, v in r.items()} for r in csv.DictReader(fh)]
    return job


def configurations(jobs: list[Job]) -> dict[str, list[Job]]:
    """Jobs grouped by their overrides minus ``seed`` and the keys that change no number (those a
    resumed job may change), labelled by the overrides that differ."""
    from gsrl.checkpoint import RESUMABLE_CHANGES

    ignored = lambda o: o.split("=")[0].lstrip("+~").split(".")[0] in ("seed", *RESUMABLE_CHANGES)  # noqa: E731
    keys = [[o for o in j.overrides if not ignored(o)] for j in jobs]
    common = set.intersection(*(set(k) for k in keys)) if keys else set()
    groups: dict[str, list[Job]] = {}
    for job, key in zip(jobs, keys):
        label = ",".join(o for o in key if o not in common) or ",".join(key) or "defaults"
        groups.setdefault(label, []).append(job)
    return {label: sorted(group, key=lambda j: j.seed) for label, group in groups.items()}


def curve(jobs: list[Job], x_key: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean and std of ``eval/return`` over seeds on the union of their x values (each within its range)."""
    runs = [j.rows for j in jobs if j.rows]
    if not runs:
        return np.array([]), np.array([]), np.array([])
    xs = np.unique(np.concatenate([[r[x_key] for r in rows] for rows in runs]))
    ys = np.full((len(runs), len(xs)), np.nan)
    for i, rows in enumerate(runs):
        x, y = np.array([r[x_key] for r in rows]), np.array([r["eval/return"] for r in rows])
        inside = (xs >= x.min()) & (xs <= x.max())
        ys[i, inside] = np.interp(xs[inside], x, y)
    return xs, np.nanmean(ys, axis=0), np.nanstd(ys, axis=0)


def plot_returns(groups: dict[str, list[Job]], x_key: str, x_label: str, path: Path) -> Path:
    """Evaluation return against ``x_key``, mean ± std over seeds, one line per configuration."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.2))
    for label, jobs in groups.items():
        x, mean, std = curve(jobs, x_key)
        (line,) = ax.plot(x, mean, label=f"{label} ({len(jobs)} seeds)")
        ax.fill_between(x, mean - std, mean + std, color=line.get_color(), alpha=0.2)
    sources = [j.summary["source_return"] for js in groups.values() for j in js if j.summary]
    if sources:
        ax.axhline(float(np.mean(sources)), color="black", ls="--", lw=1, label="source policy π")
    ax.set_xlabel(x_label)
    ax.set_ylabel("evaluation return (mean ± std over seeds)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_policy_maps(label: str, jobs: list[Job], path: Path) -> Path | None:
    """The first seed's source-policy map next to its maps at every logged checkpoint (figure 7)."""
    from gsrl.plots import save_policy_maps
    from gsrl.specs import env_spec

    job = next((j for j in jobs if (j.dir / "policy_maps.npz").is_file()), None)
    if job is None:
        return None
    with np.load(job.dir / "policy_maps.npz") as data:
        maps = [(title, data[title]) for title in data.files if title != "states"]
        states = data["states"]
    spec = env_spec(job.summary["config"]["env"]["id"])
    return save_policy_maps(path, spec, states, maps, title=f"{label}, seed {job.seed}")


def quartiles(values: list[float]) -> list[float] | None:
    """25th, 50th and 75th percentiles, or None when no seed got there."""
    return [float(q) for q in np.percentile(values, [25, 50, 75])] if values else None


def statistics(jobs: list[Job]) -> dict[str, Any]:
    """Per configuration: success rate, steps to recovery (median, IQR), final return/agreement, wall time."""
    done = [j.summary for j in jobs if not j.failed]
    reached = [s["steps_to_recovery"] for s in done if s["steps_to_recovery"] is not None]
    returned = [s["steps_to_return"] for s in done if s.get("steps_to_return") is not None]

    def mean_std(key: str) -> tuple[float, float] | None:
        values = [s[key] for s in done if s.get(key) is not None]
        return (float(np.mean(values)), float(np.std(values))) if values else None

    return {
        "seeds": len(jobs),
        "failed": len(jobs) - len(done),
        "recovered_at_end": sum(bool(s["recovered_at_end"]) for s in done),
        "ever_recovered": len(reached),
        "steps_to_recovery_quartiles": quartiles(reached),
        "ever_returned": len(returned),
        "steps_to_return_quartiles": quartiles(returned),
        "final_return": mean_std("final_return"),
        "final_agreement": mean_std("final_agreement"),
        "source_return": mean_std("source_return"),
        "wall_s": mean_std("wall_s"),
    }


TABLE_HEADER = (
    "| configuration | seeds | recovered at end | median steps to recovery (IQR) "
    "| median steps to return (IQR) | final return | final agreement | wall time per job (s) |"
)


def markdown_table(stats: dict[str, dict[str, Any]]) -> str:
    """One row per configuration; means ± std over the seeds that did not fail."""

    def pm(value: tuple[float, float] | None, spec: str) -> str:
        return "n/a" if value is None else f"{value[0]:{spec}} ± {value[1]:{spec}}"

    def median_iqr(q: list[float] | None, seeds: int) -> str:
        return "never" if q is None else f"{q[1]:.0f} ({q[0]:.0f}–{q[2]:.0f}), {seeds} seeds"

    lines = [TABLE_HEADER, "|---|---|---|---|---|---|---|---|"]
    for label, s in stats.items():
        steps = median_iqr(s["steps_to_recovery_quartiles"], s["ever_recovered"])
        returned = median_iqr(s["steps_to_return_quartiles"], s["ever_returned"])
        failed = f" ({s['failed']} failed)" if s["failed"] else ""
        lines.append(
            f"| `{label}` | {s['seeds']}{failed} | {s['recovered_at_end']}/{s['seeds']} | {steps} "
            f"| {returned} | {pm(s['final_return'], '.1f')} | {pm(s['final_agreement'], '.3f')} "
            f"| {pm(s['wall_s'], '.1f')} |"
        )
    return "\n".join(lines)


def retrain_ratios(stats: dict[str, dict[str, Any]]) -> list[str]:
    """For each GSRL configuration with a retraining twin (same label, method=retrain): how many times
    more env steps retraining needed to reach the source return (medians over the seeds that did)."""
    lines = []
    for label, s in stats.items():
        twin = stats.get(label.replace("method=gsrl", "method=retrain"))
        if "method=gsrl" not in label or twin is None:
            continue
        gsrl_q, retrain_q = s["steps_to_return_quartiles"], twin["steps_to_return_quartiles"]
        if gsrl_q is None or retrain_q is None:
            lines.append(f"`{label}` vs retraining: no ratio (a method never reached the source return).")
        else:
            lines.append(
                f"`{label}` vs retraining: retraining needed {retrain_q[1] / gsrl_q[1]:.1f}× the env steps "
                f"to reach the source return (median {retrain_q[1]:.0f} vs {gsrl_q[1]:.0f})."
            )
    return lines


def slug(label: str) -> str:
    """A file-name-safe version of a configuration label."""
    return re.sub(r"[^\w.=+-]+", "_", label).strip("_")[:120] or "defaults"


def write_report(sweep: Path) -> Path:
    """Figures and ``report.md`` for every configuration of a sweep dir, written into it."""
    jobs = [read_job(d) for d in job_dirs(sweep)]
    if not jobs:
        raise FileNotFoundError(f"{sweep}: no Hydra job dirs (.hydra/overrides.yaml) under it")
    groups = configurations(jobs)
    figures = [
        plot_returns(groups, "env_steps", "environment steps", sweep / "return_vs_env_steps.png"),
        plot_returns(
            groups,
            "episodes",
            "episodes (training env: adaptation or retraining)",
            sweep / "return_vs_episodes.png",
        ),
    ]
    figures += [
        f
        for label, js in groups.items()
        if (f := plot_policy_maps(label, js, sweep / f"policy_maps_{slug(label)}.png"))
    ]
    stats = {label: statistics(js) for label, js in groups.items()}
    source = [s["source_return"][0] for s in stats.values() if s["source_return"]]
    lines = [
        f"# Sweep report: {sweep}",
        "",
        f"{len(jobs)} jobs, {len(groups)} configurations (overrides minus `seed`). *Recovered at end*: "
        "return within `eval.return_tolerance` of the source policy's and agreement ≥ "
        "`eval.agreement_threshold` at the last evaluation; steps to recovery over the seeds that recovered. "
        "*Steps to return*: the first evaluation with the return criterion alone (the paper's figure 6a "
        "compares returns; a retrained policy has no agreement to meet).",
        "",
        markdown_table(stats),
        "",
        f"Source policy return: {np.mean(source):.1f}." if source else "",
        "",
        *retrain_ratios(stats),
        "",
        *[f"![{f.stem}]({f.name})" for f in figures],
    ]
    path = sweep / "report.md"
    path.write_text("\n".join(lines) + "\n")
    (sweep / "report.json").write_text(json.dumps(stats, indent=2) + "\n")
    return path


class FailedJobsCheck(Callback):
    """Hydra callback: after a sweep, name its failed jobs on stderr and exit 1 (the others ran)."""

    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        jobs = [read_job(d, rows=False) for d in job_dirs(Path(config.hydra.sweep.dir))]
        failed = [j for j in jobs if j.failed]
        if failed:
            where = ", ".join(str(j.dir) for j in failed)
            print(
                f"gsrl: error: {len(failed)} of {len(jobs)} jobs failed (see their launch.log): {where}",
                file=sys.stderr,
            )
            sys.exit(1)


def main(argv: list[str] | None = None) -> Path:
    parser = argparse.ArgumentParser(
        description="Report on a sweep dir: figures and report.md, beside the jobs."
    )
    parser.add_argument("sweep_dir", type=Path)
    args = parser.parse_args(argv)
    path = write_report(args.sweep_dir)
    print(f"[gsrl] report: {path}")
    return path


if __name__ == "__main__":
    main()
