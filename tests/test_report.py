"""One aggregation for the benchmark and the report, its wording, the report's figures and the table
every multirun ends with (run for real: a tiny sweep through launch.py)."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import REPO, TESTS, isolated_env
from omegaconf import OmegaConf
from test_sweeps import TINY as SWEEP_TINY

from gsrl.aggregate import COLUMNS, THROUGHPUT, aggregate, markdown_table, ratio_lines, retrain_ratios, twins
from gsrl.report import (
    CURVE_FIGURES,
    FailedJobsCheck,
    Job,
    configurations,
    draw_curves,
    draw_policy_maps,
    figure_title,
    job_dirs,
    job_table,
    read_job,
    write_report,
)


def summary(steps, back, end, ret, agreement, wall, speed) -> dict:
    """A finished run's summary.json, with the figures the aggregation reads."""
    return {
        "status": "finished",
        "steps_to_recovery": steps,
        "steps_to_return": back,
        "recovered_at_end": end,
        "final_return": ret,
        "final_agreement": agreement,
        "final_balanced_agreement": agreement - 0.1,
        "source_return": -121.0,
        "wall_s": wall,
        "env_steps_per_s": speed,
    }


THREE_SEEDS = [
    summary(1000, 500, True, -120.0, 0.98, 10.0, 100.0),
    summary(3000, 1000, False, -130.0, 0.96, 20.0, 50.0),
    summary(None, None, False, -200.0, 0.50, 30.0, 150.0),  # never met the criterion
]


def cells(table: str) -> list[list[str]]:
    """The body rows of a markdown table, cell by cell (label first)."""
    return [[c.strip() for c in line.strip("|").split("|")] for line in table.splitlines()[2:]]


def test_aggregate_counts_failed_jobs_as_seeds_and_leaves_them_out_of_every_figure():
    """3 finished seeds (one never recovering), one failed in the loop, one dead without summary.json."""
    stats = aggregate([*THREE_SEEDS, {"status": "failed", "error": "boom", "final_return": 0.0}, None])
    assert (stats["seeds"], stats["failed"], stats["recovered_at_end"]) == (5, 2, 1)
    assert (stats["ever_recovered"], stats["steps_to_recovery_quartiles"]) == (2, [1500.0, 2000.0, 2500.0])
    assert (stats["ever_returned"], stats["steps_to_return_quartiles"]) == (2, [625.0, 750.0, 875.0])
    assert stats["final_return"] == pytest.approx([-150.0, 35.5903], abs=1e-4)
    assert stats["final_agreement"] == pytest.approx([0.81333, 0.22171], abs=1e-5)
    assert stats["wall_s"] == pytest.approx([20.0, 8.16497], abs=1e-5)
    assert stats["env_steps_per_s"] == pytest.approx([100.0, 40.82483], abs=1e-5)
    assert stats["source_return"] == [-121.0, 0.0]
    assert json.loads(json.dumps(stats)) == stats  # report.json and bench.json read back unchanged


def test_no_finished_seed_gives_no_figure_and_never():
    """Every seed failed: no means (n/a), no steps (never), still a row."""
    stats = aggregate([None, {"status": "failed", "error": "boom"}])
    assert stats["final_return"] is None and stats["steps_to_recovery_quartiles"] is None
    [row] = cells(markdown_table({"broken": stats}))
    assert row == ["`broken`", "2 (2 failed)", "0/2", "never", "never", "n/a", "n/a", "n/a", "n/a"]


def test_table_cells_say_over_how_many_seeds():
    """Medians with their IQR and seed count; means ± std over the finished seeds."""
    table = markdown_table({"dqn+oracle": aggregate([*THREE_SEEDS, None])}, COLUMNS + THROUGHPUT)
    header = table.splitlines()[0]
    assert "median steps to recovery (IQR), seeds that met the criterion at some evaluation" in header
    [row] = cells(table)
    assert row == [
        "`dqn+oracle`",
        "4 (1 failed)",
        "1/4",
        "2000 (1500–2500), 2 seeds",
        "750 (625–875), 2 seeds",
        "-150.0 ± 35.6",
        "0.813 ± 0.222",
        "0.713 ± 0.222",
        "20.0 ± 8.2",
        "-121.0 ± 0.0",
        "100 ± 41",
    ]


def test_one_seed_is_a_value_not_a_spread():
    """One seed: no IQR, no "± 0.0", and "1 seed", not "1 seeds"."""
    [row] = cells(markdown_table({"one": aggregate(THREE_SEEDS[:1])}, COLUMNS + THROUGHPUT))
    assert row == [
        "`one`",
        "1",
        "1/1",
        "1000, 1 seed",
        "500, 1 seed",
        "-120.0",
        "0.980",
        "0.880",
        "10.0",
        "-121.0",
        "100",
    ]
    two = cells(markdown_table({"two": aggregate([THREE_SEEDS[0], THREE_SEEDS[2]])}))[0]
    assert two[3] == "1000, 1 seed" and two[5] == "-160.0 ± 40.0"  # one of two seeds met the criterion


def test_retrain_ratio_of_the_medians_to_the_source_return():
    """Retraining's median steps to the source return over GSRL's; no ratio when one never got there."""
    stats = {
        "dqn+oracle": aggregate(THREE_SEEDS),  # median 750
        "dqn+learned": aggregate(THREE_SEEDS[2:]),  # never
        "dqn+retrain": aggregate([summary(None, 60_000, False, -130.0, 0.9, 1.0, 1.0)]),
    }
    pairs = twins(stats, lambda name: None if name.endswith("+retrain") else "dqn+retrain")
    assert pairs == {"dqn+oracle": "dqn+retrain", "dqn+learned": "dqn+retrain"}
    assert retrain_ratios(stats, pairs) == {"dqn+oracle": 80.0, "dqn+learned": None}
    assert ratio_lines(stats, pairs) == [
        "`dqn+oracle` vs retraining: retraining needed 80.0× the env steps to reach the source return "
        "(median 60000 vs 750).",
        "`dqn+learned` vs retraining: no ratio (a method never reached the source return).",
    ]


def config(forward_model: str, policy: dict | None = None) -> dict:
    """The parts of a resolved config a figure's title reads."""
    return {
        "env": {"id": "MountainCar-v0"},
        "policy": policy or {"_target_": "gsrl.source.trained_dqn"},
        "forward_model": {"_target_": f"gsrl.dynamics.{forward_model}"},
        "perturbation": {"_target_": "gsrl.perturbations.Linear"},
        "eval": {"agreement_threshold": 0.95},
        "seed": 0,
    }


def test_figure_title_says_mixed_for_what_the_configurations_differ_in():
    """Env, policy (``algo`` when it has one), forward model and perturbation; ``mixed`` where they differ."""
    learned = Job(Path("/s/0"), ["forward_model=learned"], {"config": config("learned")})
    oracle = Job(Path("/s/1"), ["forward_model=oracle"], {"config": config("oracle")})
    assert figure_title([learned]) == (
        "env MountainCar-v0 · policy trained_dqn · forward model learned · perturbation Linear"
    )
    assert figure_title([learned, oracle]) == (
        "env MountainCar-v0 · policy trained_dqn · forward model mixed · perturbation Linear"
    )
    sb3 = {"_target_": "gsrl.source.trained_sb3", "algo": "SAC"}
    sac = Job(Path("/s/2"), [], {"config": config("oracle", sb3)})
    assert "policy SAC ·" in figure_title([sac])


TINY = [*SWEEP_TINY, "logger=none", "threads=1", "perturbation=custom"]  # test_sweeps' tiny jobs


@pytest.fixture(scope="module")
def multirun(tmp_path_factory) -> tuple[subprocess.CompletedProcess, Path]:
    """``python launch.py -m``: a job whose sensor dies mid-run (failed) and one that finishes."""
    root = tmp_path_factory.mktemp("multirun")
    env = {**os.environ, **isolated_env(root / "env"), "TQDM_DISABLE": "1", "PYTHONPATH": str(TESTS)}
    env.pop("HYDRA_FULL_ERROR", None)
    sweep = root / "sweep"
    args = [*TINY, f"cache_dir={root / 'cache'}", f"hydra.sweep.dir={sweep}"]
    args.append("perturbation.fn=custom_perturbations.fails_once,custom_perturbations.three_features")
    proc = subprocess.run(
        [sys.executable, str(REPO / "launch.py"), "-m", *args],
        cwd=root,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    return proc, sweep


def columns(line: str) -> list[str]:
    """A line of the closing table, cell by cell (cells are two spaces or more apart)."""
    return re.split(r"\s{2,}", line.strip())


def copy_of(sweep: Path, tmp_path: Path) -> Path:
    """The sweep's job dirs in a dir of the test's own, to change or write into."""
    return Path(shutil.copytree(sweep, tmp_path / "sweep"))


@pytest.mark.slow  # launch.py end to end
def test_multirun_ends_with_every_jobs_results_and_the_report_command(multirun):
    """stdout ends with one line per job (overrides that change numbers) and the report's command;
    stderr still names the failed job, and the sweep exits 1."""
    proc, sweep = multirun
    assert proc.returncode == 1, proc.stderr[-3000:]
    assert proc.stderr.strip().splitlines()[-1].startswith("gsrl: error: 1 of 2 jobs failed")
    lines = proc.stdout.strip().splitlines()
    assert lines[-1] == f"[gsrl] report: python -m gsrl.report {sweep}"
    shared, header, failed, finished = lines[-5:-1]
    changing = [o for o in TINY if o.split("=")[0] not in ("logger", "threads")]  # nor cache_dir
    assert shared == f"[gsrl] 2 jobs; all with {' '.join(changing)}"
    assert columns(header) == [
        "job",
        "overrides",
        "recovered at end",
        "steps to recovery",
        "final return",
        "final agreement",
        "status",
    ]
    for line, job in ((failed, "0"), (finished, "1")):
        s = json.loads((sweep / job / "summary.json").read_text())
        steps = "never" if s["steps_to_recovery"] is None else str(s["steps_to_recovery"])
        fn = s["config"]["perturbation"]["fn"]
        values = [
            str(s["recovered_at_end"]),
            steps,
            f"{s['final_return']:.1f}",
            f"{s['final_agreement']:.3f}",
        ]
        assert columns(line) == [job, f"perturbation.fn={fn}", *values, s["status"]]
    assert columns(failed)[-1] == "failed" and columns(finished)[-1] == "finished"


@pytest.mark.slow  # launch.py end to end
def test_job_that_died_without_summary_is_a_failed_row(multirun, tmp_path, capsys):
    """The callback on real job dirs, one of them without summary.json: a failed row, exit 1."""
    sweep = copy_of(multirun[1], tmp_path)
    (sweep / "1" / "summary.json").unlink()
    config = OmegaConf.create({"hydra": {"sweep": {"dir": str(sweep)}}})
    with pytest.raises(SystemExit) as exit_:
        FailedJobsCheck().on_multirun_end(config)
    out, err = capsys.readouterr()
    assert exit_.value.code == 1
    assert (
        err.strip() == f"gsrl: error: 2 of 2 jobs failed (see their launch.log): {sweep / '0'}, {sweep / '1'}"
    )
    row = columns(out.splitlines()[-2])
    assert row == [
        "1",
        "perturbation.fn=custom_perturbations.three_features",
        *["n/a"] * 4,
        "failed (no summary.json)",
    ]
    jobs = [read_job(d, rows=False) for d in job_dirs(sweep)]
    assert job_table(sweep, jobs) == "\n".join(out.splitlines()[:-1])


@pytest.mark.slow  # launch.py end to end
def test_report_draws_agreement_with_its_threshold_and_titles_every_figure(multirun, tmp_path):
    """agreement_vs_env_steps.png: the seeds' mean agreement and the jobs' eval.agreement_threshold,
    dashed; every figure's title names env, policy, forward model and perturbation."""
    sweep = copy_of(multirun[1], tmp_path)
    report = write_report(sweep).read_text()
    assert "![agreement_vs_env_steps](agreement_vs_env_steps.png)" in report
    assert (sweep / "agreement_vs_env_steps.png").stat().st_size > 10_000
    title = "env MountainCar-v0 · policy heuristic · forward model oracle · perturbation Custom"
    groups = configurations([read_job(d) for d in job_dirs(sweep)])
    spec = next(s for s in CURVE_FIGURES if s.name == "agreement_vs_env_steps")
    fig = draw_curves(groups, spec)
    assert fig.get_suptitle() == title
    ax = fig.axes[0]
    [threshold] = [line for line in ax.get_lines() if line.get_linestyle() == "--"]
    assert list(threshold.get_ydata()) == [0.95, 0.95]
    label = "perturbation.fn=custom_perturbations.three_features"
    [mean] = [line for line in ax.get_lines() if line.get_label() == f"{label} (1 seed)"]
    rows = groups[label][0].rows
    assert list(mean.get_ydata()) == [r["eval/agreement"] for r in rows]
    for spec in CURVE_FIGURES:
        assert draw_curves(groups, spec).get_suptitle() == title
    assert draw_policy_maps(label, groups[label]).get_suptitle() == f"{title}\n{label}, seed 0"
    finished = json.loads((sweep / "1" / "summary.json").read_text())
    assert json.loads((sweep / "report.json").read_text())[label] == aggregate([finished])
