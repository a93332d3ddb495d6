"""Environments in the paper's two roles: a training env with full-state initialisation, an eval env.

The hidden state s and the old encoding g(s) are exposed only through :class:`EnvSpec`, which the
evaluation uses for diagnostics (ground-truth error, policy agreement, policy maps). The adaptation
loop never calls it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from gsrl.config import ConfigError
from gsrl.perturbations import ObsFn, PerturbationWrapper


@dataclass(frozen=True)
class EnvSpec:
    """What evaluation needs to know about an environment's hidden state."""

    env_id: str
    state_low: np.ndarray
    state_high: np.ndarray
    get_state: Callable[[gym.Env], np.ndarray]
    set_state: Callable[[gym.Env, np.ndarray], None]
    observe: Callable[[np.ndarray], np.ndarray]  # g: states (..., n) -> old observations (..., d)
    state_names: tuple[str, ...]

    def grid(self, points: int) -> np.ndarray:
        """A points × points grid over the first two state dimensions (figure 7's axes)."""
        axes = [np.linspace(lo, hi, points) for lo, hi in zip(self.state_low, self.state_high)]
        mesh = np.meshgrid(*axes[:2], indexing="xy")
        return np.stack([m.ravel() for m in mesh], axis=-1)


def _mountain_car_set_state(env: gym.Env, state: np.ndarray) -> None:
    env.unwrapped.state = np.asarray(state, dtype=np.float64).copy()


SPECS: dict[str, EnvSpec] = {
    "MountainCar-v0": EnvSpec(
        env_id="MountainCar-v0",
        state_low=np.array([-1.2, -0.07]),
        state_high=np.array([0.6, 0.07]),
        get_state=lambda env: np.asarray(env.unwrapped.state, dtype=np.float64),
        set_state=_mountain_car_set_state,
        observe=lambda states: np.asarray(states, dtype=np.float32),
        state_names=("position", "velocity"),
    ),
}


def env_spec(env_id: str) -> EnvSpec:
    """Look up the hidden-state interface of a supported environment."""
    if env_id not in SPECS:
        raise ConfigError(f"env.id={env_id!r} is not supported; allowed: {sorted(SPECS)}")
    return SPECS[env_id]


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


def old_observation(env: gym.Env) -> np.ndarray:
    """g(s) of the env's hidden state: ground truth, for evaluation diagnostics only."""
    spec = env_spec(env.spec.id if env.spec else env.unwrapped.spec.id)
    return spec.observe(spec.get_state(env))
