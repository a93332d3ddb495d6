"""How much translation error a source DQN's return tolerates on MountainCar's 10 evaluation episodes.

    python source_policy_bias.py ~/.cache/gsrl/policy/<key>/model.zip

The policy reads its true observation plus a constant bias (or Gaussian noise) in half-ranges of the
old box, on the evaluation's episode seeds (eval.seed = 10000 onwards).
"""

from __future__ import annotations

import sys

import gymnasium as gym
import numpy as np
from stable_baselines3 import DQN

HALF_RANGE = np.array([0.9, 0.07])
SEEDS = range(10_000, 10_010)


def episode_return(model: DQN, seed: int, bias: np.ndarray, noise: float, rng: np.random.Generator) -> float:
    """One greedy episode of ``model`` reading o + bias (+ noise), all in half-ranges."""
    env = gym.make("MountainCar-v0")
    obs, _ = env.reset(seed=seed)
    total = 0.0
    while True:
        seen = obs + (bias + noise * rng.standard_normal(2)) * HALF_RANGE
        action, _ = model.predict(seen.astype(np.float32), deterministic=True)
        obs, reward, terminated, truncated, _ = env.step(int(action))
        total += float(reward)
        if terminated or truncated:
            return total


def main(path: str) -> None:
    model, rng = DQN.load(path, device="cpu"), np.random.default_rng(0)
    mean = lambda bias, noise=0.0: np.mean([episode_return(model, s, bias, noise, rng) for s in SEEDS])  # noqa: E731
    print("source", mean(np.zeros(2)))
    for size in (0.002, 0.005, 0.01):
        for direction in ([1, 0], [0, 1], [-1, 0], [0, -1]):
            print("bias", size, direction, mean(size * np.array(direction, dtype=float)))
    for noise in (0.002, 0.005, 0.01):
        print("noise", noise, np.mean([mean(np.zeros(2), noise) for _ in range(3)]))


if __name__ == "__main__":
    main(sys.argv[1])
