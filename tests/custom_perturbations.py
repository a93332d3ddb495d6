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


FAIL_AFTER = 1000  # readings: after the logger started (≈ 120 in a test run), before the end (≈ 2,000)
readings = 0


def fails_later(obs: np.ndarray) -> np.ndarray:
    """three_features until the sensor dies mid-run: a runtime failure, not a config error."""
    global readings
    readings += 1
    if readings > FAIL_AFTER:
        raise RuntimeError(f"sensor died after {FAIL_AFTER} readings")
    return three_features(obs)
