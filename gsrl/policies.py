"""Source policies π, trained on the old encoding and always queried greedily on batches of tensors."""

from __future__ import annotations

import zipfile
from pathlib import Path
from typing import Any, Protocol

import gymnasium as gym
import numpy as np
import torch

from gsrl.cache import cached_artifact
from gsrl.config import ConfigError


class Policy(Protocol):
    """π: old observations (N, d) float32 -> greedy discrete actions (N,) int64."""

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


HEURISTICS = {
    "MountainCar-v0": MountainCarHeuristic,
    "CartPole-v1": CartPoleHeuristic,
    "Acrobot-v1": AcrobotHeuristic,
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

    def __init__(self, path: str | Path, algo: str, env_id: str | None = None):
        path = Path(path).expanduser()
        if not path.is_file():
            raise ConfigError(f"policy.path={str(path)!r} does not exist; expected an SB3 .zip file")
        if not zipfile.is_zipfile(path):
            raise ConfigError(f"policy.path={str(path)!r} is not an SB3 zip file")
        cls = sb3_algorithm(algo)
        try:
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
        return self.model.policy._predict(obs, deterministic=True).reshape(-1).long()


def train_dqn(env_id: str, seed: int, timesteps: int, hyperparams: dict[str, Any], path: Path):
    """Train an SB3 DQN on the *original* encoding (rl-baselines3-zoo hyperparameters)."""
    from stable_baselines3 import DQN

    env = gym.make(env_id)
    env.reset(seed=seed)
    params = dict(hyperparams)
    params["policy_kwargs"] = dict(params.get("policy_kwargs") or {})
    model = DQN("MlpPolicy", env, seed=seed, device="cpu", verbose=0, **params)
    model.learn(total_timesteps=timesteps, progress_bar=True)
    model.save(path)
    env.close()


def trained_dqn(
    env_id: str, seed: int, timesteps: int, hyperparams: dict[str, Any], cache_dir: str
) -> SB3Policy:
    """The cached DQN source policy for this exact configuration, trained on first use."""
    key = {"env_id": env_id, "seed": seed, "timesteps": timesteps, "hyperparams": hyperparams}
    path = cached_artifact(
        cache_dir,
        "policy",
        key,
        "model.zip",
        lambda out: train_dqn(env_id, seed, timesteps, hyperparams, out),
    )
    return SB3Policy(path, "DQN", env_id=env_id)


def policy_actions(policy: Policy, obs: np.ndarray) -> np.ndarray:
    """Greedy actions of π for a numpy batch of old observations."""
    return policy.act(torch.as_tensor(np.asarray(obs, dtype=np.float32))).numpy()
