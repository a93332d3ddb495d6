"""Adaptation-loop throughput (env steps/s, no evaluation) of a few variants, measured in one process.

    python benchmarks/throughput.py                      # heuristic π + oracle
    python benchmarks/throughput.py policy=dqn forward_model=learned

Each variant is built from the same config (plus its overrides), warmed up for 300 steps, then timed
in three interleaved rounds of 1,500 steps; the best round is printed, so the ratios between the
variants are measured under the same load.
"""

from __future__ import annotations

import sys
import time

import torch

from gsrl.adaptation import GSRL, GSRLRun
from gsrl.bench import compose
from gsrl.config import build
from gsrl.specs import env_spec

# Each variant's overrides on top of the command line's. Variants measured and dropped (another
# Adam, the semi-gradient, the defaults of 3a20e0b) are in benchmarks/README.md#throughput.
VARIANTS: dict[str, list[str]] = {
    "the defaults": [],
    "64 target pairs at switched_share 0.9 (MountainCar's before session 43)": [
        "adaptation.batch_size=64",
        "adaptation.switched_share=0.9",
    ],
    "population=4": ["adaptation.population=4"],
    "train_freq=2": ["adaptation.train_freq=2"],
    "no updates (learning_starts past the run): acting, env and windows only": [
        "adaptation.learning_starts=1000000000"
    ],
}


def warmed_loop(overrides: list[str]) -> GSRL:
    """An adaptation loop past learning_starts."""
    cfg = compose(["logger=none", *overrides])
    agent = GSRLRun(cfg, env_spec(cfg.env.id), build(cfg.policy), build(cfg.perturbation)).agent
    for _ in range(300):
        agent.step()
    return agent


def steps_per_second(agent: GSRL, steps: int = 1500) -> float:
    """Env steps per second of the loop alone (no evaluation)."""
    started = time.perf_counter()
    for _ in range(steps):
        agent.step()
    return steps / (time.perf_counter() - started)


def main(overrides: list[str]) -> None:
    torch.set_num_threads(1)
    base = overrides or ["policy=heuristic", "forward_model=oracle"]
    loops = {name: warmed_loop(base + extra) for name, extra in VARIANTS.items()}
    rates: dict[str, list[float]] = {name: [] for name in loops}
    for _ in range(3):
        for name, agent in loops.items():
            rates[name].append(steps_per_second(agent))
    print(f"loop throughput, {' '.join(base)}, one thread:")
    for name, r in rates.items():
        print(f"  {name}: {max(r):.0f} env steps/s")


if __name__ == "__main__":
    main(sys.argv[1:])
