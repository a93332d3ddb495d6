"""Environments in the paper's two roles: a training env with full-state initialisation, an eval env."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from gsrl.perturbations import ObsFn, PerturbationWrapper
from gsrl.specs import EnvSpec, env_spec


class FullStateInit(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Reset to a state drawn uniformly from the whole state space (the paper's custom init)."""

    def __init__(self, env: gym.Env, spec: EnvSpec):
        gym.utils.RecordConstructorArgs.__init__(self, spec=spec)
        gym.Wrapper.__init__(self, env)
        self.spec_ = spec

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        _, info = self.env.reset(seed=seed, options=options)
        state = self.env.unwrapped.np_random.uniform(self.spec_.state_low, self.spec_.state_high)
        self.spec_.set_state(self.env, state)
        return self.spec_.observe(state), info


def make_env(
    env_id: str,
    perturbation: ObsFn | None = None,
    full_state_init: bool = False,
    max_episode_steps: int | None = None,
) -> gym.Env:
    """Build g⁺'s environment: gymnasium env, optional full-state reset, optional perturbation."""
    spec = env_spec(env_id)
    env = gym.make(env_id, max_episode_steps=max_episode_steps)
    if full_state_init:
        env = FullStateInit(env, spec)
    if perturbation is not None:
        env = PerturbationWrapper(env, perturbation)
    return env


def training_env(env_cfg: Any, perturbation: ObsFn) -> gym.Env:
    """The env every method trains on after the change: g⁺ with the ``env`` config's full-state
    resets and its episodes cut at ``adaptation_episode_steps`` (null: ``max_episode_steps``, what
    evaluation uses; evaluation also keeps gymnasium's own initialisation)."""
    cut = env_cfg.get("adaptation_episode_steps")
    limit = env_cfg.max_episode_steps if cut is None else cut
    return make_env(env_cfg.id, perturbation, env_cfg.full_state_init, limit)


def old_observation(env: gym.Env) -> np.ndarray:
    """g(s) of the env's hidden state: ground truth, for evaluation diagnostics only."""
    spec = env_spec(env.spec.id if env.spec else env.unwrapped.spec.id)
    return spec.observe(spec.get_state(env))
