"""Faults and parallel runs, with real processes: kills, resume, shared caches, W&B trouble.

Every kill here is a real SIGKILL of a real process, every sweep a real joblib launch, every W&B run a
real offline run; nothing is mocked.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import REPO, TESTS, isolated_env
from test_adaptation import SPEC, make_agent
from test_launch import FAST, one_line_error
from test_pipeline import FAST as RUN_FAST
from test_pipeline import run_numbers

from gsrl.checkpoint import (
    CHECKPOINT,
    env_state,
    global_rng_state,
    load,
    load_env_state,
    set_global_rng_state,
)
from gsrl.dynamics import inference_dtype
from gsrl.errors import ConfigError
from gsrl.pipeline import run

pytestmark = pytest.mark.slow


# Not numbers of the run: they differ between any two jobs.
def spawn(tmp_path: Path, *args: str) -> subprocess.Popen:
    """``python launch.py *args`` in the background, in the same isolated environment as ``launch``."""
    env = {**os.environ, **isolated_env(tmp_path / "env"), "TQDM_DISABLE": "1"}
    env["PYTHONPATH"] = os.pathsep.join(p for p in [str(TESTS), env.get("PYTHONPATH", "")] if p)
    env.pop("HYDRA_FULL_ERROR", None)
    return subprocess.Popen(
        [sys.executable, str(REPO / "launch.py"), *args],
        cwd=tmp_path,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )


def wait_while_running(proc: subprocess.Popen, ready, timeout: float = 240) -> None:
    """Return as soon as ``ready()`` holds; fail if ``proc`` ended first or time ran out."""
    deadline = time.monotonic() + timeout
    while not ready():
        assert proc.poll() is None, f"ended before it was ready: {proc.stderr.read()[-3000:]}"
        assert time.monotonic() < deadline, "timed out waiting"
        time.sleep(0.01)


def kill_when(proc: subprocess.Popen, ready, timeout: float = 240) -> None:
    """SIGKILL ``proc`` as soon as ``ready()`` holds; fail if it ended on its own first."""
    wait_while_running(proc, ready, timeout)
    proc.send_signal(signal.SIGKILL)
    proc.wait(30)
    assert proc.returncode == -signal.SIGKILL


def summary_numbers(out: Path) -> dict:
    """summary.json without the entries that differ between any two jobs (and the config: resume=true)."""
    summary = run_numbers(json.loads((out / "summary.json").read_text()))
    return {k: v for k, v in summary.items() if k != "config"}


def metrics_rows(out: Path) -> list[dict]:
    """metrics.csv without the wall clock."""
    with (out / "metrics.csv").open() as fh:
        return [{k: v for k, v in row.items() if k != "time/adaptation_s"} for row in csv.DictReader(fh)]


# ------------------------------------------------------------------ checkpoint and resume
@pytest.mark.parametrize(
    "settings",
    [
        {},
        {"acting_average": 0.05},
        {"targets": "stored", "target_update_every": 40, "normalise_input": False},
    ],
    ids=["attached", "attached-acting-average", "stored"],
)
def test_loop_continues_from_its_state_dict_exactly(settings):
    """A new loop loaded with another's state (and its env's) then runs exactly as the original goes on."""
    kwargs = dict(perturbation="swap_scale", max_steps=60, batch_size=16, train_freq=3)
    # 3 members and any margin: one that is neither the best nor the acting one gets restarted
    kwargs.update(population=3, reinit_ratio=1.0001, reinit_patience=20, **settings)
    original = make_agent(**kwargs)
    for _ in range(130):  # mid-episode, with pending windows, after restarts
        original.step()
    assert original.population.restarts > 0 and original.collector.pending
    assert len(original.collector.traj_act) > 0
    snapshot = original.state_dict(), env_state(original.env, SPEC), global_rng_state()
    resumed = make_agent(**kwargs, seed=7)  # another seed: everything must come from the state
    resumed.load_state_dict(snapshot[0])
    load_env_state(resumed.env, SPEC, snapshot[1])
    for agent in (original, resumed):
        set_global_rng_state(snapshot[2])
        for _ in range(120):
            agent.step()
    assert resumed.env_steps == original.env_steps == 250 and resumed.episodes == original.episodes
    assert resumed.selected == original.selected
    assert resumed.population.restarts == original.population.restarts
    for key, value in original.translator.state_dict().items():
        assert torch.equal(resumed.translator.state_dict()[key], value), key
    for copy_of in ("target_mu", "acting_mu"):
        for key, value in copy_mu(original, copy_of).items():
            assert torch.equal(copy_mu(resumed, copy_of)[key], value), (copy_of, key)
    assert (resumed.buffer.future == original.buffer.future).all()
    assert original.buffer.size == resumed.buffer.size


def copy_mu(agent, which: str) -> dict:
    """The weights of the loop's copy of μ (the stored targets' μ̄, the acting average), if it has one."""
    mu = agent.target_mu if which == "target_mu" else agent.population.acting_mu
    return {} if mu is None else mu.state_dict()


def test_env_state_restores_the_sensor_noise_stream():
    """A noisy sensor's RNG is part of the env state: after a restore, the same actions give the
    same noisy observations as the original env's continuation."""
    from gsrl.envs import make_env
    from gsrl.perturbations import Noise

    def noisy_env():
        return make_env("MountainCar-v0", Noise(std=0.05, env_id="MountainCar-v0"), True, 200)

    original = noisy_env()
    original.reset(seed=0)
    for _ in range(30):
        original.step(1)
    snapshot = env_state(original, SPEC)
    resumed = noisy_env()
    resumed.reset(seed=5)  # another seed: the noise stream must come from the snapshot
    load_env_state(resumed, SPEC, snapshot)
    for a in [0, 2, 1, 2, 0, 1, 1, 2]:
        np.testing.assert_array_equal(resumed.step(a)[0], original.step(a)[0])


def test_killed_job_resumes_to_the_same_numbers(launch, tmp_path):
    """SIGKILL after the first checkpoint, then resume=true in the same dir: the uninterrupted run's
    summary, metrics rows and translator, and the same W&B run id."""
    args = [
        *FAST,
        "steps=700",
        "eval_every=100",
        "checkpoint_every=200",
        "adaptation.learning_starts=50",
        f"cache_dir={tmp_path / 'cache'}",
    ]
    full, killed = tmp_path / "full", tmp_path / "killed"
    assert launch(*args, f"hydra.run.dir={full}").returncode == 0
    assert not (full / CHECKPOINT).exists()  # a finished run leaves no checkpoint behind
    proc = spawn(tmp_path, *args, f"hydra.run.dir={killed}")
    kill_when(proc, lambda: (killed / CHECKPOINT).exists())
    assert not (killed / "summary.json").exists()
    assert load(killed / CHECKPOINT)["runner"]["agent"]["collector"]["counters"][0] in (200, 400, 600)
    proc = launch(*args, "resume=true", f"hydra.run.dir={killed}")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert summary_numbers(killed) == summary_numbers(full)
    assert metrics_rows(killed) == metrics_rows(full) and len(metrics_rows(full)) == 8
    a, b = torch.load(full / "translator.pt"), torch.load(killed / "translator.pt")
    assert all(torch.equal(a[k], b[k]) for k in a)
    runs = sorted(p.name for p in (killed / "wandb").glob("offline-run-*"))
    assert len(runs) == 2 and runs[0].split("-")[-1] == runs[1].split("-")[-1]  # one W&B run, resumed
    assert not (killed / CHECKPOINT).exists()


def test_a_second_run_in_a_busy_output_dir_is_one_line_and_harms_nothing(launch, tmp_path):
    """While a run writes to hydra.run.dir, another run there stops in one line; the first finishes intact."""
    out = tmp_path / "shared"
    args = [*FAST, "logger=none", "steps=1500", "eval_every=500", f"hydra.run.dir={out}"]
    first = spawn(tmp_path, *args)
    wait_while_running(first, lambda: (out / "metrics.csv").exists())  # it holds the dir, and writes
    line = one_line_error(launch(*args, "seed=1"))
    assert "hydra.run.dir=" in line and "in use by another gsrl run" in line
    assert first.wait(300) == 0, first.stderr.read()[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "finished" and summary["env_steps"] == 1500
    assert summary["config"]["seed"] == 0  # the second run's seed=1 never reached this dir
    assert [int(r["env_steps"]) for r in metrics_rows(out)] == [0, 500, 1000, 1500]


def test_runs_launched_together_get_their_own_output_dirs(tmp_path):
    """Two launches at once (often within one second) each write a dir of their own under outputs/."""
    runs = [spawn(tmp_path, *FAST, "logger=none", "steps=200", f"seed={seed}") for seed in (0, 1)]
    for proc in runs:
        assert proc.wait(300) == 0, proc.stderr.read()[-3000:]
    summaries = [json.loads(p.read_text()) for p in (tmp_path / "outputs").glob("*/*/summary.json")]
    assert sorted(s["config"]["seed"] for s in summaries) == [0, 1]


def test_resume_of_an_ended_run_returns_its_summary(compose_cfg, tmp_path):
    """resume=true where the run already finished (a requeued job): its summary, nothing re-run."""
    cfg = [*RUN_FAST, "steps=100", "eval_every=50", "adaptation.learning_starts=50"]
    first = run(compose_cfg(*cfg), output_dir=tmp_path / "out")
    written = (tmp_path / "out" / "metrics.csv").stat().st_mtime_ns
    again = run(compose_cfg(*cfg, "resume=true"), output_dir=tmp_path / "out")
    assert again == json.loads(json.dumps(first)) and again["status"] == "finished"
    with pytest.raises(ConfigError) as ended:  # without resume: refused, the finished run kept
        run(compose_cfg(*cfg), output_dir=tmp_path / "out")
    assert "holds a run that ended" in str(ended.value) and "\n" not in str(ended.value)
    moved = run(
        compose_cfg(*cfg, "resume=true", f"cache_dir={tmp_path / 'moved'}"), output_dir=tmp_path / "out"
    )
    assert moved == again and (tmp_path / "out" / "metrics.csv").stat().st_mtime_ns == written
    with pytest.raises(ConfigError) as info:
        run(compose_cfg(*cfg, "resume=true", "lookahead=3"), output_dir=tmp_path / "out")
    message = str(info.value)
    assert message.startswith("resume=true: lookahead=3 (was 10)") and "\n" not in message


def test_resume_with_retrain_is_one_line(launch, tmp_path):
    """method=retrain has no checkpoints: resume=true says so in one line, before any work."""
    proc = launch(*FAST, "logger=none", "method=retrain", "resume=true", f"hydra.run.dir={tmp_path / 'o'}")
    assert one_line_error(proc).startswith("gsrl: error: resume=true is not supported with method=retrain")


CHECKPOINT_WRITER = """
import sys, torch
from pathlib import Path
from gsrl.checkpoint import save_atomic
path = Path(sys.argv[1])
for n in range(10**6):
    save_atomic(path, {"n": n, "payload": torch.full((4_000_000,), float(n))})
    print(n, flush=True)
"""


def test_kill_mid_write_leaves_the_previous_checkpoint(tmp_path):
    """SIGKILL while a 16 MB checkpoint is being written or synced (its temporary file is left behind,
    partial or whole, depending on where the kill lands): the file on disk is a complete older one."""
    path = tmp_path / CHECKPOINT
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    for attempt in range(20):  # until the kill lands mid-write (its temporary file is left behind)
        proc = subprocess.Popen(
            [sys.executable, "-c", CHECKPOINT_WRITER, str(path)], env=env, stdout=subprocess.PIPE, text=True
        )
        proc.stdout.readline()  # one complete checkpoint exists
        time.sleep(0.05 + 0.013 * attempt)
        proc.send_signal(signal.SIGKILL)
        proc.wait(30)
        tmp = list(tmp_path.glob(f".{CHECKPOINT}.tmp-*"))
        state = load(path)
        assert torch.equal(state["payload"], torch.full((4_000_000,), float(state["n"])))
        if tmp:
            assert tmp[0].stat().st_size <= path.stat().st_size  # never more than one whole checkpoint
            return
    pytest.fail("no kill landed mid-write in 20 attempts")


# ------------------------------------------------------------------ caches under concurrency and kills
TINY_LEARNED = [
    "forward_model=learned",
    "forward_model.transitions=600",
    "forward_model.hidden=16",
    "forward_model.layers=1",
    "forward_model.epochs=1",
]


def cache_log_lines(root: Path, word: str) -> list[str]:
    """The cache's log lines (Hydra's launch.log of every job under ``root``) that contain ``word``."""
    return [
        line
        for log in root.rglob("launch.log")
        for line in log.read_text().splitlines()
        if f"cache: {word}" in line
    ]


def test_parallel_sweep_builds_a_shared_artifact_once(launch, tmp_path):
    """4 joblib jobs at once, on an empty cache, all needing one learned forward model: one build."""
    pytest.importorskip("hydra_plugins.hydra_joblib_launcher")
    sweep, cache = tmp_path / "sweep", tmp_path / "cache"
    proc = launch(
        "-m",
        *FAST,
        *TINY_LEARNED,
        "logger=none",
        "steps=20",
        "eval_every=20",
        "seed=0,1,2,3",
        "hydra/launcher=joblib",
        "hydra.launcher.n_jobs=4",
        f"cache_dir={cache}",
        f"hydra.sweep.dir={sweep}",
        timeout=400,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    built = cache_log_lines(sweep, "building forward_model/")
    used = cache_log_lines(sweep, "using forward_model/")
    assert len(built) == 1 and len(used) == 3, (built, used)
    assert len(list((cache / "forward_model").glob("*/model.pt"))) == 1
    assert not list((cache / "forward_model").glob(".tmp-*"))
    assert len({line.split("forward_model/")[1][:16] for line in built + used}) == 1  # one artifact
    summaries = [summary_numbers(job) for job in sweep.iterdir() if job.is_dir()]
    assert all(summary["status"] == "finished" for summary in summaries)
    # the auto settings as resolved for a learned f on this CPU
    dtype = str(inference_dtype("auto")).removeprefix("torch.")
    assert {(s["adaptation/acting_average"], s["forward_model/dtype"]) for s in summaries} == {(0.005, dtype)}


def test_kill_mid_build_leaves_nothing_to_load_and_a_later_job_rebuilds(launch, tmp_path):
    """SIGKILL while a forward model is being built: no artifact appears, the next job builds it."""
    cache = tmp_path / "cache"
    args = [*FAST, *TINY_LEARNED, "forward_model.transitions=20000", "logger=none", f"cache_dir={cache}"]
    args += ["steps=20", "eval_every=20"]
    root = cache / "forward_model"
    proc = spawn(tmp_path, *args, f"hydra.run.dir={tmp_path / 'killed'}")
    kill_when(proc, lambda: root.is_dir() and any(root.glob(".tmp-*")))  # lock held, build under way
    assert not [p for p in root.iterdir() if p.is_dir() and not p.name.startswith(".tmp-")]
    left = list(root.glob(".tmp-*"))
    proc = launch(*args, f"hydra.run.dir={tmp_path / 'later'}")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert len(cache_log_lines(tmp_path / "later", "building forward_model/")) == 1
    assert len(list(root.glob("*/model.pt"))) == 1
    assert left and not any(p.exists() for p in left)  # the killed builder's leftovers are gone
    assert json.loads((tmp_path / "later" / "summary.json").read_text())["status"] == "finished"


# ------------------------------------------------------------------ W&B trouble
def test_wandb_trouble_is_a_warning_and_changes_no_number(launch, tmp_path):
    """W&B cannot create its run dir (a regular file in the way, even for root), or its dir is a full
    4 KiB tmpfs (if this machine lets us mount one): each run finishes, writes its local files and gets
    exactly the numbers of logger=none."""
    args = [*FAST, "steps=200", "eval_every=100", f"cache_dir={tmp_path / 'cache'}"]
    plain, blocked, full = tmp_path / "plain", tmp_path / "blocked", tmp_path / "full"
    assert launch(*args, "logger=none", f"hydra.run.dir={plain}").returncode == 0
    blocked.mkdir()
    (blocked / "wandb").write_text("not a directory")
    proc = launch(*args, "logger=wandb", f"hydra.run.dir={blocked}")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "wandb init failed, continuing with local files only" in proc.stderr
    assert summary_numbers(blocked) == summary_numbers(plain)
    assert metrics_rows(blocked) == metrics_rows(plain) and len(metrics_rows(plain)) == 3
    (full / "wandb").mkdir(parents=True)
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=4k", "tmpfs", str(full / "wandb")]).returncode:
        pytest.skip("cannot mount a tmpfs here (needs root and CAP_SYS_ADMIN): full-disk case not run")
    try:
        proc = launch(*args, "logger=wandb", f"hydra.run.dir={full}")
        assert proc.returncode == 0, proc.stderr[-3000:]
        assert os.statvfs(full / "wandb").f_bavail == 0  # W&B really did fill it
    finally:
        subprocess.run(["umount", str(full / "wandb")], check=True)
    assert summary_numbers(full) == summary_numbers(plain)
    assert metrics_rows(full) == metrics_rows(plain)


def test_misspelt_wandb_mode_is_one_line(launch, tmp_path):
    """logger.mode=ofline is bad input, not W&B trouble: one line listing the modes, before any work."""
    proc = launch(*FAST, "logger.mode=ofline", f"hydra.run.dir={tmp_path / 'o'}")
    line = one_line_error(proc)
    assert line == "gsrl: error: logger.mode='ofline' is invalid: allowed: ('offline', 'online', 'disabled')"
