"""Perturbations g⁺ = p ∘ g: how the sensors' encoding changes, as gymnasium observation wrappers.

A perturbation is any callable ``np.ndarray -> np.ndarray`` that maps an *old* observation (or a batch
of them, shape ``(..., d)``) to its *new* encoding. The :class:`PerturbationWrapper` applies it to
every observation of an environment and infers the new ``observation_space``.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Sequence

import gymnasium as gym
import numpy as np

from gsrl.config import ConfigError

ObsFn = Callable[[np.ndarray], np.ndarray]


class Identity:
    """The unperturbed encoding, for controls and sanity checks."""

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return np.asarray(obs, dtype=np.float32)

    def bounds(self, low: np.ndarray, high: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Bounds of the new encoding are those of the old one."""
        return low, high


class Linear:
    """o⁺ = M o + c; the paper's swap [2·velocity, position/2] is M = [[0, 2], [0.5, 0]]."""

    def __init__(self, matrix: Sequence[Sequence[float]], offset: Sequence[float] | None = None):
        self.matrix = np.asarray(matrix, dtype=np.float64)
        if self.matrix.ndim != 2:
            raise ConfigError(
                f"perturbation.matrix must be a 2-D list of lists, got shape {self.matrix.shape}"
            )
        rows = self.matrix.shape[0]
        self.offset = np.zeros(rows) if offset is None else np.asarray(offset, dtype=np.float64)
        if self.offset.shape != (rows,):
            raise ConfigError(
                f"perturbation.offset must have {rows} entries (one per matrix row), got {list(self.offset)}"
            )

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float64)
        self._check_width(obs.shape[-1])
        return (obs @ self.matrix.T + self.offset).astype(np.float32)

    def _check_width(self, width: int) -> None:
        if width != self.matrix.shape[1]:
            raise ConfigError(
                f"perturbation.matrix has {self.matrix.shape[1]} columns but the observation has "
                f"{width} entries"
            )

    def bounds(self, low: np.ndarray, high: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Interval arithmetic: exact bounds of M·box + c."""
        self._check_width(low.shape[-1])
        pos, neg = np.clip(self.matrix, 0, None), np.clip(self.matrix, None, 0)
        new_low = pos @ low + neg @ high + self.offset
        new_high = pos @ high + neg @ low + self.offset
        return new_low, new_high


def import_callable(path: str, key: str) -> ObsFn:
    """Resolve 'package.module.function' (found on PYTHONPATH) for ``perturbation=custom``."""
    module_name, _, attr = str(path).rpartition(".")
    if not module_name:
        raise ConfigError(f"{key}={path!r} is not importable: expected 'some.module.function'")
    try:
        fn = getattr(importlib.import_module(module_name), attr)
    except (ImportError, AttributeError) as exc:
        raise ConfigError(
            f"{key}={path!r} is not importable ({type(exc).__name__}: {exc}); "
            "expected 'some.module.function' on PYTHONPATH"
        ) from None
    if not callable(fn):
        raise ConfigError(f"{key}={path!r} is not callable; expected a function ndarray -> ndarray")
    return fn


class Custom:
    """Any user function ``np.ndarray -> np.ndarray``, named by ``perturbation.fn``."""

    def __init__(self, fn: str):
        self.path = fn
        self.fn = import_callable(fn, "perturbation.fn")

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """Apply row by row so user functions only ever see one observation."""
        obs = np.asarray(obs, dtype=np.float32)
        if obs.ndim == 1:
            return self._one(obs)
        flat = obs.reshape(-1, obs.shape[-1])
        out = np.stack([self._one(row) for row in flat])
        return out.reshape(*obs.shape[:-1], out.shape[-1])

    def _one(self, obs: np.ndarray) -> np.ndarray:
        try:
            out = self.fn(obs.copy())
        except Exception as exc:  # the user's function is foreign code: report it in one line
            raise ConfigError(f"perturbation.fn={self.path!r} raised {type(exc).__name__}: {exc}") from None
        if not isinstance(out, np.ndarray | list | tuple | float | int | np.floating):
            raise ConfigError(
                f"perturbation.fn={self.path!r} returned {type(out).__name__}; expected np.ndarray"
            )
        out = np.atleast_1d(np.asarray(out, dtype=np.float32))
        if out.ndim != 1:
            raise ConfigError(
                f"perturbation.fn={self.path!r} returned shape {out.shape}; expected a 1-D array"
            )
        if not np.all(np.isfinite(out)):
            raise ConfigError(f"perturbation.fn={self.path!r} returned a non-finite value {out.tolist()}")
        return out

    def bounds(self, low: np.ndarray, high: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """A foreign function's range is unknown: say so with infinite bounds."""
        dim = self._one(((low + high) / 2).astype(np.float32)).shape[0]
        return np.full(dim, -np.inf), np.full(dim, np.inf)


class PerturbationWrapper(gym.ObservationWrapper, gym.utils.RecordConstructorArgs):
    """Emit o⁺ = p(o) instead of o, with a float32 Box space of the new shape."""

    def __init__(self, env: gym.Env, perturbation: ObsFn):
        gym.utils.RecordConstructorArgs.__init__(self, perturbation=perturbation)
        gym.ObservationWrapper.__init__(self, env)
        self.perturbation = perturbation
        space = env.observation_space
        if not isinstance(space, gym.spaces.Box):
            raise ConfigError(f"perturbation needs a Box observation space, got {type(space).__name__}")
        bounds = getattr(perturbation, "bounds", None)
        if bounds is None:
            probe = np.asarray(perturbation(space.sample()), dtype=np.float32)
            low, high = np.full(probe.shape, -np.inf), np.full(probe.shape, np.inf)
        else:
            low, high = bounds(space.low.astype(np.float64), space.high.astype(np.float64))
        self.observation_space = gym.spaces.Box(
            low=np.asarray(low, dtype=np.float32), high=np.asarray(high, dtype=np.float32)
        )
        self._shape = self.observation_space.shape

    def observation(self, observation: np.ndarray) -> np.ndarray:
        out = np.asarray(self.perturbation(observation), dtype=np.float32)
        if out.shape != self._shape:
            path = getattr(self.perturbation, "path", None)
            name = "perturbation" if path is None else f"perturbation.fn={path!r}"
            raise ConfigError(
                f"{name} returned shape {out.shape}, but its first call returned "
                f"{self._shape}; the shape must not change between calls"
            )
        return out
