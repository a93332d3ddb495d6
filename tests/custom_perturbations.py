"""Perturbation functions referenced by ``perturbation.fn=custom_perturbations.<name>`` in tests."""

from __future__ import annotations

import numpy as np


def three_features(obs: np.ndarray) -> np.ndarray:
    """A re-encoding into 3 sensors: [velocity·10, position, position·velocity]."""
    position, velocity = float(obs[0]), float(obs[1])
    return np.array([10 * velocity, position, position * velocity])


def changing_shape(obs: np.ndarray) -> np.ndarray:
    """A broken sensor whose output length depends on the input (must be rejected)."""
    return np.zeros(2 if obs[1] >= 0 else 3)


def raises(obs: np.ndarray) -> np.ndarray:
    """A sensor function that crashes."""
    raise RuntimeError("sensor offline")


NOT_CALLABLE = 3


FAIL_AT = 1000  # after the logger started (≈ 120 readings in a test run), before the end (≈ 2,000)
readings = 0


def fails_once(obs: np.ndarray) -> np.ndarray:
    """three_features with one glitch mid-run, on reading FAIL_AT of this process: a runtime failure."""
    global readings
    readings += 1
    if readings == FAIL_AT:
        raise RuntimeError(f"sensor glitch at reading {FAIL_AT}")
    return three_features(obs)


def mix_all(obs: np.ndarray) -> np.ndarray:
    """A smooth nonlinear re-encoding of any number of channels that mixes all of them."""
    n = len(obs)
    mixing = np.eye(n) + 0.3 * np.roll(np.eye(n), 1, axis=1)
    return np.tanh(mixing @ np.asarray(obs, dtype=np.float64))
