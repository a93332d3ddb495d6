"""Recovery benchmark: success rate, steps to recovery and throughput per configuration over seeds.

    python -m gsrl.bench                       # the issue's grid: {heuristic, dqn} × {oracle, learned}
    python -m gsrl.bench --policies heuristic --forward-models oracle --seeds 10 -o adaptation.population=4
    python -m gsrl.bench --suite --policies dqn --forward-models oracle --seeds 5   # envs × families

Prints a markdown table and writes ``bench.json`` (and every job's outputs) under ``--out``.
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from concurrent.futures import ProcessPoolExecutor
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from gsrl.aggregate import (
    COLUMNS,
    THROUGHPUT,
    aggregate,
    count,
    markdown_table,
    ratio_lines,
    retrain_ratios,
    twins,
)
from gsrl.files import write_json_atomic

PER_SEED_KEYS = (
    "status",
    "steps_to_recovery",
    "recovered_at_end",
    "final_return",
    "final_agreement",
    "final_balanced_agreement",
    "final_kappa",
    "final_gt_error",
    "error",
)
CONF_DIR = str(Path(__file__).resolve().parent.parent / "conf")


def compose(overrides: list[str]):
    """The same config ``launch.py`` would build for these overrides."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir

    from gsrl.config import register_configs

    register_configs()
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        return hydra_compose("config", overrides=overrides)


def run_job(overrides: list[str], output_dir: str) -> dict[str, Any]:
    """One benchmark job in a worker process (one torch thread); a crash is reported, not raised."""
    import torch

    from gsrl.pipeline import run

    torch.set_num_threads(1)
    try:
        summary = run(compose(overrides), output_dir=output_dir)
    except Exception as exc:  # one broken job must not lose the others' results
        return {"status": "failed", "error": f"{type(exc).__name__}: {exc}"}
    summary.pop("config", None)
    return summary


def machine() -> str:
    """Where the figures were measured: the loop's speed depends on the CPU, on its bfloat16
    instructions above all (README, Throughput)."""
    from gsrl.dynamics import bf16_units, cpu_capabilities

    name = cpu_capabilities().get("cpu_name") or platform.processor() or "unknown CPU"
    units = ", ".join(bf16_units()) or "none"
    return f"{platform.machine()}, {os.cpu_count()} cores, {name}, bfloat16 units: {units}"


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    """The grid, the budgets and the pool, from the command line."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--policies", nargs="+", default=["heuristic", "dqn"], help="source: each env's own (SAC on Pendulum)"
    )
    parser.add_argument("--forward-models", nargs="+", default=["oracle", "learned"])
    parser.add_argument("--methods", nargs="+", default=["gsrl"], help="gsrl and/or retrain")
    parser.add_argument("--retrain-steps", type=int, default=120_000)
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--steps", type=int, default=10_000)
    parser.add_argument("--eval-every", type=int, default=250)
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    parser.add_argument(
        "-o",
        "--override",
        action="append",
        default=[],
        help="extra Hydra override for every job (repeatable)",
    )
    parser.add_argument(
        "--suite",
        action="store_true",
        help="every --envs × --families (× policies × forward models) instead of MountainCar + swap_scale",
    )
    parser.add_argument("--envs", nargs="+", default=["mountain_car", "cartpole", "acrobot"])
    parser.add_argument("--families", nargs="+", default=["affine", "monotone", "redundant"])
    parser.add_argument("--out", default="bench_results")
    return parser.parse_args(argv)


def base_overrides(args: argparse.Namespace) -> list[str]:
    """The overrides every job shares: the budget, no logger, one thread, then the user's ``-o``."""
    return [
        f"steps={args.steps}",
        f"eval_every={args.eval_every}",
        "logger=none",
        "threads=1",
        "beta=1",
        *args.override,
    ]


def configuration_grid(args: argparse.Namespace) -> dict[str, list[str]]:
    """Configuration name -> its overrides: problems × policies × (forward models, or retraining)."""
    problems = (
        {f"{e} {fam} ": [f"env={e}", f"perturbation={fam}"] for e in args.envs for fam in args.families}
        if args.suite
        else {"": ["perturbation=swap_scale"]}
    )
    configs = {
        f"{name}{p}+{f}": [*problem, *policy_override(p), f"forward_model={f}"]
        for name, problem in problems.items()
        for p in args.policies
        for f in args.forward_models
        if "gsrl" in args.methods
    }
    if "retrain" in args.methods:  # the paper's baseline: no forward model, its own budget
        configs |= {
            f"{name}{p}+retrain": [
                *problem,
                *policy_override(p),
                "method=retrain",
                f"steps={args.retrain_steps}",
            ]
            for name, problem in problems.items()
            for p in args.policies
        }
    return configs


def run_pool(
    configs: dict[str, list[str]], base: list[str], seeds: int, workers: int, out: Path
) -> dict[str, list[dict[str, Any]]]:
    """Every configuration × seed as a job of one process pool; per configuration, its summaries by seed."""
    with ProcessPoolExecutor(workers) as pool:
        futures = {
            (name, seed): pool.submit(
                run_job,
                base + overrides + [f"seed={seed}"],
                str(out / name.replace(" ", "_") / f"seed{seed}"),
            )
            for name, overrides in configs.items()
            for seed in range(seeds)
        }
        return {name: [futures[(name, s)].result() for s in range(seeds)] for name in configs}


def retrain_twin(name: str) -> str | None:
    """The retraining configuration of a GSRL configuration's policy: ``dqn+learned`` -> ``dqn+retrain``."""
    return None if name.endswith("+retrain") else name.rsplit("+", 1)[0] + "+retrain"


def bench_report(
    args: argparse.Namespace, base: list[str], summaries: dict[str, list[dict[str, Any]]], wall_s: float
) -> dict[str, Any]:
    """bench.json: where and how it ran, the aggregated figures and every seed's own."""
    results = {name: aggregate(s) for name, s in summaries.items()}
    return {
        "date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "machine": machine(),
        "workers": args.workers,
        "base_overrides": base,
        "total_wall_s": wall_s,
        "results": results,
        "retrain_ratios": retrain_ratios(results, twins(results, retrain_twin)),
        "per_seed": {n: [{k: s.get(k) for k in PER_SEED_KEYS} for s in v] for n, v in summaries.items()},
    }


def main(argv: list[str] | None = None) -> dict[str, Any]:
    """Warm the caches, run the grid over seeds in parallel, write bench.json and print its table."""
    args = parse_args(argv)
    # Per-job progress bars would interleave in one terminal; tqdm reads this when it is imported.
    os.environ["TQDM_DISABLE"] = "1"
    out = Path(args.out) / datetime.now().strftime("%Y-%m-%d_%H-%M-%S")
    out.mkdir(parents=True, exist_ok=True)
    base, configs = base_overrides(args), configuration_grid(args)
    # Build each configuration's cached policy and forward model once, before the parallel jobs.
    for overrides in configs.values():
        compose_and_warm(base + overrides)
    started = time.perf_counter()
    summaries = run_pool(configs, base, args.seeds, args.workers, out)
    report = bench_report(args, base, summaries, time.perf_counter() - started)
    write_json_atomic(out / "bench.json", report)
    results = report["results"]
    print(markdown_table(results, COLUMNS + THROUGHPUT))
    print("\n".join(ratio_lines(results, twins(results, retrain_twin))))
    print(
        f"\n{count(args.seeds, 'seed')} × {count(len(configs), 'configuration')} in "
        f"{report['total_wall_s']:.0f} s with {args.workers} workers; details: {out / 'bench.json'}"
    )
    return report


def policy_override(policy: str) -> list[str]:
    """``source``: each env's own source policy (DQN; SAC on Pendulum), else that policy for all."""
    return [] if policy == "source" else [f"policy={policy}"]


def compose_and_warm(overrides: list[str]) -> None:
    """Train/cache the configuration's policy and forward model in this process, with the jobs'
    ``threads`` (the default, all cores, made collecting forward-model data 27x slower beside a
    busy core: 577 vs 15,533 env steps/s)."""
    import torch

    from gsrl.config import build
    from gsrl.source import policy_key

    cfg = compose(overrides)
    torch.set_num_threads(cfg.threads)
    policy = build(cfg.policy)
    build(cfg.forward_model)(policy=policy, policy_key=policy_key(cfg.policy), cache_dir=cfg.cache_dir)


if __name__ == "__main__":
    main()
