"""Source policies π, trained on the old encoding and always queried greedily on batches of tensors."""

from __future__ import annotations

import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Protocol

import gymnasium as gym
import numpy as np
import torch

from gsrl.cache import preserved_rngs
from gsrl.errors import ConfigError


class Policy(Protocol):
    """π: old observations (N, d) float32 -> greedy actions: (N,) int64 indices, or, when
    ``n_actions == 0`` (continuous actions), (N, A) float32 vectors inside the env's action Box."""

    n_actions: int

    def act(self, obs: torch.Tensor) -> torch.Tensor: ...


class MountainCarHeuristic:
    """Push in the direction of the velocity: an analytic, certified-controller stand-in."""

    n_actions = 3

    def act(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.where(obs[..., 1] >= 0, 2, 0).long()


class CartPoleHeuristic:
    """Push toward where the pole is falling (θ + θ̇/2): balances for all 500 steps, blind to the cart."""

    n_actions = 2

    def act(self, obs: torch.Tensor) -> torch.Tensor:
        return (obs[..., 2] + 0.5 * obs[..., 3] > 0).long()


class AcrobotHeuristic:
    """Torque in the direction of the second joint's velocity: pumps energy, swings up in ~80 steps."""

    n_actions = 3

    def act(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.where(obs[..., 5] > 0, 2, 0).long()


class PendulumHeuristic:
    """Energy pumping (full torque with θ̇ while below the upright energy), then PD control at the top."""

    n_actions = 0  # continuous torque in [-2, 2]

    def act(self, obs: torch.Tensor) -> torch.Tensor:
        cos, sin, speed = obs[..., 0], obs[..., 1], obs[..., 2]
        theta = torch.atan2(sin, cos)
        energy = 0.5 * speed**2 / 15 + cos  # 1 at rest upright; θ̈ = 15 sin θ + 3u, so dE/dt ∝ θ̇·u
        pump = torch.where(energy < 1, 2.0, -2.0) * torch.where(speed >= 0, 1.0, -1.0)
        pd = (-10 * theta - 2 * speed).clamp(-2, 2)
        return torch.where(cos > 0.85, pd, pump)[..., None].float()


HEURISTICS = {
    "MountainCar-v0": MountainCarHeuristic,
    "CartPole-v1": CartPoleHeuristic,
    "Acrobot-v1": AcrobotHeuristic,
    "Pendulum-v1": PendulumHeuristic,
}


def heuristic(env_id: str) -> Policy:
    """The analytic controller of env_id (``policy=heuristic``): no training, for tests and quick runs."""
    if env_id not in HEURISTICS:
        raise ConfigError(
            f"policy=heuristic has no controller for env.id={env_id!r}; allowed: {sorted(HEURISTICS)}"
        )
    return HEURISTICS[env_id]()


def sb3_algorithm(algo: str) -> type:
    """Map ``policy.algo`` to an SB3 (or sb3-contrib) algorithm class."""
    import stable_baselines3 as sb3

    algos = {name: getattr(sb3, name) for name in ("A2C", "DQN", "PPO", "SAC", "TD3", "DDPG")}
    try:
        import sb3_contrib

        algos.update({name: getattr(sb3_contrib, name) for name in ("QRDQN", "TRPO", "ARS")})
    except ImportError:
        pass
    if algo not in algos:
        raise ConfigError(f"policy.algo={algo!r} is not known; allowed: {sorted(algos)}")
    return algos[algo]


class SB3Policy:
    """Any saved SB3 model, queried through its torch policy (no per-sample numpy round trips)."""

    def __init__(
        self, path: str | Path, algo: str, env_id: str | None = None, vecnormalize: str | Path | None = None
    ):
        path = Path(path).expanduser()
        if not path.is_file():
            raise ConfigError(f"policy.path={str(path)!r} does not exist; expected an SB3 .zip file")
        if not zipfile.is_zipfile(path):
            raise ConfigError(f"policy.path={str(path)!r} is not an SB3 zip file")
        cls = sb3_algorithm(algo)
        try:
            with preserved_rngs():  # load re-seeds python/numpy/torch with the policy's training seed
                self.model = cls.load(path, device="cpu")
        except Exception as exc:  # SB3 raises many types for a zip of another algorithm
            raise ConfigError(
                f"policy.path={str(path)!r} cannot be loaded as policy.algo={algo!r} "
                f"({type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''})"
            ) from None
        self.model.policy.set_training_mode(False)
        space = self.model.action_space
        self.n_actions = int(space.n) if isinstance(space, gym.spaces.Discrete) else 0
        if env_id is not None:
            self._check_spaces(env_id, str(path))
        shape = self.model.observation_space.shape
        self.normalize = ObservationNormalizer.load(vecnormalize, shape) if vecnormalize else None

    def _check_spaces(self, env_id: str, path: str) -> None:
        env = gym.make(env_id)
        obs_ok = self.model.observation_space.shape == env.observation_space.shape
        act_ok = self.model.action_space == env.action_space
        env.close()
        if not (obs_ok and act_ok):
            raise ConfigError(
                f"policy.path={path!r} was trained for observations {self.model.observation_space} "
                f"and actions {self.model.action_space}, but env.id={env_id!r} has "
                f"{env.observation_space} and {env.action_space}"
            )

    @torch.no_grad()
    def act(self, obs: torch.Tensor) -> torch.Tensor:
        if self.normalize is not None:
            obs = self.normalize(obs)
        actions = self.model.policy._predict(obs, deterministic=True)
        if self.n_actions:
            return actions.reshape(-1).long()
        space = self.model.action_space  # SAC/TD3 act in [-1, 1]: SB3's predict() rescales the same way
        low, high = torch.as_tensor(space.low), torch.as_tensor(space.high)
        if self.model.policy.squash_output:
            return low + (actions.reshape(len(obs), -1) + 1) * (high - low) / 2
        return torch.maximum(torch.minimum(actions.reshape(len(obs), -1), high), low)


class ObservationNormalizer:
    """SB3's ``VecNormalize`` observation statistics, frozen: a π trained behind one (rl-baselines3-zoo's
    ``normalize: true``) must read observations normalised exactly as in its training."""

    def __init__(self, mean: np.ndarray, var: np.ndarray, epsilon: float, clip: float):
        self.mean = torch.as_tensor(mean, dtype=torch.float32)
        self.std = torch.sqrt(torch.as_tensor(var, dtype=torch.float32) + epsilon)
        self.clip = float(clip)

    @classmethod
    def load(cls, path: str | Path, shape: tuple[int, ...]) -> ObservationNormalizer:
        """The statistics ``VecNormalize.save`` wrote (a pickle without its venv), checked against π."""
        import pickle

        from stable_baselines3.common.vec_env import VecNormalize

        path = Path(path).expanduser()
        if not path.is_file():
            raise ConfigError(
                f"policy.vecnormalize={str(path)!r} does not exist; expected a VecNormalize .pkl"
            )
        try:
            with path.open("rb") as file:
                stats = pickle.load(file)
        except Exception as exc:  # a pickle of anything, or no pickle at all
            raise ConfigError(
                f"policy.vecnormalize={str(path)!r} cannot be unpickled ({type(exc).__name__})"
            ) from None
        fields = vars(stats) if isinstance(stats, VecNormalize) else {}  # without its venv, getattr recurses
        if not fields.get("norm_obs", True):  # reward-only normalisation leaves π's inputs as they are
            return cls(np.zeros(shape), np.ones(shape), 0.0, np.inf)
        rms = fields.get("obs_rms")
        if not hasattr(rms, "mean"):
            raise ConfigError(f"policy.vecnormalize={str(path)!r} is not a VecNormalize of a Box observation")
        if rms.mean.shape != shape:
            raise ConfigError(
                f"policy.vecnormalize={str(path)!r} normalises observations of shape "
                f"{rms.mean.shape}, but policy.path's model reads {shape}"
            )
        return cls(rms.mean, rms.var, fields["epsilon"], fields["clip_obs"])

    def __call__(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.clamp((obs - self.mean) / self.std, -self.clip, self.clip)


def quiet_logger():
    """SB3's logger without outputs: its default makes an empty /tmp/SB3-<time> dir per ``learn()``."""
    from stable_baselines3.common.logger import Logger

    return Logger(folder=None, output_formats=[])


def random_action(space: gym.spaces.Space, rng: np.random.Generator) -> int | np.ndarray:
    """An exploration action from ``rng``: an index, or uniform over the action Box."""
    if isinstance(space, gym.spaces.Discrete):
        return int(rng.integers(space.n))
    return rng.uniform(space.low, space.high).astype(np.float32)


def close_actions(a: np.ndarray, b: np.ndarray, tolerance: float) -> np.ndarray:
    """Where continuous actions (..., A) count as the same for π's user: every entry within
    ``tolerance`` (eval.action_tolerance; broadcast), as evaluation and the label-free alarm count them."""
    return (np.abs(a - b) < tolerance).all(-1)


def same_actions(a: np.ndarray, b: np.ndarray, discrete: bool, tolerance: float) -> np.ndarray:
    """Where actions (..., A) count as the same: equal indices, or continuous actions within
    ``tolerance`` in every entry (:func:`close_actions`)."""
    return (a == b).all(-1) if discrete else close_actions(a, b, tolerance)


def action_changed(actions: np.ndarray, discrete: bool, tolerance: float) -> np.ndarray:
    """Per window (W, λ[, A]) and step j, whether one of its actions 0 … j differs from its first
    (W, λ): the samples whose future saw a change of action (continuous: beyond ``tolerance``)."""
    a = actions.reshape(*actions.shape[:2], -1)
    return np.logical_or.accumulate(~same_actions(a, a[:, :1], discrete, tolerance), axis=1)


def epsilon_greedy(
    space: gym.spaces.Space,
    rng: np.random.Generator,
    epsilon: float,
    policy: Policy,
    translated: Callable[[], torch.Tensor],
) -> tuple[int | np.ndarray, bool]:
    """The adaptation loops' a_t: with probability ε a random action from ``rng``, else π of the
    translation (computed only then), as env.step takes it; and whether it explored."""
    if rng.random() < epsilon:
        return random_action(space, rng), True
    return env_action(policy.act(translated())[0]), False


def env_action(action: torch.Tensor | np.ndarray) -> int | np.ndarray:
    """One policy output as ``env.step`` takes it: an int index, or a float32 vector."""
    action = np.asarray(action)
    return int(action) if action.ndim == 0 else action.astype(np.float32)


def action_layout(space: gym.spaces.Space) -> tuple[tuple[int, ...], type]:
    """Shape and dtype of one action in buffers: () int64 indices, or (A,) float32 vectors."""
    return ((), np.int64) if isinstance(space, gym.spaces.Discrete) else (space.shape, np.float32)


def policy_actions(policy: Policy, obs: np.ndarray) -> np.ndarray:
    """Greedy actions of π for a numpy batch of old observations."""
    return policy.act(torch.as_tensor(np.asarray(obs, dtype=np.float32))).numpy()
