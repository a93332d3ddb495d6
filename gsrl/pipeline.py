"""Build the whole GSRL experiment from a config and run it: ``run(cfg) -> summary dict``."""

from __future__ import annotations

import hashlib
import random
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from hydra.core.hydra_config import HydraConfig
from hydra.errors import InstantiationException
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf
from tqdm.auto import tqdm

from gsrl.adaptation import GSRL, AdaptationSettings, Diverged
from gsrl.cache import writable_dir
from gsrl.config import ConfigError, validate
from gsrl.dynamics import collect_transitions, forward_model_errors
from gsrl.envs import env_spec, make_env
from gsrl.evaluation import Evaluator
from gsrl.loggers import MetricsCSV, NullLogger, write_json_atomic
from gsrl.plots import save_policy_maps
from gsrl.translator import Translator

FORWARD_MODEL_VALIDATION_STEPS = 2_000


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


def checkpoint_steps(steps: int, eval_every: int, maps: int) -> set[int]:
    """Evaluation steps at which a policy map is drawn: step 0 and ``maps`` evenly spaced ones."""
    evals = np.array(sorted(set(range(0, steps, eval_every)) | {steps}))
    wanted = np.linspace(0, steps, maps + 1)
    return {int(evals[np.abs(evals - w).argmin()]) for w in wanted}


def run(cfg: DictConfig, output_dir: str | Path | None = None) -> dict[str, Any]:
    """Run one GSRL adaptation as configured and return its summary (also in summary.json)."""
    started = time.perf_counter()
    validate(cfg)
    hydra_dir, name, group = hydra_context()
    out = writable_dir(output_dir or hydra_dir or ".", "output_dir")
    torch.set_num_threads(cfg.threads)
    seed_everything(cfg.seed)
    resolved = OmegaConf.to_container(cfg, resolve=True)
    writable_dir(cfg.cache_dir, "cache_dir")

    spec = env_spec(cfg.env.id)
    perturbation = build(cfg.perturbation)
    policy = build_policy(cfg)
    forward_model = build(cfg.forward_model)(
        policy=policy, policy_key=policy_cache_key(cfg), cache_dir=cfg.cache_dir
    )
    settings: AdaptationSettings = build(cfg.adaptation)
    train_env = make_env(cfg.env.id, perturbation, cfg.env.full_state_init, cfg.env.max_episode_steps)
    old_space = make_env(cfg.env.id).observation_space
    if not (np.isfinite(old_space.low).all() and np.isfinite(old_space.high).all()):
        raise ConfigError(f"env.id={cfg.env.id!r} has unbounded old observations; not supported")
    translator = Translator(
        new_dim=train_env.observation_space.shape[0],
        old_low=torch.as_tensor(old_space.low, dtype=torch.float32),
        old_high=torch.as_tensor(old_space.high, dtype=torch.float32),
        hidden=settings.hidden,
        members=settings.population,
        normalise_input=settings.normalise_input,
    )
    agent = GSRL(train_env, policy, forward_model, translator, settings, cfg.lookahead, cfg.beta, cfg.seed)
    evaluator = Evaluator(
        cfg.env.id,
        spec,
        perturbation,
        policy,
        translator.to_normalised,
        cfg.eval.episodes,
        cfg.eval.seed,
        cfg.eval.grid,
        cfg.env.max_episode_steps,
    )
    validation = collect_transitions(
        cfg.env.id,
        policy,
        FORWARD_MODEL_VALIDATION_STEPS,
        0.3,
        cfg.seed + 1,
        cfg.env.full_state_init,
    )
    fm_errors = forward_model_errors(forward_model, validation, cfg.lookahead, translator.half_range.numpy())

    logger = build(cfg.logger) if cfg.logger else NullLogger()
    logger.start(resolved, out, name, group)
    metrics_csv = MetricsCSV(out / "metrics.csv")
    map_steps = checkpoint_steps(cfg.steps, cfg.eval_every, cfg.eval.policy_maps)
    maps: list[tuple[str, np.ndarray]] = [("source policy", evaluator.grid_actions)]
    summary: dict[str, Any] = {
        "source_return": evaluator.source_return,
        "source_return_std": evaluator.source_return_std,
        "steps_to_recovery": None,
        "episodes_to_recovery": None,
        **fm_errors,
    }
    status, last, returns = "finished", {}, []
    adapt_started = time.perf_counter()

    def evaluate() -> None:
        nonlocal last
        member = agent.selected
        translate = lambda o: translator.translate(o, member)  # noqa: E731
        row = {
            "env_steps": agent.env_steps,
            "episodes": agent.episodes,
            **evaluator.evaluate(translate),
            **agent.last_losses,
            "population/selected": member,
            "time/wall_s": time.perf_counter() - started,
        }
        row["eval/recovered"] = evaluator.recovered(
            row, cfg.eval.return_tolerance, cfg.eval.agreement_threshold
        )
        if row["eval/recovered"] and summary["steps_to_recovery"] is None:
            summary["steps_to_recovery"] = agent.env_steps
            summary["episodes_to_recovery"] = agent.episodes
        returns.append(row["eval/return"])
        metrics_csv.log(row)
        logger.log({k: v for k, v in row.items() if k != "env_steps"}, step=agent.env_steps)
        if agent.env_steps in map_steps:
            actions = evaluator.grid_translated_actions(translate)
            maps.append((f"after {agent.env_steps} steps", actions))
            image = save_policy_maps(
                out / f"policy_map_{agent.env_steps:07d}.png",
                evaluator.grid_states,
                [maps[0], maps[-1]],
                spec.state_names,
            )
            logger.log_image("eval/policy_map", image, step=agent.env_steps)
        last = row

    try:
        evaluate()
        with tqdm(total=cfg.steps, desc="adaptation", unit="step", mininterval=1.0) as bar:
            while agent.env_steps < cfg.steps:
                agent.step()
                bar.update(1)
                if agent.env_steps % cfg.eval_every == 0 or agent.env_steps == cfg.steps:
                    evaluate()
                    bar.set_postfix(ret=f"{last['eval/return']:.0f}", agree=f"{last['eval/agreement']:.2f}")
    except Diverged as exc:
        status = "diverged"
        summary["error"] = str(exc)
    except BaseException as exc:
        status = "failed"
        summary["error"] = f"{type(exc).__name__}: {exc}"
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
            env_steps=agent.env_steps,
            episodes=agent.episodes,
            wall_s=time.perf_counter() - started,
            env_steps_per_s=agent.env_steps / adapt_s if adapt_s > 0 else None,
            output_dir=str(out),
            config=resolved,
        )
        torch.save(translator.state_dict(), out / "translator.pt")
        if len(maps) > 1:
            np.savez(
                out / "policy_maps.npz",
                states=evaluator.grid_states,
                **{title: a for title, a in maps},
            )
            save_policy_maps(out / "policy_maps.png", evaluator.grid_states, maps, spec.state_names)
        write_json_atomic(out / "summary.json", summary)
        logger.log_artifact(out / "translator.pt", "translator", "model")
        logger.finish(summary, failed=status != "finished")
    return summary
