"""Human-readable results: the one-run summary ``launch.py`` prints, and the report on a whole sweep.

    python -m gsrl.report multirun/DATE/TIME     # any sweep dir: basic, joblib, submitit or optuna

reads every job's ``.hydra/overrides.yaml``, ``summary.json``, ``metrics.csv`` and
``policy_maps.npz`` and writes beside them: ``report.md`` (one table row per configuration, the same
figures in ``report.json``), ``return_vs_env_steps.png``, ``return_vs_episodes.png``,
``agreement_vs_env_steps.png`` and ``policy_maps_<configuration>.png``.
A configuration is a job's overrides minus ``seed``; only files are read, so it works offline.
At the end of every multirun, :class:`FailedJobsCheck` prints one line per job and the report's command.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import re
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import yaml
from hydra.experimental.callback import Callback
from omegaconf import DictConfig

from gsrl.aggregate import aggregate, count, markdown_table, ratio_lines, twins
from gsrl.files import atomic_write, write_json_atomic

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from gsrl.plots import Curve


def number(value: float | None, spec: str) -> str:
    """A summary's figure as printed: ``n/a`` when the run never got to it."""
    return "n/a" if value is None else format(value, spec)


def print_summary(summary: dict[str, Any]) -> None:
    """The few numbers a user wants after a run, and where the rest is."""
    steps = summary.get("steps_to_recovery")
    print(
        f"[gsrl] {summary['status']}: source return {number(summary['source_return'], '.1f')}, "
        f"final return {number(summary['final_return'], '.1f')}, "
        f"agreement {number(summary['final_agreement'], '.3f')}, "
        f"steps to recovery {'never' if steps is None else steps}, "
        f"recovered at end {summary['recovered_at_end']}, "
        f"{number(summary['env_steps_per_s'], '.0f')} env steps/s\n"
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


def read_job(path: Path, rows: bool = True, overrides: list[str] | None = None) -> Job:
    """A job's overrides (from ``.hydra``, unless given), summary and (``rows``) evaluation rows from
    metrics.csv."""
    if overrides is None:
        overrides = yaml.safe_load((path / ".hydra" / "overrides.yaml").read_text()) or []
    summary_file = path / "summary.json"
    summary = json.loads(summary_file.read_text()) if summary_file.is_file() else None
    job = Job(path, [str(o) for o in overrides], summary)
    if rows and (path / "metrics.csv").is_file():
        with (path / "metrics.csv").open() as fh:
            job.rows = [{k: cell(v) for k, v in r.items()} for r in csv.DictReader(fh)]
    return job


def override_key(override: str) -> str:
    """``seed`` of ``seed=3``, ``eval`` of ``+eval.grid=5``."""
    return override.split("=")[0].lstrip("+~").split(".")[0]


def changes_numbers(override: str) -> bool:
    """False for the keys a resumed job may change (threads, logger, cache_dir, …): no number moves."""
    from gsrl.checkpoint import RESUMABLE_CHANGES

    return override_key(override) not in RESUMABLE_CHANGES


def distinct(keys: list[list[str]]) -> tuple[list[str], list[list[str]]]:
    """The overrides every job shares (in the first job's order), and each job's others."""
    if not keys:
        return [], []
    common = set.intersection(*(set(k) for k in keys))
    return [o for o in keys[0] if o in common], [[o for o in k if o not in common] for k in keys]


def configurations(jobs: list[Job]) -> dict[str, list[Job]]:
    """Jobs grouped by their overrides minus ``seed`` and the keys that change no number (those a
    resumed job may change), labelled by the overrides that differ."""
    keys = [[o for o in j.overrides if changes_numbers(o) and override_key(o) != "seed"] for j in jobs]
    _, own = distinct(keys)
    groups: dict[str, list[Job]] = {}
    for job, key, differing in zip(jobs, keys, own):
        label = ",".join(differing) or ",".join(key) or "defaults"
        groups.setdefault(label, []).append(job)
    return {label: sorted(group, key=lambda j: j.seed) for label, group in groups.items()}


def curve(jobs: list[Job], x_key: str, metric: str) -> Curve:
    """Mean and std of ``metric`` over seeds on the union of their x values (each within its range)."""
    runs = [[r for r in j.rows if math.isfinite(r.get(metric, math.nan))] for j in jobs]
    runs = [rows for rows in runs if rows]
    if not runs:
        return np.array([]), np.array([]), np.array([])
    xs = np.unique(np.concatenate([[r[x_key] for r in rows] for rows in runs]))
    ys = np.full((len(runs), len(xs)), np.nan)
    for i, rows in enumerate(runs):
        x, y = np.array([r[x_key] for r in rows]), np.array([r[metric] for r in rows])
        inside = (xs >= x.min()) & (xs <= x.max())
        ys[i, inside] = np.interp(xs[inside], x, y)
    return xs, np.nanmean(ys, axis=0), np.nanstd(ys, axis=0)


def job_configs(jobs: list[Job]) -> list[dict[str, Any]]:
    """The resolved configs of the jobs that wrote a summary."""
    return [j.summary["config"] for j in jobs if j.summary and "config" in j.summary]


def short_name(target: str) -> str:
    """``learned`` of ``gsrl.dynamics.learned``: a ``_target_`` as a reader names it."""
    return target.rsplit(".", 1)[-1]


TITLE_PARTS: tuple[tuple[str, Callable[[dict[str, Any]], str]], ...] = (
    ("env", lambda c: c["env"]["id"]),
    ("policy", lambda c: c["policy"].get("algo") or short_name(c["policy"]["_target_"])),
    ("forward model", lambda c: short_name(c["forward_model"]["_target_"])),
    ("perturbation", lambda c: short_name(c["perturbation"]["_target_"])),
)


def figure_title(jobs: list[Job]) -> str:
    """What every line of a figure shares: env, policy, forward model and perturbation, from the
    jobs' configs; ``mixed`` for a part the configurations differ in (their labels tell them apart)."""
    configs, parts = job_configs(jobs), []
    for name, read in TITLE_PARTS:
        values = {read(c) for c in configs}
        parts.append(f"{name} {values.pop() if len(values) == 1 else 'mixed' if values else 'n/a'}")
    return " · ".join(parts)


def source_levels(jobs: list[Job]) -> list[tuple[float, str]]:
    """The source policy's return (mean over the jobs) for the return figures."""
    sources = [j.summary.get("source_return") for j in jobs if j.summary]
    sources = [s for s in sources if s is not None]
    return [(float(np.mean(sources)), "source policy π")] if sources else []


def threshold_levels(jobs: list[Job]) -> list[tuple[float, str]]:
    """Each ``eval.agreement_threshold`` the jobs were judged by, for the agreement figure."""
    thresholds = {c["eval"]["agreement_threshold"] for c in job_configs(jobs)}
    return [(float(t), f"eval.agreement_threshold = {t:g}") for t in sorted(thresholds)]


@dataclass(frozen=True)
class CurveFigure:
    """One figure of a metric over seeds against a training axis, and its reference levels."""

    name: str
    metric: str
    x_key: str
    x_label: str
    y_label: str
    levels: Callable[[list[Job]], list[tuple[float, str]]]


CURVE_FIGURES = (
    CurveFigure(
        "return_vs_env_steps",
        "eval/return",
        "env_steps",
        "environment steps",
        "evaluation return (mean ± std over seeds)",
        source_levels,
    ),
    CurveFigure(
        "return_vs_episodes",
        "eval/return",
        "episodes",
        "episodes (training env: adaptation or retraining)",
        "evaluation return (mean ± std over seeds)",
        source_levels,
    ),
    CurveFigure(
        "agreement_vs_env_steps",
        "eval/agreement",
        "env_steps",
        "environment steps",
        "agreement with the source policy (mean ± std over seeds)",
        threshold_levels,
    ),
)


def draw_curves(groups: dict[str, list[Job]], spec: CurveFigure) -> Figure:
    """``spec.metric`` against ``spec.x_key``, mean ± std over seeds, one line per configuration."""
    from gsrl.plots import curves_figure

    jobs = [j for group in groups.values() for j in group]
    curves = {
        f"{label} ({count(len(js), 'seed')})": curve(js, spec.x_key, spec.metric)
        for label, js in groups.items()
    }
    return curves_figure(curves, spec.levels(jobs), spec.x_label, spec.y_label, figure_title(jobs))


def draw_policy_maps(label: str, jobs: list[Job]) -> Figure | None:
    """The first seed's source-policy map next to its maps at every logged checkpoint (figure 7)."""
    from gsrl.plots import policy_maps_figure
    from gsrl.specs import env_spec

    job = next((j for j in jobs if j.summary and (j.dir / "policy_maps.npz").is_file()), None)
    if job is None:
        return None
    with np.load(job.dir / "policy_maps.npz") as data:
        maps = [(title, data[title]) for title in data.files if title != "states"]
        states = data["states"]
    spec = env_spec(job.summary["config"]["env"]["id"])
    title = f"{figure_title([job])}\n{label}, seed {job.seed}"
    return policy_maps_figure(spec, states, maps, title)


def statistics(jobs: list[Job]) -> dict[str, Any]:
    """A configuration's figures over its seeds (:func:`gsrl.aggregate.aggregate` of their summaries)."""
    return aggregate([j.summary for j in jobs])


def method_twin(label: str) -> str | None:
    """The retraining twin of a GSRL configuration: the same label with ``method=retrain``."""
    return label.replace("method=gsrl", "method=retrain") if "method=gsrl" in label else None


def retrain_ratios(stats: dict[str, dict[str, Any]]) -> list[str]:
    """For each GSRL configuration with a retraining twin (same label, method=retrain): how many times
    more env steps retraining needed to reach the source return (medians over the seeds that did)."""
    return ratio_lines(stats, twins(stats, method_twin))


def slug(label: str) -> str:
    """A file-name-safe version of a configuration label."""
    return re.sub(r"[^\w.=+-]+", "_", label).strip("_")[:120] or "defaults"


def write_figures(sweep: Path, groups: dict[str, list[Job]]) -> list[Path]:
    """The curve figures of the whole sweep, then each configuration's policy maps."""
    from gsrl.plots import save_figure

    figures = [save_figure(draw_curves(groups, spec), sweep / f"{spec.name}.png") for spec in CURVE_FIGURES]
    for label, jobs in groups.items():
        if (fig := draw_policy_maps(label, jobs)) is not None:
            figures.append(save_figure(fig, sweep / f"policy_maps_{slug(label)}.png"))
    return figures


LEGEND = (
    "*Recovered at end*: return within `eval.return_tolerance` of the source policy's and agreement ≥ "
    "`eval.agreement_threshold` at the last evaluation; median steps to recovery over the seeds that met the "
    "criterion at some evaluation. *Steps to return*: the first evaluation with the return criterion alone "
    "(the paper's figure 6a compares returns; a retrained policy has no agreement to meet). Final return, "
    "agreement and wall time: mean ± std over the seeds that did not fail (the value alone for one seed)."
)


def write_report(sweep: Path) -> Path:
    """Figures, ``report.md`` and ``report.json`` for every configuration of a sweep dir, written into it."""
    jobs = [read_job(d) for d in job_dirs(sweep)]
    if not jobs:
        raise FileNotFoundError(f"{sweep}: no Hydra job dirs (.hydra/overrides.yaml) under it")
    groups = configurations(jobs)
    figures = write_figures(sweep, groups)
    stats = {label: statistics(js) for label, js in groups.items()}
    source = [s["source_return"][0] for s in stats.values() if s["source_return"]]
    lines = [
        f"# Sweep report: {sweep}",
        "",
        f"{count(len(jobs), 'job')}, {count(len(groups), 'configuration')} (overrides minus `seed`).",
        LEGEND,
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
    with atomic_write(path) as fh:
        fh.write("\n".join(lines) + "\n")
    write_json_atomic(sweep / "report.json", stats)
    return path


def job_cells(s: dict[str, Any] | None) -> list[str]:
    """A job's results in the closing table; a job that died before writing summary.json is failed."""
    if s is None:
        return ["n/a"] * 4 + ["failed (no summary.json)"]
    steps = s.get("steps_to_recovery")
    return [
        str(s.get("recovered_at_end")),
        "never" if steps is None else str(steps),
        number(s.get("final_return"), ".1f"),
        number(s.get("final_agreement"), ".3f"),
        s["status"],
    ]


JOB_HEADER = [
    "job",
    "overrides",
    "recovered at end",
    "steps to recovery",
    "final return",
    "final agreement",
    "status",
]


def aligned(rows: list[list[str]]) -> str:
    """Rows as left-aligned text columns, for a terminal."""
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in rows)


def job_table(sweep: Path, jobs: list[Job]) -> str:
    """Every job of a sweep on one line (the overrides they share said once, above), so a multirun
    ends with its results on screen."""
    common, own = distinct([[o for o in j.overrides if changes_numbers(o)] for j in jobs])
    shared = f"[gsrl] {count(len(jobs), 'job')}" + (f"; all with {' '.join(common)}" if common else "")
    rows = [[str(j.dir.relative_to(sweep)), " ".join(o), *job_cells(j.summary)] for j, o in zip(jobs, own)]
    return shared + "\n" + aligned([JOB_HEADER, *rows])


class FailedJobsCheck(Callback):
    """Hydra callback: after a sweep, print every job's results and the report's command; then name
    its failed jobs on stderr and exit 1 (the others ran)."""

    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        """Read every job dir of the sweep: its results on stdout, its failures on stderr."""
        sweep = Path(config.hydra.sweep.dir)
        jobs = [read_job(d, rows=False) for d in job_dirs(sweep)]
        if jobs:
            print(job_table(sweep, jobs))
        print(f"[gsrl] report: python -m gsrl.report {sweep}")
        failed = [j for j in jobs if j.failed]
        if failed:
            where = ", ".join(str(j.dir) for j in failed)
            print(
                f"gsrl: error: {len(failed)} of {len(jobs)} jobs failed (see their launch.log): {where}",
                file=sys.stderr,
            )
            sys.exit(1)


def main(argv: list[str] | None = None) -> Path:
    """``python -m gsrl.report SWEEP_DIR``: the report, written into the sweep dir, and where it is."""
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
