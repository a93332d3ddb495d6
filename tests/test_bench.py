"""The recovery benchmark, run for real on a tiny budget: its JSON agrees with its jobs' summaries."""

from __future__ import annotations

import json
import os
from pathlib import Path

import torch

from gsrl.bench import compose_and_warm, main, policy_override, ratio_lines, retrain_ratios


def test_policy_override_source_keeps_each_envs_own_policy():
    """``--policies source`` adds no override, so env=pendulum keeps its SAC and the others their DQN."""
    assert policy_override("source") == []
    assert policy_override("heuristic") == ["policy=heuristic"]


def test_tiny_benchmark_reports_what_its_jobs_wrote(tmp_path):
    """Two seeds of heuristic π + oracle: bench.json's per-seed rows are the jobs' own summaries."""
    argv = ["--policies", "heuristic", "--forward-models", "oracle", "--seeds", "2", "--steps", "60"]
    argv += ["--eval-every", "30", "--workers", "1", "--out", str(tmp_path), "-o", "eval.episodes=1"]
    report = main(argv)
    assert set(report["results"]) == {"heuristic+oracle"}
    result = report["results"]["heuristic+oracle"]
    assert result["seeds"] == 2 and result["failed_jobs"] == 0
    [run_dir] = list(tmp_path.iterdir())
    assert json.loads((run_dir / "bench.json").read_text())["results"] == report["results"]
    assert f"{os.cpu_count()} cores" in report["machine"] and "bfloat16 units: " in report["machine"]
    for seed, row in enumerate(report["per_seed"]["heuristic+oracle"]):
        summary = json.loads(Path(run_dir / "heuristic+oracle" / f"seed{seed}" / "summary.json").read_text())
        assert row["final_return"] == summary["final_return"]
        assert row["final_agreement"] == summary["final_agreement"]
        assert summary["config"]["seed"] == seed and summary["env_steps"] == 60


def test_warming_the_cache_uses_the_jobs_threads(tmp_path):
    """The parent builds the caches with ``threads`` torch threads, as its jobs run (not all cores)."""
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        compose_and_warm(["policy=heuristic", "forward_model=oracle", "threads=1", f"cache_dir={tmp_path}"])
        assert torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(before)


def test_retrain_ratio_pairs_each_configuration_with_its_policys_retraining():
    """retraining's median steps to the source return over GSRL's, per policy; None if one never got there."""
    results = {
        "dqn+oracle": {"median_steps_to_return": 500.0, "reached_return": 10},
        "dqn+learned": {"median_steps_to_return": None, "reached_return": 0},
        "dqn+retrain": {"median_steps_to_return": 40_000.0, "reached_return": 6},
        "heuristic+oracle": {"median_steps_to_return": 750.0, "reached_return": 10},
    }
    ratios = retrain_ratios(results)
    assert ratios == {"dqn+oracle": 80.0, "dqn+learned": None}
    lines = ratio_lines(results, ratios)
    assert "80.0×" in lines[0] and "10 vs 6 seeds" in lines[0] and "no ratio" in lines[1]
