"""Source policies the framework trains (``policy=dqn``, ``policy=sac``): trained on the original
encoding, checked against a return a competent policy reaches, and only then cached.

A policy below ``policy.min_return`` (the env's ``competent_return``: gymnasium's
``spec.reward_threshold`` where it fits, conf/env/*.yaml) is retrained with a seed no other
``policy.seed`` trains first (``seed + k × RETRY_STRIDE``), up to ``policy.attempts`` seeds in all; if
none reaches it the run stops with one line saying so, and nothing is cached. A nearly constant
policy agrees with any translator, so adapting a broken one proves nothing.
"""

from __future__ import annotations

import hashlib
import json
import logging
from functools import partial
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from omegaconf import DictConfig, OmegaConf

from gsrl.cache import cached_artifact, entry_dir
from gsrl.errors import ConfigError
from gsrl.evaluation import run_episodes
from gsrl.policies import SB3Policy, policy_actions, quiet_logger, sb3_algorithm
from gsrl.specs import env_spec

log = logging.getLogger(__name__)
CHECK_EPISODES, CHECK_SEED = 10, 20_000  # the check's own episodes, apart from the evaluation's (10_000+)
CHECK_FILE = "competence.json"  # beside model.zip: the seed that trained it and the return it reached
# Retry k of policy.seed s trains seed s + k × RETRY_STRIDE. Until 2026-12-24 it was s + k, so a
# sweep's neighbours silently shared one policy (MountainCar policy.seed 5 and 6 both adapted seed 6's).
RETRY_STRIDE = 1_000_000


def attempt_seeds(seed: int, attempts: int) -> range:
    """The seeds one ``policy.seed`` tries, in order: its own, then ones no other policy.seed starts from."""
    return range(seed, seed + attempts * RETRY_STRIDE, RETRY_STRIDE)


def policy_key(policy: DictConfig) -> dict[str, Any]:
    """The config that determines the source policy (plus the files' hashes for ``policy=sb3``): the
    key of every pre-change artifact trained on its transitions."""
    key = OmegaConf.to_container(policy, resolve=True)
    if "attempts" in key:  # a policy gsrl trains: the seeds its retries use decide its weights
        key["retry_stride"] = RETRY_STRIDE
    for unrelated in ("cache_dir", "min_return", "attempts"):  # they decide no weight of π
        key.pop(unrelated, None)
    for name, hash_key in (("path", "sha256"), ("vecnormalize", "vecnormalize_sha256")):
        path = key.get(name)
        if path and Path(path).expanduser().is_file():
            key[hash_key] = hashlib.sha256(Path(path).expanduser().read_bytes()).hexdigest()
    return key


def labelled_progress_bar(label: str) -> Any:
    """SB3's progress bar with a label saying what trains (its own bar has none)."""
    from stable_baselines3.common.callbacks import ProgressBarCallback

    class Labelled(ProgressBarCallback):
        def _on_training_start(self) -> None:
            super()._on_training_start()
            self.pbar.set_description(label)

    return Labelled()


def train_sb3(env_id: str, algo: str, seed: int, timesteps: int, hyperparams: dict[str, Any], path: Path):
    """Train an SB3 model on the *original* encoding (rl-baselines3-zoo hyperparameters)."""
    env = gym.make(env_id)
    env.reset(seed=seed)
    params = dict(hyperparams)
    params["policy_kwargs"] = dict(params.get("policy_kwargs") or {})
    model = sb3_algorithm(algo)("MlpPolicy", env, seed=seed, device="cpu", verbose=0, **params)
    model.set_logger(quiet_logger())
    label = f"source policy: {algo} on {env_id}, seed {seed}"
    model.learn(total_timesteps=timesteps, callback=labelled_progress_bar(label))
    model.save(path)
    env.close()


def source_return(policy: SB3Policy, env_id: str) -> float:
    """Mean greedy return on the original env over the check's own fixed-seed episodes."""
    seeds = [CHECK_SEED + i for i in range(CHECK_EPISODES)]
    act = partial(policy_actions, policy)
    return float(run_episodes(env_id, None, act, seeds, env_spec(env_id)).returns.mean())


def competence_error(algo: str, env_id: str, scores: dict[int, float], min_return: float) -> ConfigError:
    """The one line of a source policy that never reached ``min_return``."""
    tried = ", ".join(f"seed {s}: {r:.1f}" for s, r in scores.items())
    return ConfigError(
        f"policy.min_return={min_return} is not reached by {algo} on {env_id} ({tried}; mean return over "
        f"{CHECK_EPISODES} episodes): allowed: more policy.timesteps, another policy.seed, or a lower "
        "policy.min_return (null: no check)"
    )


def train_competent(
    env_id: str,
    algo: str,
    seed: int,
    timesteps: int,
    hyperparams: dict,
    min_return: float | None,
    attempts: int,
):
    """A cache builder: train with each of :func:`attempt_seeds` until one reaches ``min_return``."""

    def build(path: Path) -> None:
        scores: dict[int, float] = {}
        for s in attempt_seeds(seed, attempts):
            train_sb3(env_id, algo, s, timesteps, hyperparams, path)
            scores[s] = source_return(SB3Policy(path, algo, env_id=env_id), env_id)
            if min_return is None or scores[s] >= min_return:
                record = {"seed": s, "return": scores[s], "min_return": min_return, "tried": scores}
                path.with_name(CHECK_FILE).write_text(json.dumps(record, indent=2))
                return
            log.warning(
                "source policy: %s on %s, seed %d: return %.1f < %s, retraining",
                algo,
                env_id,
                s,
                scores[s],
                min_return,
            )
        raise competence_error(algo, env_id, scores, min_return)

    return build


def check_record(entry: Path) -> dict[str, Any]:
    """The competence check recorded in a cache entry's dir ({} for one cached before checks existed)."""
    record = entry / CHECK_FILE
    return json.loads(record.read_text()) if record.is_file() else {}


def check_cached(policy: SB3Policy, path: Path, algo: str, env_id: str, min_return: float | None) -> None:
    """A cached policy passes a check at least as strict as this run's, or is checked now (a cache
    entry made before checks existed, or under a lower ``min_return``)."""
    if min_return is None:
        return
    record = check_record(path.parent)
    reached = record.get("return")
    if reached is None:
        reached = source_return(policy, env_id)
    if not np.isfinite(reached) or reached < min_return:
        raise competence_error(algo, env_id, {record.get("seed", -1): reached}, min_return)


def own_seed_entry(cache_dir: str, key: dict[str, Any], seed: int) -> dict[str, Any] | None:
    """The key, in a form it took before 2026-12-24 (without ``retry_stride``; until 2026-12-20 with
    its hyperparams as their str), of a cached policy that its own seed trained: still valid, so it is
    adopted; one a retry trained came from the old rule's seed + k, and is not."""
    hyperparams = key["hyperparams"]
    forms = [key, {**key, "hyperparams": str(hyperparams)}] if isinstance(hyperparams, DictConfig) else [key]
    for form in forms:
        entry = entry_dir(cache_dir, "policy", form)
        if (entry / "model.zip").exists():
            return form if check_record(entry).get("seed", seed) == seed else None
    return None


def trained_sb3(
    env_id: str,
    seed: int,
    timesteps: int,
    hyperparams: dict[str, Any],
    cache_dir: str,
    algo: str = "DQN",
    min_return: float | None = None,
    attempts: int = 5,
) -> SB3Policy:
    """The cached source policy for this exact configuration, trained (and checked) on first use."""
    key = {"env_id": env_id, "seed": seed, "timesteps": timesteps, "hyperparams": hyperparams}
    if algo != "DQN":  # DQN's keys predate the other algorithms: their cached policies stay valid
        key["algo"] = algo
    if attempts < 1:
        raise ConfigError(f"policy.attempts={attempts} is invalid: must be an integer >= 1")
    build = train_competent(env_id, algo, seed, timesteps, hyperparams, min_return, attempts)
    current = {**key, "retry_stride": RETRY_STRIDE}
    earlier = own_seed_entry(cache_dir, key, seed)
    path = cached_artifact(cache_dir, "policy", current, "model.zip", build, earlier)
    policy = SB3Policy(path, algo, env_id=env_id)
    check_cached(policy, path, algo, env_id, min_return)
    return policy


trained_dqn = partial(trained_sb3, algo="DQN")  # policy=dqn
