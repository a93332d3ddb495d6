"""Build the whole experiment from a config and run it: ``run(cfg) -> summary dict``.

The method (``conf/method/*.yaml``'s ``_target_``: GSRL, retraining, inverse dynamics) is a
:class:`gsrl.runner.Runner`; this module owns what every method shares, so their runs compare on
one chart: the evaluation schedule, metrics.csv and the logger, checkpoints and resume, policy maps,
and the summary.
"""

from __future__ import annotations

import random
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import torch
from filelock import FileLock, Timeout
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf
from tqdm.auto import tqdm

from gsrl.adaptation import Diverged
from gsrl.checkpoint import CHECKPOINT, previous_run, refuse_ended, set_global_rng_state
from gsrl.config import build, validate
from gsrl.errors import ConfigError
from gsrl.evaluation import Evaluator
from gsrl.files import writable_dir, write_json_atomic
from gsrl.loggers import NullLogger
from gsrl.perturbations import check_fits
from gsrl.recording import Recording
from gsrl.runner import Runner
from gsrl.specs import EnvSpec, env_spec


class RunFailed(RuntimeError):
    """A run that started (outputs, logger) and then raised: its summary.json says ``failed``, why."""


def seed_everything(seed: int) -> None:
    """One ``seed`` key for python, numpy and torch (envs are seeded through ``reset(seed=)``)."""
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def hydra_context() -> tuple[Path | None, str | None, str | None]:
    """Output dir, run name (from the overrides, as in sweeps) and sweep group, under Hydra."""
    if not HydraConfig.initialized():
        return None, None, None
    hc = HydraConfig.get()
    group = Path(hc.sweep.dir).name if hc.mode.name == "MULTIRUN" else None
    return Path(hc.runtime.output_dir), hc.job.override_dirname or "defaults", group


def build_logger(cfg: DictConfig) -> Any:
    """The configured logger (W&B's ``job_type`` follows ``method.name`` in conf/logger/wandb.yaml)."""
    return build(cfg.logger) if cfg.logger else NullLogger()


def build_evaluator(cfg: DictConfig, spec: EnvSpec, perturbation: Any, policy: Any) -> Evaluator:
    """The ground-truth judge of every method's actor, with the source policy's reference."""
    ev = cfg.eval
    return Evaluator(
        spec,
        perturbation,
        policy,
        ev.episodes,
        ev.seed,
        ev.grid,
        cfg.env.max_episode_steps,
        ev.action_tolerance,
    )


@contextmanager
def claimed(out: Path) -> Iterator[None]:
    """Hold ``out`` for one run at a time: two runs in one dir would overwrite each other's files."""
    lock = FileLock(out / ".gsrl-run.lock")
    try:
        lock.acquire(timeout=0)
    except Timeout:
        raise ConfigError(
            f"hydra.run.dir={str(out)!r} is in use by another gsrl run: give each run its own hydra.run.dir"
        ) from None
    try:
        yield
    finally:
        lock.release()
        Path(lock.lock_file).unlink(missing_ok=True)  # a finished run leaves no lock file behind


def run(cfg: DictConfig, output_dir: str | Path | None = None) -> dict[str, Any]:
    """Run one job (GSRL's adaptation, or another method's) and return its summary."""
    started = time.perf_counter()
    validate(cfg)  # before the output dir exists: bad input writes nothing
    hydra_dir, name, group = hydra_context()
    out = writable_dir(output_dir or hydra_dir or ".", "output_dir")
    with claimed(out):
        return run_in(cfg, out, name, group, started)


def run_in(cfg: DictConfig, out: Path, name: str | None, group: str | None, started: float) -> dict[str, Any]:
    """The body of :func:`run`, in an output dir this process holds."""
    torch.set_num_threads(cfg.threads)
    seed_everything(cfg.seed)
    resolved = OmegaConf.to_container(cfg, resolve=True, enum_to_str=True)
    writable_dir(cfg.cache_dir, "cache_dir")
    logger = build_logger(cfg)
    if cfg.resume:
        ended, saved = previous_run(out, resolved)
    else:
        refuse_ended(out)
        ended, saved = None, None
    if ended is not None:  # a requeued job whose run already ended: nothing left to do
        return ended
    spec = env_spec(cfg.env.id)
    perturbation = build(cfg.perturbation)
    check_fits(perturbation, spec)  # the config and the env's spaces alone: before any training
    policy = build(cfg.policy)
    runner: Runner = build(cfg.method)(cfg=cfg, spec=spec, policy=policy, perturbation=perturbation)
    evaluator = build_evaluator(cfg, spec, perturbation, policy)
    diagnostics = runner.diagnostics()
    logger.start(resolved, out, name, group, run_id=saved["wandb_id"] if saved else None)
    recording = Recording(cfg, out, spec, evaluator, diagnostics)
    if saved is not None:
        runner.load_state_dict(saved["runner"])
        set_global_rng_state(saved["rng"])
        recording.restore(saved)
        started -= saved["wall_s"]
    status = "finished"
    try:
        train(cfg, runner, recording, logger, resolved, started, resumed=saved is not None)
    except Diverged as exc:
        status = "diverged"
        recording.summary["error"] = str(exc)
    except BaseException as exc:
        status = "failed"
        recording.summary["error"] = f"{type(exc).__name__}: {exc}"
        if isinstance(exc, Exception):  # even a ConfigError: the run had started (Ctrl-C stays as is)
            raise RunFailed(recording.summary["error"]) from exc
        raise
    finally:
        summary = finish(runner, recording, logger, status, resolved, started)
    return summary


def train(
    cfg: DictConfig,
    runner: Runner,
    recording: Recording,
    logger: Any,
    resolved: dict[str, Any],
    started: float,
    resumed: bool,
) -> None:
    """The method's training with the shared schedule: evaluations, policy maps and checkpoints."""
    checkpoint_every = cfg.checkpoint_every if runner.resumable else 0
    if not resumed:
        recording.evaluate(runner, logger)
    bar = tqdm(total=cfg.steps, initial=runner.env_steps, desc=runner.label, unit="step", mininterval=1.0)
    with bar:

        def after_step() -> bool:
            bar.update(1)
            steps = runner.env_steps
            if recording.due(steps):
                last = recording.evaluate(runner, logger)
                bar.set_postfix(ret=f"{last['eval/return']:.0f}", agree=f"{last['eval/agreement']:.2f}")
                if recording.stops():
                    return True
            if checkpoint_every and steps % checkpoint_every == 0 and steps < cfg.steps:
                recording.save_checkpoint(runner, resolved, logger.run_id, time.perf_counter() - started)
            return False

        runner.train(cfg.steps, after_step)


def finish(
    runner: Runner, recording: Recording, logger: Any, status: str, resolved: dict[str, Any], started: float
) -> dict[str, Any]:
    """The outcome on disk and in the logger, whatever ended the run: summary, model, policy maps."""
    summary = recording.final_summary(runner, status, resolved, time.perf_counter() - started)
    model_file, artifact_name = runner.artifact
    runner.save(recording.out / model_file)
    recording.save_policy_maps()
    write_json_atomic(recording.out / "summary.json", summary)
    if status != "failed":  # the outcome is on disk: a resume returns it, the checkpoint is spent
        (recording.out / CHECKPOINT).unlink(missing_ok=True)
    logger.log_artifact(recording.out / model_file, artifact_name, "model")
    logger.finish(summary, failed=status != "finished")
    return summary
