"""Config schemas (Hydra ConfigStore) and the value checks that turn bad input into one clear line."""

from __future__ import annotations

import math
import os
import sys
from dataclasses import dataclass, field
from typing import Any

from hydra.core.config_store import ConfigStore
from hydra.experimental.callback import Callback
from omegaconf import DictConfig

from gsrl.errors import ConfigError
from gsrl.files import writable_dir


@dataclass
class EvalConfig:
    """How a translator is judged: fixed-seed episodes, a state grid, the recovery criterion."""

    episodes: int = 10
    seed: int = 10_000
    grid: int = 41
    return_tolerance: float = 0.05
    agreement_threshold: float = 0.95
    policy_maps: int = 4
    map_steps: list[int] | None = None  # explicit policy-map steps (figure 7's), evaluated as well
    action_tolerance: float = 0.2


@dataclass
class GSRLConfig:
    """Top-level keys; the config groups (env, perturbation, policy, …, logger, method) are free-form."""

    seed: int = 0
    lookahead: int = 10
    beta: float = 1.0
    steps: int = 10_000
    eval_every: int = 500
    threads: int = 1
    cache_dir: str = "~/.cache/gsrl"
    checkpoint_every: int = 2_000
    resume: bool = False
    eval: EvalConfig = field(default_factory=EvalConfig)
    env: Any = None
    perturbation: Any = None
    policy: Any = None
    forward_model: Any = None
    adaptation: Any = None
    logger: Any = None
    method: Any = None
    # Hydra creates the run/sweep dir before any job starts: check it first, in one line; after a
    # sweep, name its failed jobs and exit non-zero.
    hydra: Any = field(
        default_factory=lambda: {
            "callbacks": {
                "gsrl_output_dir": {"_target_": "gsrl.config.OutputDirCheck"},
                "gsrl_failed_jobs": {"_target_": "gsrl.report.FailedJobsCheck"},
            }
        }
    )


class OutputDirCheck(Callback):
    """Hydra callback: an unwritable ``hydra.run.dir`` / ``hydra.sweep.dir`` is one line, exit 2."""

    def on_run_start(self, config: DictConfig, **kwargs: Any) -> None:
        self._check(config.hydra.run.dir, "hydra.run.dir")

    def on_multirun_start(self, config: DictConfig, **kwargs: Any) -> None:
        self._check(config.hydra.sweep.dir, "hydra.sweep.dir")

    @staticmethod
    def _check(path: str, key: str) -> None:
        try:
            writable_dir(path, key)
        except ConfigError as exc:
            if os.environ.get("HYDRA_FULL_ERROR") == "1":
                raise
            print(f"gsrl: error: {exc}", file=sys.stderr)
            sys.exit(2)


def register_configs() -> None:
    """Make the schema available as ``gsrl_schema`` in config.yaml's defaults list."""
    ConfigStore.instance().store(name="gsrl_schema", node=GSRLConfig)


def _require(ok: bool, key: str, value: Any, allowed: str) -> None:
    if not ok:
        raise ConfigError(f"{key}={value!r} is invalid: {allowed}")


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def validate(cfg: DictConfig) -> None:
    """Reject values the schema's types cannot catch, before any work starts."""
    # The schema's types already reject non-integers from the command line; these checks also hold
    # for untyped configs built through the Python API.
    _require(
        _is_int(cfg.lookahead) and cfg.lookahead >= 1, "lookahead", cfg.lookahead, "must be an integer >= 1"
    )
    beta_ok = _is_number(cfg.beta) and math.isfinite(cfg.beta) and cfg.beta >= 0
    _require(beta_ok, "beta", cfg.beta, "must be a finite number >= 0")
    _require(_is_int(cfg.steps) and cfg.steps > 0, "steps", cfg.steps, "must be an integer > 0")
    _require(
        _is_int(cfg.eval_every) and cfg.eval_every > 0, "eval_every", cfg.eval_every, "must be an integer > 0"
    )
    _require(_is_int(cfg.threads) and cfg.threads >= 1, "threads", cfg.threads, "must be an integer >= 1")
    every = cfg.checkpoint_every
    _require(_is_int(every) and every >= 0, "checkpoint_every", every, "must be an integer >= 0 (0: off)")
    _require(isinstance(cfg.resume, bool), "resume", cfg.resume, "must be true or false")
    _require(cfg.eval.episodes >= 1, "eval.episodes", cfg.eval.episodes, "must be >= 1")
    _require(cfg.eval.grid >= 2, "eval.grid", cfg.eval.grid, "must be >= 2")
    map_steps = cfg.eval.get("map_steps")
    _require(
        map_steps is None or all(_is_int(s) and 0 <= s <= cfg.steps for s in map_steps),
        "eval.map_steps",
        None if map_steps is None else list(map_steps),
        f"must be null or env steps in [0, steps={cfg.steps}]",
    )
    tolerance_ok = _is_number(cfg.eval.action_tolerance) and cfg.eval.action_tolerance > 0
    _require(tolerance_ok, "eval.action_tolerance", cfg.eval.action_tolerance, "must be a number > 0")
    ad = cfg.adaptation
    _require(ad.population >= 1, "adaptation.population", ad.population, "must be >= 1")
    _require(ad.lr > 0, "adaptation.lr", ad.lr, "must be > 0")
    _require(ad.batch_size >= 1, "adaptation.batch_size", ad.batch_size, "must be >= 1")
    _require(ad.buffer_size >= 1, "adaptation.buffer_size", ad.buffer_size, "must be >= 1")
    _require(0 <= ad.epsilon <= 1, "adaptation.epsilon", ad.epsilon, "must be in [0, 1]")
    _require(ad.horizon_power >= 0, "adaptation.horizon_power", ad.horizon_power, "must be >= 0")
    for key in ("explore_hold", "pairs_per_window"):
        value = ad[key]
        _require(_is_int(value) and value >= 1, f"adaptation.{key}", value, "must be an integer >= 1")
    scale_free = ad.scale_free_loss
    _require(
        isinstance(scale_free, bool) or scale_free == "auto",
        "adaptation.scale_free_loss",
        scale_free,
        "allowed: true, false, auto",
    )
    average = ad.acting_average
    _require(
        average == "auto" or (_is_number(average) and 0 <= average <= 1),
        "adaptation.acting_average",
        average,
        "must be auto or a number in [0, 1] (0: act through μ)",
    )
    targets = ("recompute", "stored")
    _require(ad.targets in targets, "adaptation.targets", ad.targets, f"allowed: {targets}")
    _require(
        ad.refresh_per_update >= 0, "adaptation.refresh_per_update", ad.refresh_per_update, "must be >= 0"
    )
    modes = ("polyak", "hard", "off")
    _require(
        ad.target_network in modes,
        "adaptation.target_network",
        ad.target_network,
        f"allowed: {modes}",
    )
    gradients = ("semi", "full")
    _require(ad.gradient in gradients, "adaptation.gradient", ad.gradient, f"allowed: {gradients}")
    if ad.gradient == "full":  # the rollout must start from the online μ, recomputed every update
        _require(
            ad.target_network == "off" and ad.targets == "recompute",
            "adaptation.gradient",
            ad.gradient,
            "needs adaptation.target_network=off and adaptation.targets=recompute",
        )
    _require(0 < ad.tau <= 1, "adaptation.tau", ad.tau, "must be in (0, 1]")
    _require(
        ad.target_update_every >= 1,
        "adaptation.target_update_every",
        ad.target_update_every,
        "must be >= 1",
    )
