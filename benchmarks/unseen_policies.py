"""Source policies from other SB3 algorithms, trained outside gsrl, as a user would bring them.

Issue 19 asks that GSRL also re-use controllers that SB3's PPO and A2C trained. This script trains
them on the *old* encoding with rl-baselines3-zoo's CartPole-v1 values (the zoo's other envs
normalise observations with VecNormalize, which a saved ``policy=sb3`` model does not carry),
reports each one's greedy return (on the competence check's episodes), and saves
``<out>/<algo>.zip`` for ``policy=sb3``:

    python benchmarks/unseen_policies.py --out /tmp/unseen_policies
    python -m gsrl.bench --suite --envs cartpole --families affine --policies sb3 \\
        -o policy.path=/tmp/unseen_policies/PPO.zip -o policy.algo=PPO --forward-models oracle --seeds 5

No gsrl default was chosen on these policies.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from stable_baselines3 import A2C, PPO
from stable_baselines3.common.env_util import make_vec_env

from gsrl.policies import SB3Policy
from gsrl.source import source_return

ZOO = {  # rl-baselines3-zoo, hyperparams/{ppo,a2c}.yml, CartPole-v1 (schedules as constants)
    "PPO": (
        PPO,
        100_000,
        {
            "n_steps": 32,
            "batch_size": 256,
            "gae_lambda": 0.8,
            "gamma": 0.98,
            "n_epochs": 20,
            "ent_coef": 0.0,
            "learning_rate": 0.001,
            "clip_range": 0.2,
        },
    ),
    "A2C": (A2C, 500_000, {"ent_coef": 0.0}),
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--algos", nargs="+", default=list(ZOO), choices=list(ZOO))
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    for name in args.algos:
        algo, steps, hyperparams = ZOO[name]
        env = make_vec_env("CartPole-v1", n_envs=8, seed=args.seed)
        model = algo("MlpPolicy", env, seed=args.seed, device="cpu", **hyperparams)
        model.learn(steps)
        model.save(args.out / f"{name}.zip")
        policy = SB3Policy(args.out / f"{name}.zip", name, "CartPole-v1")
        print(f"{name}: {steps} steps, greedy return {source_return(policy, 'CartPole-v1'):.1f}")


if __name__ == "__main__":
    main()
