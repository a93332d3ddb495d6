"""Each supported environment's hidden-state interface (:class:`EnvSpec`): state box, g, names.

The hidden state s and the old encoding g(s) are exposed only here, for the evaluation's diagnostics
(ground-truth error, policy agreement, policy maps) and for the scale of drawn perturbations. The
adaptation loop never calls it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from gsrl.errors import ConfigError


def _get_state(env: gym.Env) -> np.ndarray:
    return np.asarray(env.unwrapped.state, dtype=np.float64).copy()


def _set_state(env: gym.Env, state: np.ndarray) -> None:
    env.unwrapped.state = np.asarray(state, dtype=np.float64).copy()


def _identity_observe(states: np.ndarray) -> np.ndarray:
    return np.asarray(states, dtype=np.float32)


def _acrobot_observe(states: np.ndarray) -> np.ndarray:
    """Acrobot's g: (θ1, θ2, θ̇1, θ̇2) -> (cos θ1, sin θ1, cos θ2, sin θ2, θ̇1, θ̇2)."""
    s = np.asarray(states, dtype=np.float64)
    t1, t2 = s[..., 0], s[..., 1]
    return np.stack([np.cos(t1), np.sin(t1), np.cos(t2), np.sin(t2), s[..., 2], s[..., 3]], -1).astype(
        np.float32
    )


def _pendulum_observe(states: np.ndarray) -> np.ndarray:
    """Pendulum's g: (θ, θ̇) -> (cos θ, sin θ, θ̇)."""
    s = np.asarray(states, dtype=np.float64)
    return np.stack([np.cos(s[..., 0]), np.sin(s[..., 0]), s[..., 1]], -1).astype(np.float32)


@dataclass(frozen=True)
class EnvSpec:
    """What evaluation needs to know about an environment's hidden state.

    ``state_low``/``state_high`` is the box of full-state resets and of the evaluation grid;
    ``obs_low``/``obs_high`` the old observations' scale (the translator's normalised units), finite
    even where gymnasium's own Box is not (CartPole's velocities).
    """

    env_id: str
    state_low: np.ndarray
    state_high: np.ndarray
    get_state: Callable[[gym.Env], np.ndarray]
    set_state: Callable[[gym.Env, np.ndarray], None]
    observe: Callable[[np.ndarray], np.ndarray]  # g: states (..., n) -> old observations (..., d)
    state_names: tuple[str, ...]
    obs_low: np.ndarray
    obs_high: np.ndarray
    obs_names: tuple[str, ...]
    map_dims: tuple[int, int] = (0, 1)  # the state dims of the policy maps (figure 7's axes)
    action_names: tuple[str, ...] = ()  # discrete actions' meanings (legends); () for continuous
    action_low: float = 0.0  # continuous actions: the colour scale of the policy maps
    action_high: float = 0.0
    circle_pairs: tuple[tuple[int, int], ...] = ()  # old observation channels (cos, sin) of one angle
    # gymnasium's termination rule as old-observation bounds, if it is a box: an episode terminates
    # exactly when its observation leaves [low, high] (±inf: no bound); None: no such rule
    termination_box: tuple[np.ndarray, np.ndarray] | None = None

    def grid_points(self, points: int) -> int:
        """Points per state dim: about points² states in all, odd so the box centre is on the grid."""
        dims = len(self.state_low)
        per = points if dims <= 2 else max(3, round(points ** (2 / dims)))
        return per if dims <= 2 or per % 2 else per + 1

    def grid(self, points: int) -> np.ndarray:
        """A regular grid over every state dim (points × points in 2-D, coarser in more dims)."""
        per = self.grid_points(points)
        axes = [np.linspace(lo, hi, per) for lo, hi in zip(self.state_low, self.state_high)]
        mesh = np.meshgrid(*axes, indexing="xy")
        return np.stack([m.ravel() for m in mesh], axis=-1)

    def map_slice(self, states: np.ndarray) -> np.ndarray:
        """Grid states of the policy maps: the other dims at the box centre (all of them in 2-D)."""
        centre = (self.state_low + self.state_high) / 2
        others = [i for i in range(states.shape[1]) if i not in self.map_dims]
        return np.all(np.isclose(states[:, others], centre[others]), axis=1)


_CARTPOLE_TERMINAL = np.array([2.4, np.inf, np.radians(12), np.inf])  # gymnasium: x_threshold, 12°

SPECS: dict[str, EnvSpec] = {
    "MountainCar-v0": EnvSpec(
        env_id="MountainCar-v0",
        state_low=np.array([-1.2, -0.07]),
        state_high=np.array([0.6, 0.07]),
        get_state=_get_state,
        set_state=_set_state,
        observe=_identity_observe,
        state_names=("position", "velocity"),
        obs_low=np.array([-1.2, -0.07]),
        obs_high=np.array([0.6, 0.07]),
        obs_names=("position", "velocity"),
        action_names=("push left", "no push", "push right"),
    ),
    # The terminal box of x and θ (gymnasium: |x| > 2.4 or |θ| > 12° ends the episode); velocities
    # are unbounded in gymnasium, ±2 covers what a balancing policy sees.
    "CartPole-v1": EnvSpec(
        env_id="CartPole-v1",
        state_low=np.array([-2.4, -2.0, -0.2095, -2.0]),
        state_high=np.array([2.4, 2.0, 0.2095, 2.0]),
        get_state=_get_state,
        set_state=_set_state,
        observe=_identity_observe,
        state_names=("x", "x_dot", "theta", "theta_dot"),
        obs_low=np.array([-2.4, -2.0, -0.2095, -2.0]),
        obs_high=np.array([2.4, 2.0, 0.2095, 2.0]),
        obs_names=("x", "x_dot", "theta", "theta_dot"),
        map_dims=(2, 3),
        action_names=("push left", "push right"),
        termination_box=(-_CARTPOLE_TERMINAL, _CARTPOLE_TERMINAL),
    ),
    # Gymnasium's own bounds: angles wrap to [-π, π], velocities are clipped to ±4π and ±9π.
    "Acrobot-v1": EnvSpec(
        env_id="Acrobot-v1",
        state_low=np.array([-np.pi, -np.pi, -4 * np.pi, -9 * np.pi]),
        state_high=np.array([np.pi, np.pi, 4 * np.pi, 9 * np.pi]),
        get_state=_get_state,
        set_state=_set_state,
        observe=_acrobot_observe,
        state_names=("theta1", "theta2", "theta1_dot", "theta2_dot"),
        obs_low=np.array([-1, -1, -1, -1, -4 * np.pi, -9 * np.pi]),
        obs_high=np.array([1, 1, 1, 1, 4 * np.pi, 9 * np.pi]),
        obs_names=("cos_theta1", "sin_theta1", "cos_theta2", "sin_theta2", "theta1_dot", "theta2_dot"),
        action_names=("torque -1", "torque 0", "torque +1"),
        circle_pairs=((0, 1), (2, 3)),
    ),
    # Continuous torque in [-2, 2]; θ̇ is clipped to ±8 by gymnasium.
    "Pendulum-v1": EnvSpec(
        env_id="Pendulum-v1",
        state_low=np.array([-np.pi, -8.0]),
        state_high=np.array([np.pi, 8.0]),
        get_state=_get_state,
        set_state=_set_state,
        observe=_pendulum_observe,
        state_names=("theta", "theta_dot"),
        obs_low=np.array([-1.0, -1.0, -8.0]),
        obs_high=np.array([1.0, 1.0, 8.0]),
        obs_names=("cos_theta", "sin_theta", "theta_dot"),
        action_low=-2.0,
        action_high=2.0,
        circle_pairs=((0, 1),),
    ),
}


def env_spec(env_id: str) -> EnvSpec:
    """Look up the hidden-state interface of a supported environment."""
    if env_id not in SPECS:
        raise ConfigError(f"env.id={env_id!r} is not supported; allowed: {sorted(SPECS)}")
    return SPECS[env_id]
