"""The translator network's ceiling under supervision: regress μ onto the true inverse of a perturbation
(ground truth, for this diagnosis only) with each input view, and print the RMS error per old channel
on held-out states, in normalised old units.

    python benchmarks/2026-12-16_rank_input/supervised_ceiling.py MountainCar-v0 monotone

Views: ``standard`` (standardised o⁺, the translator's input before rank_input), ``cdf`` (each
channel's empirical CDF of the training states), ``both`` (what μ reads with rank_input). States are
uniform over the env's box; one hidden layer of 128 tanh units, Adam, lr 3e-3 decaying linearly to
1e-4 over 10,000 steps of 64, as in the loop.
"""

from __future__ import annotations

import sys

import numpy as np
import torch

from gsrl.perturbations import Compose, Monotone, affine, permute
from gsrl.specs import env_spec

STEPS, BATCH = 10_000, 64


def perturbation(env: str, family: str):
    """The families measured: monotone (seed 0), affine (seed 0), and chain without its noise."""
    if family == "monotone":
        return Monotone(env, seed=0)
    if family == "affine":
        return affine(env)
    return Compose([Monotone(env, scale=1.0), permute(env)])


def standard(x: np.ndarray, ref: np.ndarray) -> np.ndarray:
    return (x - ref.mean(0)) / ref.std(0).clip(1e-12)


def cdf(x: np.ndarray, ref: np.ndarray) -> np.ndarray:
    ordered = np.sort(ref, 0)
    ranks = [np.searchsorted(ordered[:, i], x[:, i]) / len(ref) for i in range(x.shape[1])]
    return np.stack(ranks, 1) * 2 - 1


def both(x: np.ndarray, ref: np.ndarray) -> np.ndarray:
    return np.concatenate([standard(x, ref), cdf(x, ref)], 1)


def ceiling(view, x: np.ndarray, y: np.ndarray, x_test: np.ndarray, y_test: np.ndarray) -> np.ndarray:
    """RMS error per channel of the network trained on (view(x), y), on the test states."""
    torch.manual_seed(0)
    inputs = torch.tensor(view(x, x), dtype=torch.float32)
    test = torch.tensor(view(x_test, x), dtype=torch.float32)
    target, test_target = torch.tensor(y, dtype=torch.float32), torch.tensor(y_test, dtype=torch.float32)
    net = torch.nn.Sequential(
        torch.nn.Linear(inputs.shape[1], 128), torch.nn.Tanh(), torch.nn.Linear(128, y.shape[1])
    )
    for layer in (net[0], net[2]):
        torch.nn.init.xavier_uniform_(layer.weight)
        torch.nn.init.zeros_(layer.bias)
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    decay = torch.optim.lr_scheduler.LambdaLR(opt, lambda k: 1 - k / STEPS * (1 - 1e-4 / 3e-3))
    for _ in range(STEPS):
        idx = torch.randint(0, len(inputs), (BATCH,))
        loss = (net(inputs[idx]) - target[idx]).pow(2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        decay.step()
    with torch.no_grad():
        return (net(test) - test_target).pow(2).mean(0).sqrt().numpy()


def main(env: str, family: str) -> None:
    torch.set_num_threads(1)
    spec = env_spec(env)
    low, high = spec.obs_low, spec.obs_high
    rng = np.random.default_rng(0)
    old, old_test = (low + (high - low) * rng.random((n, len(low))) for n in (10_000, 4_000))
    p = perturbation(env, family)
    centre, half = (high + low) / 2, (high - low) / 2
    for name, view in (("standard", standard), ("cdf", cdf), ("both", both)):
        x, x_test = p(old).astype(np.float64), p(old_test).astype(np.float64)
        err = ceiling(view, x, (old - centre) / half, x_test, (old_test - centre) / half)
        print(env, family, name, err.round(4))


if __name__ == "__main__":
    main(*sys.argv[1:3])
