"""Studies: sweeps on Hydra's real launchers, Optuna, W&B grouping, failed jobs, presets and the report."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import CONF
from hydra import compose, initialize_config_dir
from wandb.proto import wandb_internal_pb2

from gsrl.config import register_configs
from gsrl.errors import ConfigError
from gsrl.pipeline import run
from gsrl.report import write_report

TINY = [
    "policy=heuristic",
    "forward_model=oracle",
    "eval.episodes=3",
    "eval.grid=11",
    "eval.policy_maps=1",
    "steps=40",
    "eval_every=20",
]


def sweep_args(tmp_path: Path, *overrides: str) -> list[str]:
    """``-m`` with tiny budgets, the test's cache and a known sweep dir."""
    return [
        "-m",
        *TINY,
        *overrides,
        f"cache_dir={tmp_path / 'cache'}",
        f"hydra.sweep.dir={tmp_path / 'sweep'}",
    ]


def summaries(sweep: Path) -> list[dict]:
    """Every job's summary.json, in job order."""
    jobs = sorted((p for p in sweep.iterdir() if p.name.isdigit()), key=lambda p: int(p.name))
    return [json.loads((job / "summary.json").read_text()) for job in jobs]


def wandb_records(job: Path) -> dict[str, object]:
    """The run and exit records of a job's offline W&B run, read from its .wandb file (LevelDB log)."""
    (path,) = job.glob("wandb/offline-run-*/run-*.wandb")
    data, pos, chunk, found = path.read_bytes(), 7, b"", {}
    assert data[:4] == b":W&B"
    while pos + 7 <= len(data):
        if 32768 - pos % 32768 < 7:  # a block's trailer too short for a header is padding
            pos += 32768 - pos % 32768
            continue
        length, kind = int.from_bytes(data[pos + 4 : pos + 6], "little"), data[pos + 6]
        piece, pos = data[pos + 7 : pos + 7 + length], pos + 7 + length
        chunk = piece if kind in (1, 2) else chunk + piece  # FULL / FIRST start a record
        if kind in (1, 4):  # FULL / LAST end it
            record = wandb_internal_pb2.Record()
            record.ParseFromString(chunk)
            found[record.WhichOneof("record_type")] = getattr(record, record.WhichOneof("record_type"))
    return found


def override_dirname(job: Path) -> str:
    return yaml.safe_load((job / ".hydra" / "hydra.yaml").read_text())["hydra"]["job"]["override_dirname"]


@pytest.mark.slow  # launch.py end to end
def test_joblib_sweep_applies_threads_in_each_worker(launch, tmp_path):
    """hydra/launcher=joblib, 2 workers: both jobs finish, each with torch pinned to `threads`."""
    pytest.importorskip("hydra_plugins.hydra_joblib_launcher")  # the `launchers` extra
    proc = launch(
        *sweep_args(tmp_path, "logger=none", "hydra/launcher=joblib", "hydra.launcher.n_jobs=2"),
        "lookahead=1,3",
        "threads=2",  # joblib itself caps child threads at cores // n_jobs = 1: 2 shows ours is applied
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    jobs = summaries(tmp_path / "sweep")
    assert [s["config"]["lookahead"] for s in jobs] == [1, 3]
    assert all(s["status"] == "finished" and s["torch_threads"] == 2 for s in jobs)


@pytest.mark.slow  # launch.py end to end
def test_submitit_local_sweep_runs_jobs_as_subprocesses(launch, tmp_path):
    """hydra/launcher=submitit_local: each job runs in its own submitit process and finishes."""
    pytest.importorskip("hydra_plugins.hydra_submitit_launcher")  # the `launchers` extra
    proc = launch(
        *sweep_args(tmp_path, "logger=none", "hydra/launcher=submitit_local", "hydra.launcher.timeout_min=5"),
        "lookahead=1,3",
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    jobs = summaries(tmp_path / "sweep")
    assert [s["status"] for s in jobs] == ["finished", "finished"]
    assert [s["config"]["lookahead"] for s in jobs] == [1, 3]
    assert len(list((tmp_path / "sweep" / ".submitit").glob("*/*_result.pkl"))) == 2


def compose_hydra(*overrides: str):
    """The full config launch.py would build, hydra node included (presets set hydra.sweeper)."""
    register_configs()
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return compose("config", overrides=list(overrides), return_hydra_config=True)


def test_slurm_launcher_preset_keeps_the_plugin_schema():
    """hydra/launcher=slurm is the plugin's SlurmLauncher with one CPU per job and no fixed partition."""
    pytest.importorskip("hydra_plugins.hydra_submitit_launcher")  # the `launchers` extra
    launcher = compose_hydra("hydra/launcher=slurm", "hydra.launcher.partition=gpu").hydra.launcher
    assert launcher._target_ == "hydra_plugins.hydra_submitit_launcher.submitit_launcher.SlurmLauncher"
    assert (launcher.cpus_per_task, launcher.mem_gb, launcher.timeout_min) == (1, 4, 120)
    assert launcher.partition == "gpu" and launcher.array_parallelism == 64
    assert compose_hydra("hydra/launcher=slurm").hydra.launcher.partition is None


PRESETS = {
    "paper_fig6a": (
        {"method": "gsrl,retrain", "seed": "range(10)"},
        {"lookahead": 10, "forward_model": "gsrl.dynamics.learned", "policy": "gsrl.source.trained_dqn"},
    ),
    "paper_fig6c": (
        {"lookahead": "1,3,6,10", "seed": "range(10)"},
        {"forward_model": "gsrl.dynamics.oracle", "policy": "gsrl.source.trained_dqn"},
    ),
    "paper_fig7": ({}, {"lookahead": 10, "steps": 40000, "forward_model": "gsrl.dynamics.learned"}),
}


@pytest.mark.parametrize("name", PRESETS)
def test_paper_presets_compose_with_their_sweeps(name):
    """Each figure's preset: the sweep of the paper (method/λ × 10 seeds) and its fixed settings."""
    params, fixed = PRESETS[name]
    cfg = compose_hydra(f"experiment={name}")
    assert dict(cfg.hydra.sweeper.params or {}) == params
    assert cfg.hydra.sweeper._target_.endswith("BasicSweeper")
    for key, value in fixed.items():
        assert (cfg[key]._target_ if key in ("forward_model", "policy") else cfg[key]) == value
    assert Path(cfg.hydra.sweep.dir).name.startswith(f"{name}_")  # the W&B group names the study
    if name == "paper_fig7":
        assert list(cfg.eval.map_steps) == [0, 5000, 10000, 25000, 40000]


def test_tune_preset_is_optuna_over_lookahead_beta_lr():
    """experiment=tune: Optuna maximises the run's objective over λ, β and the translator's lr."""
    pytest.importorskip("hydra_plugins.hydra_optuna_sweeper")  # the `launchers` extra
    sweeper = compose_hydra("experiment=tune").hydra.sweeper
    assert sweeper._target_.endswith("OptunaSweeper") and sweeper.direction == "maximize"
    assert set(sweeper.params) == {"lookahead", "beta", "adaptation.lr"}


@pytest.mark.slow  # launch.py end to end
def test_optuna_runs_two_trials_and_reports_the_best_objective(launch, tmp_path):
    """Two real trials: optuna's best value is the best job's `objective`, its params within the space."""
    pytest.importorskip("hydra_plugins.hydra_optuna_sweeper")  # the `launchers` extra
    proc = launch(*sweep_args(tmp_path, "logger=none", "experiment=tune", "hydra.sweeper.n_trials=2"))
    assert proc.returncode == 0, proc.stderr[-3000:]
    jobs = summaries(tmp_path / "sweep")
    assert len(jobs) == 2 and all(s["status"] == "finished" for s in jobs)
    best = yaml.safe_load((tmp_path / "sweep" / "optimization_results.yaml").read_text())
    assert best["best_value"] == pytest.approx(max(s["objective"] for s in jobs))
    assert set(best["best_params"]) == {"lookahead", "beta", "adaptation.lr"}
    for s in jobs:
        assert s["objective"] == pytest.approx(s["auc_return"])
        assert 1 <= s["config"]["lookahead"] <= 10 and 0 <= s["config"]["beta"] <= 3
        assert 3e-4 <= s["config"]["adaptation"]["lr"] <= 1e-2


@pytest.mark.slow  # launch.py end to end
def test_failed_job_is_reported_and_the_sweep_goes_on(launch, tmp_path):
    """A job whose sensor dies mid-run: failed in summary.json and W&B; the next job runs; exit 1."""
    proc = launch(
        *sweep_args(tmp_path, "logger=wandb", "perturbation=custom"),
        "perturbation.fn=custom_perturbations.fails_once,custom_perturbations.three_features",
    )
    sweep = tmp_path / "sweep"
    assert proc.returncode == 1, proc.stderr[-3000:]
    assert (
        proc.stderr.strip().splitlines()[-1]
        == f"gsrl: error: 1 of 2 jobs failed (see their launch.log): {sweep / '0'}"
    )
    failed, finished = summaries(sweep)
    assert failed["status"] == "failed" and failed["error"].endswith(
        "raised RuntimeError: sensor glitch at reading 1000"
    )
    assert 0 < failed["env_steps"] < 40 and failed["final_return"] is not None  # after its first evaluation
    assert finished["status"] == "finished" and finished["env_steps"] == 40
    assert "RuntimeError: sensor glitch at reading 1000" in (sweep / "0" / "launch.log").read_text()
    for job, exit_code in ((sweep / "0", 1), (sweep / "1", 0)):
        records = wandb_records(job)
        assert records["exit"].exit_code == exit_code
        assert records["run"].run_group == "sweep" and records["run"].job_type == "gsrl"
        assert records["run"].display_name == override_dirname(job)
        assert "perturbation.fn=custom_perturbations." in records["run"].display_name
        assert "cache_dir" not in records["run"].display_name
    report = write_report(sweep).read_text()
    assert "| 1 (1 failed) | 0/1 |" in report


def table_rows(report: str) -> dict[str, list[str]]:
    """The report's markdown table: configuration -> its cells."""
    rows = [line.strip("|").split("|") for line in report.splitlines() if line.startswith("| `")]
    return {cells[0].strip().strip("`"): [c.strip() for c in cells[1:]] for cells in rows}


def mean_std(cell: str) -> tuple[float, float]:
    mean, std = cell.split(" ± ")
    return float(mean), float(std)


@pytest.mark.slow  # launch.py end to end
def test_paper_fig6a_tiny_sweep_and_its_report(launch, tmp_path):
    """fig6a's sweep, 2 methods × 2 seeds: W&B job types per method; the report matches the summaries."""
    proc = launch(*sweep_args(tmp_path, "logger=wandb", "experiment=paper_fig6a"), "seed=0,1")
    assert proc.returncode == 0, proc.stderr[-3000:]
    sweep = tmp_path / "sweep"
    jobs = summaries(sweep)
    methods = [(s["config"]["method"]["name"], s["config"]["seed"]) for s in jobs]
    assert sorted(methods) == [("gsrl", 0), ("gsrl", 1), ("retrain", 0), ("retrain", 1)]
    for i, (method, _) in enumerate(methods):
        run_record = wandb_records(sweep / str(i))["run"]
        assert run_record.job_type == method and run_record.run_group == "sweep"

    report = launch_report(sweep)
    for name in (
        "return_vs_env_steps",
        "return_vs_episodes",
        "policy_maps_method=gsrl",
        "policy_maps_method=retrain",
    ):
        assert (sweep / f"{name}.png").stat().st_size > 10_000
    rows = table_rows(report)
    assert set(rows) == {"method=gsrl", "method=retrain"}
    for label, cells in rows.items():
        group = [s for s in jobs if f"method={s['config']['method']['name']}" == label]
        seeds, recovered, steps, returned, final_return, agreement, balanced, wall = cells
        assert seeds == "2"
        assert recovered == f"{sum(s['recovered_at_end'] for s in group)}/2"
        reached = [s["steps_to_recovery"] for s in group if s["steps_to_recovery"] is not None]
        assert steps == "never" if not reached else steps.startswith(f"{np.median(reached):.0f} (")
        back = [s["steps_to_return"] for s in group if s["steps_to_return"] is not None]
        assert returned == "never" if not back else returned.startswith(f"{np.median(back):.0f} (")
        for cell, key, tol in (
            (final_return, "final_return", 0.051),
            (agreement, "final_agreement", 5e-4),
            (balanced, "final_balanced_agreement", 5e-4),
        ):
            values = [s[key] for s in group]
            assert mean_std(cell) == pytest.approx((np.mean(values), np.std(values)), abs=tol)
        assert mean_std(wall)[0] == pytest.approx(np.mean([s["wall_s"] for s in group]), abs=0.051)


def launch_report(sweep: Path) -> str:
    """``python -m gsrl.report <sweep>`` as a user runs it; the report.md it wrote."""
    import os
    import subprocess
    import sys

    proc = subprocess.run(
        [sys.executable, "-m", "gsrl.report", str(sweep)],
        env={**os.environ, "PYTHONPATH": str(CONF.parent)},
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.strip() == f"[gsrl] report: {sweep / 'report.md'}"
    return (sweep / "report.md").read_text()


def test_paper_fig7_maps_at_explicit_steps(compose_cfg, tmp_path):
    """eval.map_steps: maps at exactly those steps, each evaluated even off the eval_every grid."""
    cfg = compose_cfg("experiment=paper_fig7", *TINY, "logger=none", "eval.map_steps=[0,30]")
    run(cfg, output_dir=tmp_path / "out")
    maps = sorted(p.name for p in (tmp_path / "out").glob("policy_map_*.png"))
    assert maps == ["policy_map_0000000.png", "policy_map_0000030.png"]
    steps = [
        int(line.split(",")[0]) for line in (tmp_path / "out" / "metrics.csv").read_text().splitlines()[1:]
    ]
    assert steps == [0, 20, 30, 40]
    with np.load(tmp_path / "out" / "policy_maps.npz") as data:
        assert [f for f in data.files if f != "states"] == [
            "source policy",
            "after 0 steps",
            "after 30 steps",
        ]


def test_map_steps_beyond_the_budget_are_rejected(compose_cfg, tmp_path):
    """A map step the run never reaches is a config error naming eval.map_steps."""
    cfg = compose_cfg(*TINY, "logger=none", "eval.map_steps=[0,50]")
    with pytest.raises(ConfigError, match=re.escape("eval.map_steps=[0, 50] is invalid")):
        run(cfg, output_dir=tmp_path / "never")


def test_statistics_median_and_iqr_over_the_seeds_that_recovered(tmp_path):
    """Steps to recovery: quartiles over recovered seeds only; failed jobs count as seeds, not in means."""
    from gsrl.report import Job, markdown_table, statistics

    def job(seed, steps, end, ret, status="finished"):
        summary = {
            "status": status,
            "config": {"seed": seed},
            "steps_to_recovery": steps,
            "steps_to_return": None if steps is None else steps // 2,
            "recovered_at_end": end,
            "final_return": ret,
            "final_agreement": 0.9,
            "source_return": -120.0,
            "wall_s": 10.0,
        }
        return Job(tmp_path / str(seed), [f"seed={seed}"], summary)

    jobs = [
        job(0, 1000, True, -120),
        job(1, 3000, False, -150),
        job(2, None, False, -200),
        job(3, 500, True, 0, "failed"),
    ]
    stats = statistics(jobs)
    assert stats["steps_to_recovery_quartiles"] == [1500.0, 2000.0, 2500.0]
    assert (stats["seeds"], stats["failed"], stats["recovered_at_end"]) == (4, 1, 1)
    assert stats["final_return"] == pytest.approx((np.mean([-120, -150, -200]), np.std([-120, -150, -200])))
    row = table_rows(markdown_table({"lookahead=10": stats}))["lookahead=10"]
    assert row[:4] == ["4 (1 failed)", "1/4", "2000 (1500–2500), 2 seeds", "1000 (750–1250), 2 seeds"]


def test_report_states_retrainings_steps_to_return_as_a_ratio():
    """A GSRL configuration and its method=retrain twin: the ratio of median steps to return."""
    from gsrl.report import retrain_ratios

    def stats(median):
        return {"steps_to_return_quartiles": None if median is None else [0.0, median, 0.0]}

    lines = retrain_ratios(
        {
            "method=gsrl": stats(4250.0),
            "method=retrain": stats(42500.0),
            "lookahead=3,method=gsrl": stats(1000.0),
            "lookahead=3,method=retrain": stats(None),
            "lookahead=6,method=gsrl": stats(1000.0),  # no twin: no line
        }
    )
    assert lines == [
        "`method=gsrl` vs retraining: retraining needed 10.0× the env steps to reach the source return "
        "(median 42500 vs 4250).",
        "`lookahead=3,method=gsrl` vs retraining: no ratio (a method never reached the source return).",
    ]


def test_report_groups_jobs_by_the_overrides_that_change_numbers():
    """seed, resume, threads, checkpoint_every, cache_dir and logger.* do not make a configuration."""
    from gsrl.report import Job, configurations

    def job(seed: int, *overrides: str) -> Job:
        return Job(Path(f"/sweep/{seed}"), [*overrides, f"seed={seed}"], {"config": {"seed": seed}})

    jobs = [
        job(0, "lookahead=3"),
        job(1, "lookahead=3", "resume=true", "threads=2", "checkpoint_every=0", "logger.mode=disabled"),
        job(0, "lookahead=10", "cache_dir=/elsewhere"),
    ]
    groups = configurations(jobs)
    assert {label: [j.seed for j in group] for label, group in groups.items()} == {
        "lookahead=3": [0, 1],
        "lookahead=10": [0],
    }
