#!/usr/bin/env bash
# The suite of issue 19: every environment with its own source policy (DQN; SAC on Pendulum) and the
# oracle, on the families of each cell, MountainCar at 10,000 env steps and the others at 20,000.
# Usage: bash benchmarks/suite.sh [SEEDS] [extra gsrl.bench arguments, e.g. --forward-models learned]
# Each env writes its own bench_results/<date>/bench.json; run it from a snapshot of the code
# (git worktree add ../gsrl-bench HEAD), since the workers compose conf/ from disk.
set -euo pipefail
seeds="${1:-10}"
shift || true
bench() { python -m gsrl.bench --suite --policies source --forward-models oracle --seeds "$seeds" "$@"; }
bench --envs mountain_car --families permute affine monotone noise redundant chain --steps 10000 "$@"
bench --envs pendulum --families affine redundant --steps 20000 "$@"
bench --envs cartpole --families permute affine monotone redundant --steps 20000 "$@"
bench --envs acrobot --families affine redundant --steps 20000 "$@"
