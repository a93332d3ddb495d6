"""Perturbations g⁺ = p ∘ g: how the sensors' encoding changes, as gymnasium observation wrappers.

A perturbation is any callable ``np.ndarray -> np.ndarray`` that maps an *old* observation (or a batch
of them, shape ``(..., d)``) to its *new* encoding. The :class:`PerturbationWrapper` applies it to
every observation of an environment and infers the new ``observation_space``.

Families (``conf/perturbation/``): ``permute``, ``affine`` and ``redundant`` are :class:`Linear` maps
drawn from their own ``seed``; :class:`Monotone` warps each channel; :class:`Noise` adds sensor
noise (the only stochastic one: the wrapper draws it from an RNG seeded by ``reset(seed=)``);
:class:`Compose` applies a list of them in order. Drawn parts scale themselves by the old
observation box of ``env_id`` (known before the change), so one config fits every environment.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Sequence

import gymnasium as gym
import numpy as np

from gsrl.errors import ConfigError
from gsrl.specs import EnvSpec, env_spec

ObsFn = Callable[[np.ndarray], np.ndarray]
# conf/perturbation/ options that scale themselves to any env (swap_scale is MountainCar's own)
ANY_ENV_FAMILIES = ("identity", "permute", "affine", "redundant", "monotone", "noise", "chain")


def old_box(env_id: str) -> tuple[np.ndarray, np.ndarray]:
    """Centre and half-range of env_id's old observations (the scale drawn perturbations live in)."""
    spec = env_spec(env_id)
    return (spec.obs_high + spec.obs_low) / 2, (spec.obs_high - spec.obs_low) / 2


def interval_image(matrix: np.ndarray, low: np.ndarray, high: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact bounds of M·box; a zero coefficient ignores an infinite bound instead of making NaN."""
    pos, neg = np.clip(matrix, 0, None), np.clip(matrix, None, 0)
    with np.errstate(invalid="ignore"):
        terms_low = np.where(pos != 0, pos * low, 0) + np.where(neg != 0, neg * high, 0)
        terms_high = np.where(pos != 0, pos * high, 0) + np.where(neg != 0, neg * low, 0)
    return terms_low.sum(1), terms_high.sum(1)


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
                f"{width} entries; allowed: a matrix with {width} columns, or a family drawn for any "
                f"env: {', '.join(ANY_ENV_FAMILIES)}"
            )

    def bounds(self, low: np.ndarray, high: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Interval arithmetic: exact bounds of M·box + c."""
        self._check_width(low.shape[-1])
        new_low, new_high = interval_image(self.matrix, low, high)
        return new_low + self.offset, new_high + self.offset


def well_conditioned(rng: np.random.Generator, rows: int, cols: int, max_gain: float = 2.0) -> np.ndarray:
    """A random rows × cols matrix of full column rank, singular values in [1/max_gain, max_gain]."""
    left, _ = np.linalg.qr(rng.standard_normal((rows, cols)))
    right, _ = np.linalg.qr(rng.standard_normal((cols, cols)))
    gains = np.exp(rng.uniform(-np.log(max_gain), np.log(max_gain), cols))
    return left @ np.diag(gains) @ right


def permute(env_id: str, seed: int = 0) -> Linear:
    """o⁺ = o with its channels in a seeded order (never the identity when there are 2+ channels)."""
    dim = len(old_box(env_id)[0])
    rng = np.random.default_rng(seed)
    order = np.arange(dim)
    while dim > 1 and np.array_equal(order, np.arange(dim)):
        order = rng.permutation(dim)
    return Linear(np.eye(dim)[order].tolist())


def affine(
    env_id: str,
    seed: int = 0,
    matrix: Sequence[Sequence[float]] | None = None,
    offset: Sequence[float] | None = None,
    max_condition: float = 1e3,
) -> Linear:
    """o⁺ = M o + c: M, c drawn from ``seed`` (in old normalised units), or given and checked invertible."""
    centre, half = old_box(env_id)
    dim = len(centre)
    if matrix is None:
        rng = np.random.default_rng(seed)
        mixing = well_conditioned(rng, dim, dim) / half  # acts on (o - centre) / half_range
        shift = rng.uniform(-1, 1, dim) if offset is None else np.asarray(offset, dtype=np.float64)
        return Linear(mixing.tolist(), (shift - mixing @ centre).tolist())
    given = np.asarray(matrix, dtype=np.float64)
    if given.shape != (dim, dim):
        raise ConfigError(
            f"perturbation.matrix={np.asarray(matrix).tolist()} has shape {given.shape}; "
            f"allowed: a square {dim}×{dim} invertible matrix for env.id={env_id!r}"
        )
    singular = np.linalg.svd(given, compute_uv=False)
    condition = np.inf if singular[-1] == 0 else singular[0] / singular[-1]
    if not condition <= max_condition:
        raise ConfigError(
            f"perturbation.matrix={given.tolist()} is singular or ill-conditioned (condition number "
            f"{condition:.3g}); allowed: an invertible matrix with condition number <= {max_condition:g}"
        )
    return Linear(given.tolist(), offset)


def redundant(
    env_id: str, seed: int = 0, sensors: int | None = None, dead: int = 1, dead_value: float = 0.0
) -> Linear:
    """More channels than before: ``sensors`` seeded mixes of all old channels, then ``dead`` constants."""
    centre, half = old_box(env_id)
    dim = len(centre)
    sensors = dim + 1 if sensors is None else sensors
    if sensors < dim:
        raise ConfigError(
            f"perturbation.sensors={sensors} is invalid: allowed: >= {dim} (the old observation's "
            f"channels), or the state could not be recovered"
        )
    if dead < 0:
        raise ConfigError(f"perturbation.dead={dead} is invalid: allowed: an integer >= 0")
    mixing = well_conditioned(np.random.default_rng(seed), sensors, dim) / half
    matrix = np.vstack([mixing, np.zeros((dead, dim))])
    offset = np.concatenate([-mixing @ centre, np.full(dead, dead_value)])
    return Linear(matrix.tolist(), offset.tolist())


class Monotone:
    """Per-channel monotone warp of the old normalised units z: ``tanh(g·z)`` or ``z + g·z³``, g seeded."""

    KINDS = ("tanh", "cubic")

    def __init__(self, env_id: str, kind: str = "tanh", scale: float = 2.0, seed: int = 0):
        if kind not in self.KINDS:
            raise ConfigError(f"perturbation.kind={kind!r} is invalid: allowed: {self.KINDS}")
        if not (np.isfinite(scale) and scale > 0):
            raise ConfigError(f"perturbation.scale={scale!r} is invalid: allowed: a finite number > 0")
        self.kind = kind
        self.centre, self.half = old_box(env_id)
        # Gains within a factor 2 of scale, each channel increasing or decreasing.
        rng = np.random.default_rng(seed)
        self.gain = scale * np.exp(rng.uniform(-np.log(2), np.log(2), len(self.centre)))
        self.sign = rng.choice([-1.0, 1.0], len(self.centre))

    def _warp(self, obs: np.ndarray) -> np.ndarray:
        z = (np.asarray(obs, dtype=np.float64) - self.centre) / self.half
        if self.kind == "tanh":
            return self.sign * np.tanh(self.gain * z)
        return self.sign * (z + self.gain * z**3)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs)
        if obs.shape[-1] != len(self.centre):
            raise ConfigError(
                f"perturbation=monotone expects the old observation's {len(self.centre)} channels, "
                f"got {obs.shape[-1]}; put it first in a chain"
            )
        return self._warp(obs).astype(np.float32)

    def bounds(self, low: np.ndarray, high: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """A monotone map sends a box's corners to its image's corners."""
        a, b = self._warp(low), self._warp(high)
        return np.minimum(a, b), np.maximum(a, b)


class Noise:
    """Additive Gaussian sensor noise, clipped at ``clip`` standard deviations so the space stays exact.

    ``std`` is in units of the old observation's half-range of ``env_id`` (or raw units when
    ``env_id`` is null). Without an RNG (the evaluation grid) it is the noise-free sensor.
    """

    stochastic = True

    def __init__(self, std: float | Sequence[float] = 0.02, env_id: str | None = None, clip: float = 4.0):
        self.std = np.asarray(std, dtype=np.float64)
        if not (np.all(np.isfinite(self.std)) and np.all(self.std >= 0)):
            raise ConfigError(f"perturbation.std={std!r} is invalid: allowed: finite numbers >= 0")
        if not (np.isfinite(clip) and clip > 0):
            raise ConfigError(f"perturbation.clip={clip!r} is invalid: allowed: a finite number > 0")
        if env_id is not None:
            self.std = self.std * old_box(env_id)[1]
        self.clip = clip

    def __call__(self, obs: np.ndarray, rng: np.random.Generator | None = None) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float64)
        if rng is None:
            return obs.astype(np.float32)
        noise = np.clip(rng.standard_normal(obs.shape), -self.clip, self.clip)
        return (obs + noise * self.std).astype(np.float32)

    def bounds(self, low: np.ndarray, high: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The old box widened by the clipped noise."""
        return low - self.clip * self.std, high + self.clip * self.std


def is_stochastic(perturbation: ObsFn) -> bool:
    """Whether the perturbation draws from an RNG (then the wrapper passes it one)."""
    return bool(getattr(perturbation, "stochastic", False))


class Compose:
    """Several perturbations applied in order (``perturbation=chain``): g⁺ = p_n ∘ … ∘ p_1 ∘ g."""

    def __init__(self, parts: Sequence[ObsFn]):
        if not parts:
            raise ConfigError("perturbation.parts=[] is invalid: allowed: a non-empty list of perturbations")
        self.parts = list(parts)
        self.stochastic = any(is_stochastic(p) for p in self.parts)

    def __call__(self, obs: np.ndarray, rng: np.random.Generator | None = None) -> np.ndarray:
        for part in self.parts:
            obs = part(obs, rng) if is_stochastic(part) else part(obs)
        return np.asarray(obs, dtype=np.float32)

    def bounds(self, low: np.ndarray, high: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Each part's bounds of the previous part's box (infinite from a part without bounds on)."""
        for part in self.parts:
            part_bounds = getattr(part, "bounds", None)
            if part_bounds is None:
                dim = np.asarray(part(probe_point(low, high))).shape[-1]
                low, high = np.full(dim, -np.inf), np.full(dim, np.inf)
            else:
                low, high = part_bounds(low, high)
        return low, high


def probe_point(low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """A point inside a box to learn a function's output size from: its centre, 0 (or the finite
    bound) along unbounded axes, e.g. CartPole's velocities."""
    centre = np.where(np.isfinite(low) & np.isfinite(high), (low + high) / 2, 0.0)
    return np.clip(centre, low, high).astype(np.float32)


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
        rows = [self._one(row) for row in flat]
        shapes = sorted({row.shape for row in rows})
        if len(shapes) > 1:
            raise ConfigError(
                f"perturbation.fn={self.path!r} returned shapes {shapes} for different observations; "
                "the shape must not change between calls"
            )
        out = np.stack(rows)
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
        dim = self._one(probe_point(low, high)).shape[0]
        return np.full(dim, -np.inf), np.full(dim, np.inf)


NOISE_STREAM = 0x5E7509  # keeps the sensor-noise stream apart from every other use of a seed


class PerturbationWrapper(gym.ObservationWrapper, gym.utils.RecordConstructorArgs):
    """Emit o⁺ = p(o) instead of o, with a float32 Box space of the new shape.

    A stochastic perturbation (sensor noise) draws from the wrapper's own RNG, re-seeded by every
    ``reset(seed=)``: seeded runs are reproducible and the env's own RNG stream is left untouched.
    """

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
        self.stochastic = is_stochastic(perturbation)
        self.noise_rng = np.random.default_rng(NOISE_STREAM)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self.noise_rng = np.random.default_rng([seed, NOISE_STREAM])
        return super().reset(seed=seed, options=options)

    def observation(self, observation: np.ndarray) -> np.ndarray:
        if self.stochastic:
            out = np.asarray(self.perturbation(observation, self.noise_rng), dtype=np.float32)
        else:
            out = np.asarray(self.perturbation(observation), dtype=np.float32)
        if out.shape != self._shape:
            path = getattr(self.perturbation, "path", None)
            name = "perturbation" if path is None else f"perturbation.fn={path!r}"
            raise ConfigError(
                f"{name} returned shape {out.shape}, but its first call returned "
                f"{self._shape}; the shape must not change between calls"
            )
        return out


def check_fits(perturbation: ObsFn, spec: EnvSpec) -> None:
    """Fail in one line, before any training or cache write, if the perturbation cannot encode this
    env's observations: its width, and finite outputs over the spec's state box (corners, centre)."""
    env = gym.make(spec.env_id)
    PerturbationWrapper(env, perturbation)  # the new space's bounds check the width
    env.close()
    states = spec.grid(3)  # the box's corners, edge midpoints and centre
    encoded = np.asarray(perturbation(spec.observe(states)), dtype=np.float64)
    if not np.all(np.isfinite(encoded)):
        raise ConfigError(
            f"perturbation={type(perturbation).__name__} returned non-finite values on env.id="
            f"{spec.env_id!r}'s old observations; allowed: a map with finite outputs over the state box"
        )
