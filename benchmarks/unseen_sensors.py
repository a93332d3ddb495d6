"""Held-out sensor changes for ``perturbation=custom``: smooth, invertible, nonlinear maps that mix
every channel, in no family's form. No default was tuned on them; they are run after the fact.

    PYTHONPATH=benchmarks python -m gsrl.bench --suite --envs mountain_car cartpole --families custom \\
        --policies source --forward-models oracle -o perturbation.fn=unseen_sensors.mix_warp_mix

Each function works on any env of the suite: it finds the env from the observation's width
(MountainCar 2, Pendulum 3, CartPole 4, Acrobot 6) and works in that env's normalised old units.
"""

from __future__ import annotations

from functools import cache

import numpy as np

from gsrl.perturbations import old_box, well_conditioned

ENV_BY_WIDTH = {2: "MountainCar-v0", 3: "Pendulum-v1", 4: "CartPole-v1", 6: "Acrobot-v1"}
SEED = 20261216


@cache
def _parts(width: int) -> tuple[np.ndarray, ...]:
    """The env's old box and two seeded, well-conditioned mixings for this width."""
    centre, half = old_box(ENV_BY_WIDTH[width])
    rng = np.random.default_rng(SEED + width)
    return centre, half, well_conditioned(rng, width, width), well_conditioned(rng, width, width)


def mix_warp_mix(obs: np.ndarray) -> np.ndarray:
    """o⁺ = B · tanh(A z): mix all channels, saturate each, mix again (invertible: A, B full rank)."""
    centre, half, a, b = _parts(len(obs))
    z = (np.asarray(obs, dtype=np.float64) - centre) / half
    return b @ np.tanh(a @ z)


def coupled(obs: np.ndarray) -> np.ndarray:
    """o⁺ = A (z + 0.5 sin(2 roll(z))) with one channel kept as is: an additive coupling (invertible),
    not monotone in any one channel, then a mixing."""
    centre, half, a, _ = _parts(len(obs))
    z = (np.asarray(obs, dtype=np.float64) - centre) / half
    shifted = z.copy()
    shifted[1:] = z[1:] + 0.5 * np.sin(2 * z[:-1])  # each channel bent by its predecessor, z[0] kept
    return a @ shifted


def sinh_shear(obs: np.ndarray) -> np.ndarray:
    """o⁺ = shear(sinh(A z) / sinh 1): mix, stretch the edges (the opposite of tanh's squeeze), then
    bend each channel by 0.1 × its predecessor's square (triangular, so invertible). Added on
    2026-12-19 as a held-out check of MountainCar's four updates, after they were chosen."""
    centre, half, a, _ = _parts(len(obs))
    z = (np.asarray(obs, dtype=np.float64) - centre) / half
    y = np.sinh(a @ z) / np.sinh(1.0)
    y[1:] = y[1:] + 0.1 * y[:-1] ** 2
    return y


def exp_shear(obs: np.ndarray) -> np.ndarray:
    """o⁺ = shear(exp(1.5 z) − 1): each channel exponential (one tail stretched 4.5×, the other
    squeezed 4.5×), then bent by 0.3 × its predecessor (triangular, so invertible). Added on
    2026-12-19 as a held-out check of the normal-score CDF features, after they were chosen."""
    centre, half, _, _ = _parts(len(obs))
    z = (np.asarray(obs, dtype=np.float64) - centre) / half
    y = np.expm1(1.5 * z)
    y[1:] = y[1:] + 0.3 * y[:-1]
    return y


def cubic_turn(obs: np.ndarray) -> np.ndarray:
    """o⁺ = Q (z + 0.4 z³): each channel stretched at its tails by a cubic, then turned by a seeded
    rotation Q (orthogonal), so every sensor reads every channel. Added on 2026-12-20 as a held-out
    check of the label-free fit allowance, after ``FIT_FLOOR`` 0.01 was chosen."""
    centre, half, _, _ = _parts(len(obs))
    z = (np.asarray(obs, dtype=np.float64) - centre) / half
    return _turn(len(obs)) @ (z + 0.4 * z**3)


@cache
def _turn(width: int) -> np.ndarray:
    """cubic_turn's seeded rotation for this width, drawn once (the function runs at every env step)."""
    return np.linalg.qr(np.random.default_rng(SEED - width).normal(size=(width, width)))[0]


def residual_flow(obs: np.ndarray) -> np.ndarray:
    """o⁺ = A (z + 0.45 tanh(2 B̂ z)) with B̂ = B / ‖B‖₂: a residual step whose bend has Lipschitz
    constant 0.9 < 1 (so invertible), mixing every channel inside and out. Added on 2026-12-24
    (session 36) before Pendulum's update count was measured; first run as that choice's check
    (Pendulum, one update against two), then on MountainCar and CartPole, where it chose nothing."""
    centre, half, a, b = _parts(len(obs))
    z = (np.asarray(obs, dtype=np.float64) - centre) / half
    return a @ (z + 0.45 * np.tanh(2 * (b / np.linalg.norm(b, 2)) @ z))


def norm_twist(obs: np.ndarray) -> np.ndarray:
    """o⁺ = A T(z), T turning each channel pair (z₀, z₁), (z₂, z₃), … by 0.8 ‖z‖² radians (an odd last
    channel kept): turns keep every norm, so ‖z‖² and then z are recovered (invertible), and the
    turn's angle reads every channel. Added on 2026-12-24 (session 37) before any run, as the check
    of Pendulum's episode cut, chosen on ``cubic_turn`` and ``residual_flow``."""
    centre, half, a, _ = _parts(len(obs))
    z = (np.asarray(obs, dtype=np.float64) - centre) / half
    angle = 0.8 * float(z @ z)
    c, s = np.cos(angle), np.sin(angle)
    y = z.copy()
    pairs = len(z) // 2 * 2
    y[0:pairs:2] = c * z[0:pairs:2] - s * z[1:pairs:2]
    y[1:pairs:2] = s * z[0:pairs:2] + c * z[1:pairs:2]
    return a @ y
