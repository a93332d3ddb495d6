"""launch.py end to end, as a user runs it: one job, a multirun sweep, and a bad value."""

from __future__ import annotations

import csv
import json

import pytest
from test_sweeps import override_dirname, wandb_records

pytestmark = pytest.mark.slow

SUMMARY_KEYS = {
    "source_return",
    "final_return",
    "final_agreement",
    "final_gt_error",
    "recovered_at_end",
    "steps_to_recovery",
    "env_steps",
    "wall_s",
    "env_steps_per_s",
    "config",
}
FAST = ["policy=heuristic", "forward_model=oracle", "eval.episodes=3", "eval.grid=11"]


def test_single_run_writes_summary_metrics_and_offline_wandb_run(launch, tmp_path):
    """The README's fast command finishes and leaves summary.json, metrics.csv and a W&B run."""
    out = tmp_path / "run"
    proc = launch(
        *FAST,
        "steps=300",
        "eval_every=100",
        f"cache_dir={tmp_path / 'cache'}",
        f"hydra.run.dir={out}",
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary) >= SUMMARY_KEYS
    assert summary["status"] == "finished" and summary["env_steps"] == 300
    assert summary["config"]["steps"] == 300
    assert summary["config"]["policy"] == {"_target_": "gsrl.policies.heuristic", "env_id": "MountainCar-v0"}
    assert summary["source_return"] > -200 and summary["env_steps_per_s"] > 0
    rows = list(csv.DictReader((out / "metrics.csv").open()))
    assert [int(r["env_steps"]) for r in rows] == [0, 100, 200, 300]
    assert float(rows[-1]["translator/gt_error"]) == pytest.approx(summary["final_gt_error"])
    assert (out / "translator.pt").is_file() and (out / ".hydra" / "config.yaml").is_file()
    runs = list((out / "wandb").glob("offline-run-*"))
    assert len(runs) == 1 and list(runs[0].glob("run-*.wandb"))
    assert wandb_records(out)["run"].display_name == override_dirname(out)  # named by its overrides
    assert "policy=heuristic" in override_dirname(out)
    assert "[gsrl] finished" in proc.stdout
    assert not (out / ".gsrl-run.lock").exists()  # the run's claim on its dir ends with it
    # the wall-time column counts from the adaptation's start, not the pre-change training's
    assert (
        0 <= float(rows[0]["time/adaptation_s"]) < float(rows[-1]["time/adaptation_s"]) <= summary["wall_s"]
    )


def test_multirun_sweep_writes_one_job_dir_per_value(launch, tmp_path):
    """`-m lookahead=1,3` runs two independent jobs, each with its own summary and W&B run."""
    sweep = tmp_path / "sweep"
    proc = launch(
        "-m",
        "lookahead=1,3",
        *FAST,
        "steps=200",
        "eval_every=100",
        f"cache_dir={tmp_path / 'cache'}",
        f"hydra.sweep.dir={sweep}",
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    jobs = sorted(p for p in sweep.iterdir() if p.is_dir())
    assert [p.name for p in jobs] == ["0", "1"]
    lookaheads = []
    for job in jobs:
        summary = json.loads((job / "summary.json").read_text())
        assert summary["status"] == "finished" and summary["output_dir"] == str(job)
        lookaheads.append(summary["config"]["lookahead"])
        assert len(list((job / "wandb").glob("offline-run-*"))) == 1
    assert lookaheads == [1, 3]


BAD_VALUES = [
    (["steps=0"], "steps", "> 0"),
    (["steps=-5"], "steps", "> 0"),
    (["beta=-1"], "beta", ">= 0"),
    (["lookahead=0"], "lookahead", ">= 1"),
    (["eval_every=0"], "eval_every", "> 0"),
    (["perturbation=custom"], "perturbation.fn", "Missing mandatory value"),
    (["perturbation=custom", "perturbation.fn=no_such_module_xyz.fn"], "perturbation.fn", "not importable"),
    (["perturbation=custom", "perturbation.fn=custom_perturbations.raises"], "perturbation.fn", "raised"),
    (
        [
            "perturbation=custom",
            "perturbation.fn=custom_perturbations.changing_shape",
            "env.full_state_init=true",
        ],
        "perturbation.fn",
        "must not change",
    ),
    (["policy=sb3", "policy.path={tmp}/missing.zip"], "policy.path", "does not exist"),
    (["cache_dir={tmp}/afile/cache"], "cache_dir", "not writable"),
    (["hydra.run.dir={tmp}/afile/out"], "hydra.run.dir", "not writable"),
]


def one_line_error(proc) -> str:
    """launch.py's contract for bad input: exit 2, one `gsrl: error:` line on stderr, no traceback."""
    assert proc.returncode == 2, proc.stderr[-3000:]
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("gsrl: error: "), proc.stderr
    assert "Traceback" not in proc.stdout + proc.stderr
    return lines[0]


@pytest.mark.parametrize("overrides, key, allowed", BAD_VALUES, ids=[" ".join(o) for o, _, _ in BAD_VALUES])
def test_bad_value_exits_nonzero_with_one_line_error(launch, tmp_path, overrides, key, allowed):
    """A bad value stops launch.py with one stderr line naming the key, the value and what is allowed."""
    (tmp_path / "afile").write_text("a regular file: nothing can be created under it, even by root")
    out = tmp_path / "bad"
    overrides = [o.format(tmp=tmp_path) for o in overrides]
    proc = launch(
        *FAST,
        "logger=none",
        "steps=400",
        "eval_every=200",
        f"cache_dir={tmp_path / 'cache'}",
        f"hydra.run.dir={out}",
        *overrides,
        timeout=120,
    )
    line = one_line_error(proc)
    assert f"{key}=" in line and allowed in line
    assert not (out / "summary.json").exists()


@pytest.mark.parametrize("override", ["lookahead=2.5", "lookahead=abc", "beta=x", "steps=1e3"])
def test_mistyped_value_is_reported_by_hydra_naming_the_key(launch, tmp_path, override):
    """The schema's types reject a non-integer before main runs; Hydra's short report names the key."""
    proc = launch(*FAST, "logger=none", override, f"hydra.run.dir={tmp_path / 'bad'}", timeout=120)
    key, value = override.split("=")
    assert proc.returncode != 0
    assert f"full_key: {key}" in proc.stderr and value in proc.stderr
    assert "Traceback" not in proc.stdout + proc.stderr
    assert len(proc.stderr.strip().splitlines()) <= 8, proc.stderr


def test_unknown_group_option_lists_the_allowed_ones(launch, tmp_path):
    """perturbation=nope: Hydra names the missing option and lists the available ones."""
    proc = launch("perturbation=nope", f"hydra.run.dir={tmp_path / 'bad'}", timeout=120)
    assert proc.returncode != 0
    assert "Could not find 'perturbation/nope'" in proc.stderr
    for option in ("custom", "identity", "swap_scale"):
        assert f"\t{option}\n" in proc.stderr
    assert "Traceback" not in proc.stdout + proc.stderr


def test_custom_perturbation_from_pythonpath(launch, tmp_path):
    """perturbation=custom with a user module on PYTHONPATH runs with a 3-sensor encoding."""
    out = tmp_path / "custom"
    proc = launch(
        *FAST,
        "logger=none",
        "perturbation=custom",
        "perturbation.fn=custom_perturbations.three_features",
        "steps=50",
        "eval_every=50",
        f"cache_dir={tmp_path / 'cache'}",
        f"hydra.run.dir={out}",
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "finished"
    assert summary["config"]["perturbation"]["fn"] == "custom_perturbations.three_features"


def test_perturbation_that_does_not_fit_the_env_fails_before_any_training(launch, tmp_path):
    """env=cartpole perturbation=swap_scale (MountainCar's 2 × 2 matrix): one line naming the key and
    the perturbations that fit, before the source policy (a DQN here) is trained or cached."""
    cache = tmp_path / "cache"
    proc = launch(
        "env=cartpole", "perturbation=swap_scale", f"cache_dir={cache}", f"hydra.run.dir={tmp_path / 'o'}"
    )
    line = one_line_error(proc)
    assert line.startswith("gsrl: error: perturbation.matrix has 2 columns but the observation has 4 entries")
    assert "allowed:" in line and "affine" in line and "redundant" in line
    assert not (cache / "policy").exists() and not (cache / "forward_model").exists()


def test_custom_perturbation_of_every_channel_runs_on_cartpole(launch, tmp_path):
    """perturbation=custom on CartPole, whose velocity bounds are infinite: the output size is probed
    at a finite point, and a smooth map that mixes all four channels runs."""
    out = tmp_path / "custom"
    proc = launch(
        "env=cartpole",
        *FAST,
        "logger=none",
        "perturbation=custom",
        "perturbation.fn=custom_perturbations.mix_all",
        "steps=50",
        "eval_every=50",
        f"cache_dir={tmp_path / 'cache'}",
        f"hydra.run.dir={out}",
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert json.loads((out / "summary.json").read_text())["status"] == "finished"


def test_unwritable_sweep_dir_is_one_line(launch, tmp_path):
    """-m with hydra.sweep.dir under a regular file: one line before any job starts."""
    (tmp_path / "afile").write_text("")
    proc = launch(
        "-m", *FAST, "lookahead=1,3", f"hydra.sweep.dir={tmp_path / 'afile' / 'sweep'}", timeout=120
    )
    line = one_line_error(proc)
    assert line.startswith("gsrl: error: hydra.sweep.dir=") and "not writable" in line


def test_policy_for_another_env_is_one_line(launch, tmp_path):
    """policy=sb3 with a DQN saved for CartPole-v1: the spaces mismatch is one line naming policy.path."""
    import gymnasium as gym
    from stable_baselines3 import DQN

    path = tmp_path / "cartpole_dqn.zip"
    DQN("MlpPolicy", gym.make("CartPole-v1"), device="cpu").save(path)
    proc = launch(
        *FAST, "logger=none", "policy=sb3", f"policy.path={path}", f"hydra.run.dir={tmp_path / 'o'}"
    )
    line = one_line_error(proc)
    assert line.startswith(f"gsrl: error: policy.path='{path}'") and "env.id='MountainCar-v0'" in line


def test_full_error_keeps_the_traceback(tmp_path):
    """HYDRA_FULL_ERROR=1: the bad value raises with Python's traceback, for debugging."""
    import os
    import subprocess
    import sys

    from conftest import REPO, isolated_env

    env = {**os.environ, **isolated_env(tmp_path / "env"), "HYDRA_FULL_ERROR": "1"}
    proc = subprocess.run(
        [sys.executable, str(REPO / "launch.py"), *FAST, "logger=none", "steps=0"],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode != 0
    assert "Traceback" in proc.stderr and "ConfigError: steps=0 is invalid" in proc.stderr


def test_bad_value_in_a_parallel_sweep_is_one_line(launch, tmp_path):
    """A joblib sweep (2 jobs at a time) with one bad value: one line naming it, non-zero exit."""
    pytest.importorskip("hydra_plugins.hydra_joblib_launcher")
    proc = launch(
        "-m",
        *FAST,
        "logger=none",
        "steps=20",
        "eval_every=10",
        "hydra/launcher=joblib",
        "hydra.launcher.n_jobs=2",
        "lookahead=0,1",
        f"cache_dir={tmp_path / 'cache'}",
        f"hydra.sweep.dir={tmp_path / 'sweep'}",
        timeout=180,
    )
    assert one_line_error(proc) == "gsrl: error: lookahead=0 is invalid: must be an integer >= 1"
