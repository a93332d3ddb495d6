"""Config schemas (Hydra ConfigStore) and the value checks that turn bad input into one clear line."""

from __future__ import annotations

import math
import os
import sys
from dataclasses import dataclass, field
from typing import Any

from hydra.core.config_store import ConfigStore
from hydra.errors import InstantiationException
from hydra.experimental.callback import Callback
from hydra.utils import get_class, instantiate
from omegaconf import DictConfig

from gsrl.errors import ConfigError
from gsrl.files import writable_dir
from gsrl.settings import AdaptationSettings, settings_from


@dataclass
class EvalConfig:
    """How a translator is judged: fixed-seed episodes, a state grid, the recovery criterion."""

    episodes: int = 10
    seed: int = 10_000
    grid: int = 41
    return_tolerance: float = 0.05
    agreement_threshold: float = 0.95
    kappa_threshold: float = 0.9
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
    stop: str = "budget"  # budget: run all `steps` | declared: stop once the label-free declaration holds
    eval: EvalConfig = field(default_factory=EvalConfig)
    env: Any = None
    perturbation: Any = None
    policy: Any = None
    forward_model: Any = None
    adaptation: AdaptationSettings = field(default_factory=AdaptationSettings)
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


def build(node: DictConfig, **kwargs: Any) -> Any:
    """``instantiate`` that lets a component's one-line ConfigError through unwrapped."""
    try:
        return instantiate(node, **kwargs)
    except InstantiationException as exc:
        if isinstance(exc.__cause__, ConfigError):
            raise exc.__cause__ from None
        raise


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
    validate_eval(cfg.eval, cfg.steps)
    settings_from(cfg.adaptation)
    validate_method(cfg)


def validate_eval(ev: DictConfig, steps: int) -> None:
    """The evaluation's episodes, grid, policy-map steps and action tolerance."""
    _require(ev.episodes >= 1, "eval.episodes", ev.episodes, "must be >= 1")
    _require(ev.grid >= 2, "eval.grid", ev.grid, "must be >= 2")
    map_steps = ev.get("map_steps")
    _require(
        map_steps is None or all(_is_int(s) and 0 <= s <= steps for s in map_steps),
        "eval.map_steps",
        None if map_steps is None else list(map_steps),
        f"must be null or env steps in [0, steps={steps}]",
    )
    for key in ("agreement_threshold", "kappa_threshold"):
        _require(
            _is_number(ev[key]) and 0 <= ev[key] <= 1, f"eval.{key}", ev[key], "must be a number in [0, 1]"
        )
    tolerance_ok = _is_number(ev.action_tolerance) and ev.action_tolerance > 0
    _require(tolerance_ok, "eval.action_tolerance", ev.action_tolerance, "must be a number > 0")


STOPS = ("budget", "declared")


def validate_method(cfg: DictConfig) -> None:
    """The method's runner exists, can resume if asked, and has what it reads from the env's config."""
    target = cfg.method.get("_target_")
    try:
        runner = get_class(target)
    except Exception:  # hydra wraps the import error of a wrong dotted path
        raise ConfigError(f"method._target_={target!r} is not importable; expected a runner class") from None
    name = cfg.method.get("name", target)
    stop = cfg.get("stop", "budget")
    _require(stop in STOPS, "stop", stop, f"allowed: {', '.join(STOPS)}")
    if stop == "declared" and not runner.declares:
        raise ConfigError(
            f"stop=declared is invalid with method={name}: allowed: a method with a label-free declaration "
            "(gsrl)"
        )
    if cfg.resume and not runner.resumable:
        raise ConfigError(f"resume=true is not supported with method={name} (no checkpoints); drop resume")
    if "hyperparams" in cfg.method and cfg.env.get("dqn") is None:
        raise ConfigError(
            f"method={name} is invalid for env.id={cfg.env.id!r}: allowed: envs with DQN hyperparameters "
            "(env.dqn in conf/env/*.yaml: acrobot, cartpole, mountain_car)"
        )
