"""The recovery benchmark, run for real on a tiny budget: its JSON agrees with its jobs' summaries."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import torch

from gsrl.aggregate import aggregate, twins
from gsrl.bench import compose_and_warm, configuration_grid, main, parse_args, policy_override, retrain_twin


def test_policy_override_source_keeps_each_envs_own_policy():
    """``--policies source`` adds no override, so env=pendulum keeps its SAC and the others their DQN."""
    assert policy_override("source") == []
    assert policy_override("heuristic") == ["policy=heuristic"]


def test_tiny_benchmark_reports_what_its_jobs_wrote(tmp_path, capsys):
    """Two seeds of heuristic π + oracle: bench.json's per-seed rows are the jobs' own summaries."""
    argv = ["--policies", "heuristic", "--forward-models", "oracle", "--seeds", "2", "--steps", "60"]
    argv += ["--eval-every", "30", "--workers", "1", "--out", str(tmp_path), "-o", "eval.episodes=1"]
    report = main(argv)
    assert set(report["results"]) == {"heuristic+oracle"}
    result = report["results"]["heuristic+oracle"]
    assert result["seeds"] == 2 and result["failed"] == 0
    [run_dir] = list(tmp_path.iterdir())
    assert json.loads((run_dir / "bench.json").read_text())["results"] == report["results"]
    assert f"{os.cpu_count()} cores" in report["machine"] and "bfloat16 units: " in report["machine"]
    summaries = []
    for seed, row in enumerate(report["per_seed"]["heuristic+oracle"]):
        summary = json.loads(Path(run_dir / "heuristic+oracle" / f"seed{seed}" / "summary.json").read_text())
        assert row["final_return"] == summary["final_return"]
        assert row["final_agreement"] == summary["final_agreement"]
        assert summary["config"]["seed"] == seed and summary["env_steps"] == 60
        summaries.append(summary)
    assert result == aggregate(summaries)  # the figures are the shared aggregation of the jobs' own
    [row] = [line for line in capsys.readouterr().out.splitlines() if line.startswith("| `heuristic+oracle`")]
    speed = [s["env_steps_per_s"] for s in summaries]
    source = summaries[0]["source_return"]  # the source policy is fixed across seeds
    assert row.endswith(f"| {source:.1f} ± 0.0 | {np.mean(speed):.0f} ± {np.std(speed):.0f} |")


def test_warming_the_cache_uses_the_jobs_threads(tmp_path):
    """The parent builds the caches with ``threads`` torch threads, as its jobs run (not all cores)."""
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        compose_and_warm(["policy=heuristic", "forward_model=oracle", "threads=1", f"cache_dir={tmp_path}"])
        assert torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(before)


def test_grid_names_each_configuration_and_pairs_it_with_its_policys_retraining():
    """--suite: env × family × policy × (forward model | retrain); ratios pair dqn+oracle with dqn+retrain."""
    argv = ["--suite", "--envs", "cartpole", "--families", "affine", "--policies", "dqn"]
    grid = configuration_grid(parse_args([*argv, "--methods", "gsrl", "retrain"]))
    problem = ["env=cartpole", "perturbation=affine", "policy=dqn"]
    assert grid == {
        "cartpole affine dqn+oracle": [*problem, "forward_model=oracle"],
        "cartpole affine dqn+learned": [*problem, "forward_model=learned"],
        "cartpole affine dqn+retrain": [*problem, "method=retrain", "steps=120000"],
    }
    assert twins(grid, retrain_twin) == {
        "cartpole affine dqn+oracle": "cartpole affine dqn+retrain",
        "cartpole affine dqn+learned": "cartpole affine dqn+retrain",
    }
