"""Build the whole experiment from a config and run it: ``run(cfg) -> summary dict``.

``method=gsrl`` (the default) adapts the source policy through a translator; ``method=retrain``
trains a new DQN on the perturbed env instead; ``method=inverse_dynamics`` trains the translator
through an inverse dynamics model (appendix B). Both share the evaluation schedule, the metrics, the
outputs and the logging below, so their runs compare on one chart.
"""

from __future__ import annotations

import hashlib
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
from hydra.errors import InstantiationException
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf
from tqdm.auto import tqdm

from gsrl.adaptation import GSRL, AdaptationSettings, Diverged, TranslatorRun
from gsrl.checkpoint import (
    CHECKPOINT,
    env_state,
    global_rng_state,
    load_env_state,
    previous_run,
    save_atomic,
    set_global_rng_state,
)
from gsrl.config import validate
from gsrl.dynamics import collect_transitions, forward_model_errors
from gsrl.envs import make_env
from gsrl.errors import ConfigError
from gsrl.evaluation import Actor, Evaluator
from gsrl.files import writable_dir, write_json_atomic
from gsrl.inverse_dynamics import InverseDynamicsRun
from gsrl.loggers import MetricsCSV, NullLogger
from gsrl.plots import save_policy_maps
from gsrl.retrain import Retrain
from gsrl.specs import env_spec
from gsrl.translator import translator_for

FORWARD_MODEL_VALIDATION_STEPS = 2_000
RECOVERY_KEYS = ("steps_to_recovery", "episodes_to_recovery", "steps_to_return")  # set once, by evaluate()


class RunFailed(RuntimeError):
    """A run that started (outputs, logger) and then raised: its summary.json says ``failed``, why."""


def build(node: DictConfig, **kwargs: Any) -> Any:
    """``instantiate`` that lets a component's one-line ConfigError through unwrapped."""
    try:
        return instantiate(node, **kwargs)
    except InstantiationException as exc:
        if isinstance(exc.__cause__, ConfigError):
            raise exc.__cause__ from None
        raise


def seed_everything(seed: int) -> None:
    """One ``seed`` key for python, numpy and torch (envs are seeded through ``reset(seed=)``)."""
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def hydra_context() -> tuple[Path | None, str | None, str | None]:
    """Output dir, run name (from the overrides) and sweep group, when running under Hydra."""
    if not HydraConfig.initialized():
        return None, None, None
    hc = HydraConfig.get()
    name = hc.job.override_dirname or hc.job.name
    group = Path(hc.sweep.dir).name if hc.mode.name == "MULTIRUN" else None
    return Path(hc.runtime.output_dir), name, group


def policy_cache_key(cfg: DictConfig) -> dict[str, Any]:
    """The config that determines the source policy (plus the file's hash for ``policy=sb3``)."""
    key = OmegaConf.to_container(cfg.policy, resolve=True)
    key.pop("cache_dir", None)
    path = key.get("path")
    if path and Path(path).expanduser().is_file():
        key["sha256"] = hashlib.sha256(Path(path).expanduser().read_bytes()).hexdigest()
    return key


def build_policy(cfg: DictConfig):
    """Instantiate the source policy π (training and caching it on first use)."""
    return build(cfg.policy)


def checkpoint_steps(steps: int, eval_every: int, maps: int, explicit: list[int] | None = None) -> set[int]:
    """Steps with a policy map: ``explicit`` ones (figure 7), else step 0 and ``maps`` evenly spaced evals."""
    if explicit is not None:
        return set(explicit)
    evals = np.array(sorted(set(range(0, steps, eval_every)) | {steps}))
    wanted = np.linspace(0, steps, maps + 1)
    return {int(evals[np.abs(evals - w).argmin()]) for w in wanted}


METHODS = ("gsrl", "retrain", "inverse_dynamics")


def method_name(cfg: DictConfig) -> str:
    """``method.name``, checked: ``gsrl`` (the default), ``retrain`` (the paper's baseline) or
    ``inverse_dynamics`` (the paper's appendix B)."""
    name = cfg.method.name if cfg.get("method") is not None else "gsrl"
    if name not in METHODS:
        raise ConfigError(f"method.name={name!r} is invalid: allowed: {METHODS}")
    if name == "retrain" and cfg.method.get("hyperparams") is None:
        raise ConfigError("method.hyperparams=None is invalid: method=retrain needs DQN hyperparameters")
    return name


class GSRLRun(TranslatorRun):
    """GSRL as the pipeline drives it: the adaptation loop, its acting translator, its diagnostics."""

    label = "adaptation"  # progress bar

    def __init__(self, cfg: DictConfig, policy: Any, perturbation: Any):
        self.cfg, self.policy = cfg, policy
        self.spec = env_spec(cfg.env.id)
        self.forward_model = build(cfg.forward_model)(
            policy=policy, policy_key=policy_cache_key(cfg), cache_dir=cfg.cache_dir
        )
        settings: AdaptationSettings = build(cfg.adaptation)
        train_env = make_env(cfg.env.id, perturbation, cfg.env.full_state_init, cfg.env.max_episode_steps)
        self.translator = translator_for(
            cfg.env.id,
            train_env.observation_space.shape[0],
            settings.hidden,
            settings.population,
            settings.normalise_input,
        )
        self.normalise = self.translator.to_normalised
        self.agent = GSRL(
            train_env,
            policy,
            self.forward_model,
            self.translator,
            settings,
            cfg.lookahead,
            cfg.beta,
            cfg.seed,
        )

    def diagnostics(self) -> dict[str, Any]:
        """The forward model's 1- and λ-step errors on fresh transitions of the source policy, and
        what the ``auto`` settings resolved to (they follow f and the CPU, not the config alone)."""
        cfg = self.cfg
        validation = collect_transitions(
            cfg.env.id,
            self.policy,
            FORWARD_MODEL_VALIDATION_STEPS,
            0.3,
            cfg.seed + 1,
            cfg.env.full_state_init,
        )
        half_range = self.translator.half_range.numpy()
        resolved: dict[str, Any] = {
            "adaptation/scale_free_loss": self.agent.scale_free_loss,
            "adaptation/acting_average": self.agent.acting_rate,
        }
        net = getattr(self.forward_model, "net", None)  # a learned f: the precision its layers run in
        if net is not None:
            resolved["forward_model/dtype"] = str(net[0].weight.dtype).removeprefix("torch.")
        return {**forward_model_errors(self.forward_model, validation, cfg.lookahead, half_range), **resolved}

    def evaluate(self, evaluator: Evaluator) -> tuple[dict[str, Any], Actor]:
        """The acting translator's metrics (with ground-truth errors and losses) and π∘μ as an actor."""
        member = self.agent.selected
        translate = lambda o: self.agent.translate(o, member)  # noqa: E731
        metrics = {
            **evaluator.evaluate(translate),
            **self.agent.last_losses,
            "population/selected": member,
        }
        return metrics, evaluator.translated_actor(translate)

    def state_dict(self) -> dict[str, Any]:
        """The loop and its training env: what a checkpoint needs to continue this run exactly."""
        return {"agent": self.agent.state_dict(), "env": env_state(self.agent.env, self.spec)}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.agent.load_state_dict(state["agent"])
        load_env_state(self.agent.env, self.spec, state["env"])

    def save(self, path: Path) -> None:
        """The translator as π reads it: μ's acting copy in place of the online weights."""
        state = self.translator.state_dict()
        state |= {f"mu.{key}": value for key, value in self.agent.acting_mu.state_dict().items()}
        torch.save(state, path)


def build_retrain(cfg: DictConfig, perturbation: Any) -> Retrain:
    """A fresh DQN on the perturbed env, with the same full-state initialisation as GSRL's training env."""
    env = make_env(cfg.env.id, perturbation, cfg.env.full_state_init, cfg.env.max_episode_steps)
    return Retrain(env, OmegaConf.to_container(cfg.method.hyperparams, resolve=True), cfg.seed)


def build_logger(cfg: DictConfig) -> Any:
    """The configured logger (W&B's ``job_type`` follows ``method.name`` in conf/logger/wandb.yaml)."""
    return build(cfg.logger) if cfg.logger else NullLogger()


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


def run(cfg: DictConfig, output_dir: str | Path | None = None) -> dict[str, Any]:
    """Run one GSRL adaptation (or, ``method=retrain``, one retraining) and return its summary."""
    started = time.perf_counter()
    validate(cfg)
    method = method_name(cfg)  # before the output dir exists: bad input writes nothing
    hydra_dir, name, group = hydra_context()
    out = writable_dir(output_dir or hydra_dir or ".", "output_dir")
    with claimed(out):
        return run_in(cfg, method, out, name, group, started)


def run_in(
    cfg: DictConfig, method: str, out: Path, name: str | None, group: str | None, started: float
) -> dict[str, Any]:
    """The body of :func:`run`, in an output dir this process holds."""
    torch.set_num_threads(cfg.threads)
    seed_everything(cfg.seed)
    resolved = OmegaConf.to_container(cfg, resolve=True)
    writable_dir(cfg.cache_dir, "cache_dir")
    if cfg.resume and method != "gsrl":
        raise ConfigError(f"resume=true is not supported with method={method} (no checkpoints); drop resume")
    logger = build_logger(cfg)
    ended, saved = previous_run(out, resolved) if cfg.resume else (None, None)
    if ended is not None:  # a requeued job whose run already ended: nothing left to do
        return ended

    spec = env_spec(cfg.env.id)
    perturbation = build(cfg.perturbation)
    policy = build_policy(cfg)
    if method == "gsrl":
        runner = GSRLRun(cfg, policy, perturbation)
    elif method == "inverse_dynamics":
        runner = InverseDynamicsRun(cfg, policy, perturbation, build, policy_cache_key(cfg))
    else:
        runner = build_retrain(cfg, perturbation)
    evaluator = Evaluator(
        cfg.env.id,
        spec,
        perturbation,
        policy,
        runner.normalise,
        cfg.eval.episodes,
        cfg.eval.seed,
        cfg.eval.grid,
        cfg.env.max_episode_steps,
        cfg.eval.action_tolerance,
    )
    diagnostics = runner.diagnostics()

    logger.start(resolved, out, name, group, run_id=saved["wandb_id"] if saved else None)
    metrics_csv = MetricsCSV(out / "metrics.csv")
    map_steps = checkpoint_steps(cfg.steps, cfg.eval_every, cfg.eval.policy_maps, cfg.eval.get("map_steps"))
    maps: list[tuple[str, np.ndarray]] = [("source policy", evaluator.grid_actions)]
    summary: dict[str, Any] = {
        "source_return": evaluator.source_return,
        "source_return_std": evaluator.source_return_std,
        "steps_to_recovery": None,
        "episodes_to_recovery": None,
        "steps_to_return": None,  # return criterion alone: comparable with retrain's new policy
        "torch_threads": torch.get_num_threads(),  # as applied in this worker (``threads``)
        **diagnostics,
    }
    status, last, returns = "finished", {}, []
    adapt_started = time.perf_counter()
    checkpoint_every = cfg.checkpoint_every if method == "gsrl" else 0
    if saved is not None:
        runner.load_state_dict(saved["runner"])
        set_global_rng_state(saved["rng"])
        summary.update(saved["recovery"])
        returns, maps, last = saved["returns"], saved["maps"], saved["last"]
        metrics_csv.restore(saved["rows"])
        started -= saved["wall_s"]
        adapt_started -= saved["adapt_s"]

    def save_checkpoint() -> None:
        """Everything needed to continue from this env step (gsrl.checkpoint), written atomically."""
        now = time.perf_counter()
        state = {
            "config": resolved,
            "runner": runner.state_dict(),
            "rng": global_rng_state(),
            "recovery": {k: summary[k] for k in RECOVERY_KEYS},
            "returns": returns,
            "maps": maps,
            "last": last,
            "rows": metrics_csv.rows,
            "wall_s": now - started,
            "adapt_s": now - adapt_started,
            "wandb_id": logger.run_id,
        }
        save_atomic(out / CHECKPOINT, state)

    def evaluate() -> None:
        nonlocal last
        steps = runner.env_steps
        metrics, actor = runner.evaluate(evaluator)
        row = {
            "env_steps": steps,
            "episodes": runner.episodes,
            **metrics,
            "time/wall_s": time.perf_counter() - started,
        }
        row["eval/recovered"] = evaluator.recovered(
            row, cfg.eval.return_tolerance, cfg.eval.agreement_threshold
        )
        if summary["steps_to_return"] is None and evaluator.recovered(row, cfg.eval.return_tolerance, 0.0):
            summary["steps_to_return"] = steps
        if row["eval/recovered"] and summary["steps_to_recovery"] is None:
            summary["steps_to_recovery"] = steps
            summary["episodes_to_recovery"] = runner.episodes
        returns.append(row["eval/return"])
        metrics_csv.log(row)
        logger.log({k: v for k, v in row.items() if k != "env_steps"}, step=steps)
        if steps in map_steps:
            maps.append((f"after {steps} steps", evaluator.grid_actor_actions(actor)))
            image = save_policy_maps(
                out / f"policy_map_{steps:07d}.png", spec, evaluator.grid_states, [maps[0], maps[-1]]
            )
            logger.log_image("eval/policy_map", image, step=steps)
        last = row

    try:
        if saved is None:
            evaluate()
        bar = tqdm(total=cfg.steps, initial=runner.env_steps, desc=runner.label, unit="step", mininterval=1.0)
        with bar:

            def after_step() -> None:
                bar.update(1)
                steps = runner.env_steps
                if steps % cfg.eval_every == 0 or steps == cfg.steps or steps in map_steps:
                    evaluate()
                    bar.set_postfix(ret=f"{last['eval/return']:.0f}", agree=f"{last['eval/agreement']:.2f}")
                if checkpoint_every and steps % checkpoint_every == 0 and steps < cfg.steps:
                    save_checkpoint()

            runner.train(cfg.steps, after_step)
    except Diverged as exc:
        status = "diverged"
        summary["error"] = str(exc)
    except BaseException as exc:
        status = "failed"
        summary["error"] = f"{type(exc).__name__}: {exc}"
        if isinstance(exc, Exception):  # even a ConfigError: the run had started (Ctrl-C stays as is)
            raise RunFailed(summary["error"]) from exc
        raise
    finally:
        adapt_s = time.perf_counter() - adapt_started
        summary.update(
            status=status,
            final_return=last.get("eval/return"),
            final_agreement=last.get("eval/agreement"),
            final_gt_error=last.get("translator/gt_error"),
            recovered_at_end=bool(last.get("eval/recovered", False)),
            auc_return=float(np.mean(returns)) if returns else None,
            objective=float(np.mean(returns)) if returns else None,
            env_steps=runner.env_steps,
            episodes=runner.episodes,
            wall_s=time.perf_counter() - started,
            env_steps_per_s=runner.env_steps / adapt_s if adapt_s > 0 else None,
            output_dir=str(out),
            config=resolved,
        )
        model_file, artifact_name = runner.artifact
        runner.save(out / model_file)
        if len(maps) > 1:
            np.savez(
                out / "policy_maps.npz",
                states=evaluator.grid_states,
                **{title: a for title, a in maps},
            )
            save_policy_maps(out / "policy_maps.png", spec, evaluator.grid_states, maps)
        write_json_atomic(out / "summary.json", summary)
        if status != "failed":  # the outcome is on disk: a resume returns it, the checkpoint is spent
            (out / CHECKPOINT).unlink(missing_ok=True)
        logger.log_artifact(out / model_file, artifact_name, "model")
        logger.finish(summary, failed=status != "finished")
    return summary
