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
from collections.abc import Callable

import torch

from gsrl.adaptation import GSRL
from gsrl.bench import compose
from gsrl.pipeline import GSRLRun, build, build_policy

Optimiser = Callable[[GSRL], torch.optim.Optimizer]  # an Adam to replace the loop's own FusedAdam

VARIANTS: dict[str, tuple[list[str], Optimiser | None]] = {
    "the defaults (gradient=full, FusedAdam, pairs_per_window=4)": ([], None),
    "scale_free_loss=false, acting_average=0 (the defaults at commit 3a20e0b)": (
        ["adaptation.scale_free_loss=false", "adaptation.acting_average=0"],
        None,
    ),
    "gradient=semi with a Polyak target (the defaults before 2026-12-15)": (
        ["adaptation.gradient=semi", "adaptation.target_network=polyak"],
        None,
    ),
    "torch.optim.Adam(fused=True), stepped by Optimizer.step": (
        [],
        lambda agent: torch.optim.Adam(agent.translator.parameters(), lr=agent.s.lr, fused=True),
    ),
    "PyTorch's default (foreach) Adam": (
        [],
        lambda agent: torch.optim.Adam(agent.translator.parameters(), lr=agent.s.lr),
    ),
    "population=4": (["adaptation.population=4"], None),
    "train_freq=2": (["adaptation.train_freq=2"], None),
    "train_freq=4": (["adaptation.train_freq=4"], None),
    "no updates (learning_starts past the run): acting, env and windows only": (
        ["adaptation.learning_starts=1000000000"],
        None,
    ),
}


def warmed_loop(overrides: list[str], optimiser: Optimiser | None) -> GSRL:
    """An adaptation loop past learning_starts, optionally with another Adam for comparison."""
    cfg = compose(["logger=none", *overrides])
    agent = GSRLRun(cfg, build_policy(cfg), build(cfg.perturbation)).agent
    if optimiser is not None:
        agent.optimiser = optimiser(agent)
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
    loops = {name: warmed_loop(base + extra, opt) for name, (extra, opt) in VARIANTS.items()}
    rates: dict[str, list[float]] = {name: [] for name in loops}
    for _ in range(3):
        for name, agent in loops.items():
            rates[name].append(steps_per_second(agent))
    print(f"loop throughput, {' '.join(base)}, one thread:")
    for name, r in rates.items():
        print(f"  {name}: {max(r):.0f} env steps/s")


if __name__ == "__main__":
    main(sys.argv[1:])
