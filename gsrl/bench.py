"""Recovery benchmark: success rate, steps to recovery and throughput per configuration over seeds.

    python -m gsrl.bench                       # the issue's grid: {heuristic, dqn} × {oracle, learned}
    python -m gsrl.bench --policies heuristic --forward-models oracle --seeds 10 -o adaptation.tau=0.02
    python -m gsrl.bench --suite --policies dqn --forward-models oracle --seeds 5   # envs × families

Prints a markdown table and writes ``bench.json`` (and every job's outputs) under ``--out``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from concurrent.futures import ProcessPoolExecutor
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

PER_SEED_KEYS = (
    "status",
    "steps_to_recovery",
    "recovered_at_end",
    "final_return",
    "final_agreement",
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


def median_or_none(values: list[Any]) -> float | None:
    """Median over the seeds that reached it (None when none did)."""
    reached = [v for v in values if v is not None]
    return float(np.median(reached)) if reached else None


def aggregate(all_summaries: list[dict[str, Any]]) -> dict[str, Any]:
    """Success rate, median/IQR steps to recovery, throughput over a configuration's seeds."""
    summaries = [s for s in all_summaries if s["status"] != "failed"] or [
        {
            "steps_to_recovery": None,
            "recovered_at_end": False,
            "env_steps_per_s": float("nan"),
            "wall_s": float("nan"),
            "final_return": float("nan"),
            "source_return": float("nan"),
        }
    ]
    steps = np.array(
        [s["steps_to_recovery"] for s in summaries if s["steps_to_recovery"] is not None],
        dtype=float,
    )
    q = np.percentile(steps, [25, 50, 75]) if len(steps) else [None] * 3
    return {
        "seeds": len(all_summaries),
        "failed_jobs": len(all_summaries) - len([s for s in all_summaries if s["status"] != "failed"]),
        "recovered_at_end": int(sum(bool(s["recovered_at_end"]) for s in summaries)),
        "ever_recovered": len(steps),
        "median_steps_to_recovery": None if q[1] is None else float(q[1]),
        "median_steps_to_return": median_or_none([s.get("steps_to_return") for s in summaries]),
        "reached_return": sum(s.get("steps_to_return") is not None for s in summaries),
        "iqr_steps_to_recovery": None if q[0] is None else [float(q[0]), float(q[2])],
        "median_env_steps_per_s": float(np.median([s["env_steps_per_s"] for s in summaries])),
        "median_wall_s": float(np.median([s["wall_s"] for s in summaries])),
        "final_return_mean": float(np.mean([s["final_return"] for s in summaries])),
        "source_return": float(np.mean([s["source_return"] for s in summaries])),
    }


def table(results: dict[str, dict[str, Any]]) -> str:
    """Markdown table of the aggregated figures, one row per configuration."""
    lines = [
        "| configuration | recovered at end | median steps to recovery (IQR) | median steps to return "
        "| env steps/s | final return (source) | wall s/job |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, r in results.items():
        iqr = r["iqr_steps_to_recovery"]
        failed = f" ({r['failed_jobs']} failed)" if r["failed_jobs"] else ""
        med = (
            "never"
            if r["median_steps_to_recovery"] is None
            else (f"{r['median_steps_to_recovery']:.0f} ({iqr[0]:.0f}–{iqr[1]:.0f})")
        )
        lines.append(
            f"| {name} | {r['recovered_at_end']}/{r['seeds']}{failed} | {med} | "
            f"{'never' if r['median_steps_to_return'] is None else round(r['median_steps_to_return'])} | "
            f"{r['median_env_steps_per_s']:.0f} | {r['final_return_mean']:.1f} "
            f"({r['source_return']:.1f}) | {r['median_wall_s']:.0f} |"
        )
    return "\n".join(lines)


def retrain_twin(name: str) -> str:
    """The retraining configuration of a GSRL configuration's policy: ``dqn+learned`` -> ``dqn+retrain``."""
    return name.rsplit("+", 1)[0] + "+retrain"


def retrain_ratios(results: dict[str, dict[str, Any]]) -> dict[str, float | None]:
    """Per GSRL configuration with a retraining twin (same policy): how many times more env steps
    retraining needed to reach the source return (medians over the seeds that did; None: one never did)."""
    ratios = {}
    for name, r in results.items():
        twin = results.get(retrain_twin(name))
        if twin is None or name.endswith("+retrain"):
            continue
        gsrl_steps, retrain_steps = r["median_steps_to_return"], twin["median_steps_to_return"]
        ratios[name] = None if gsrl_steps is None or retrain_steps is None else retrain_steps / gsrl_steps
    return ratios


def ratio_lines(results: dict[str, dict[str, Any]], ratios: dict[str, float | None]) -> list[str]:
    """One printed line per ratio, with how many seeds of each method reached the source return."""
    lines = []
    for name, ratio in ratios.items():
        twin = results[retrain_twin(name)]
        reached = f"{results[name]['reached_return']} vs {twin['reached_return']} seeds reached it"
        lines.append(
            f"{name}: no ratio, a method never reached the source return ({reached})"
            if ratio is None
            else f"{name}: retraining needed {ratio:.1f}× the env steps to reach the source return "
            f"(median {twin['median_steps_to_return']:.0f} vs {results[name]['median_steps_to_return']:.0f}; "
            f"{reached})"
        )
    return lines


def machine() -> str:
    """Where the figures were measured: the loop's speed depends on the CPU, on its bfloat16
    instructions above all (README, Throughput)."""
    from gsrl.dynamics import bf16_units, cpu_capabilities

    name = cpu_capabilities().get("cpu_name") or platform.processor() or "unknown CPU"
    units = ", ".join(bf16_units()) or "none"
    return f"{platform.machine()}, {os.cpu_count()} cores, {name}, bfloat16 units: {units}"


def main(argv: list[str] | None = None) -> dict[str, Any]:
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
    args = parser.parse_args(argv)
    # Per-job progress bars would interleave in one terminal; tqdm reads this when it is imported.
    os.environ["TQDM_DISABLE"] = "1"

    out = Path(args.out) / datetime.now().strftime("%Y-%m-%d_%H-%M-%S")
    out.mkdir(parents=True, exist_ok=True)
    base = [
        f"steps={args.steps}",
        f"eval_every={args.eval_every}",
        "logger=none",
        "threads=1",
        "lookahead=10",
        "beta=1",
        *args.override,
    ]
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
    # Build each configuration's cached policy and forward model once, before the parallel jobs.
    for overrides in configs.values():
        compose_and_warm(base + overrides)
    started = time.perf_counter()
    with ProcessPoolExecutor(args.workers) as pool:
        futures = {
            (name, seed): pool.submit(
                run_job,
                base + overrides + [f"seed={seed}"],
                str(out / name.replace(" ", "_") / f"seed{seed}"),
            )
            for name, overrides in configs.items()
            for seed in range(args.seeds)
        }
        summaries = {name: [futures[(name, s)].result() for s in range(args.seeds)] for name in configs}
    results = {name: aggregate(s) for name, s in summaries.items()}
    report = {
        "date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "machine": machine(),
        "workers": args.workers,
        "base_overrides": base,
        "total_wall_s": time.perf_counter() - started,
        "results": results,
        "retrain_ratios": retrain_ratios(results),
        "per_seed": {n: [{k: s.get(k) for k in PER_SEED_KEYS} for s in v] for n, v in summaries.items()},
    }
    (out / "bench.json").write_text(json.dumps(report, indent=2))
    print(table(results))
    print("\n".join(ratio_lines(results, report["retrain_ratios"])))
    print(
        f"\n{args.seeds} seeds × {len(configs)} configurations in "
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
    from hydra.utils import instantiate

    from gsrl.pipeline import build_policy, policy_cache_key

    cfg = compose(overrides)
    torch.set_num_threads(cfg.threads)
    policy = build_policy(cfg)
    instantiate(cfg.forward_model)(policy=policy, policy_key=policy_cache_key(cfg), cache_dir=cfg.cache_dir)


if __name__ == "__main__":
    main()
