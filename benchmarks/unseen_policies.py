"""Source policies from other SB3 algorithms, trained outside gsrl, as a user would bring them.

Issue 19 asks that GSRL also re-use controllers that SB3's PPO and A2C trained, on every env. This
script trains them on the *old* encoding with rl-baselines3-zoo's values for the env (where the zoo
sets ``normalize: true``, behind a ``VecNormalize`` whose statistics are saved beside the model, as
the zoo does), reports each one's greedy return (on the competence check's episodes), and saves
``<out>/<env id>/<algo>.zip`` (and ``<algo>_vecnormalize.pkl``) for ``policy=sb3``:

    python benchmarks/unseen_policies.py --env MountainCar-v0 --out /tmp/unseen_policies
    python launch.py env=mountain_car policy=sb3 policy.algo=PPO \\
        policy.path=/tmp/unseen_policies/MountainCar-v0/PPO.zip \\
        policy.vecnormalize=/tmp/unseen_policies/MountainCar-v0/PPO_vecnormalize.pkl

No gsrl default was chosen on these policies.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecNormalize

from gsrl.policies import SB3Policy, sb3_algorithm
from gsrl.source import source_return

# rl-baselines3-zoo, hyperparams/{ppo,a2c}.yml (schedules as constants): (n_envs, steps, normalize, values)
ZOO = {
    ("CartPole-v1", "PPO"): (8, 100_000, False, dict(
        n_steps=32, batch_size=256, gae_lambda=0.8, gamma=0.98, n_epochs=20, ent_coef=0.0,
        learning_rate=0.001, clip_range=0.2)),
    ("CartPole-v1", "A2C"): (8, 500_000, False, dict(ent_coef=0.0)),
    ("MountainCar-v0", "PPO"): (16, 1_000_000, True, dict(
        n_steps=16, gae_lambda=0.98, gamma=0.99, n_epochs=4, ent_coef=0.0)),
    ("MountainCar-v0", "A2C"): (16, 1_000_000, True, dict(ent_coef=0.0)),
    ("Acrobot-v1", "PPO"): (16, 1_000_000, True, dict(
        n_steps=256, gae_lambda=0.94, gamma=0.99, n_epochs=4, ent_coef=0.0)),
    ("Acrobot-v1", "A2C"): (16, 500_000, True, dict(ent_coef=0.0)),
    ("Pendulum-v1", "PPO"): (4, 100_000, False, dict(
        n_steps=1024, gae_lambda=0.95, gamma=0.9, n_epochs=10, ent_coef=0.0, learning_rate=1e-3,
        clip_range=0.2, use_sde=True, sde_sample_freq=4)),
    ("Pendulum-v1", "A2C"): (8, 1_000_000, True, dict(  # the zoo's Pendulum-v0 entry
        ent_coef=0.0, max_grad_norm=0.5, n_steps=8, gae_lambda=0.9, vf_coef=0.4, gamma=0.99,
        use_rms_prop=True, normalize_advantage=False, learning_rate=7e-4, use_sde=True,
        policy_kwargs=dict(log_std_init=-2, ortho_init=False))),
}  # fmt: skip
ALGOS = ("PPO", "A2C")


def train(env_id: str, name: str, seed: int, out: Path) -> SB3Policy:
    """One zoo run; the model and (if the zoo normalises) its frozen VecNormalize statistics saved."""
    n_envs, steps, normalize, hyperparams = ZOO[env_id, name]
    env = make_vec_env(env_id, n_envs=n_envs, seed=seed)
    if normalize:
        env = VecNormalize(env, gamma=hyperparams.get("gamma", 0.99))  # SB3's default gamma
    model = sb3_algorithm(name)("MlpPolicy", env, seed=seed, device="cpu", **hyperparams)
    model.learn(steps)
    model.save(out / f"{name}.zip")
    stats = None
    if normalize:
        stats = out / f"{name}_vecnormalize.pkl"
        env.save(stats)
    return SB3Policy(out / f"{name}.zip", name, env_id, vecnormalize=stats)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--env", default="CartPole-v1", choices=sorted({env for env, _ in ZOO}))
    parser.add_argument("--algos", nargs="+", default=list(ALGOS), choices=list(ALGOS))
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    out = args.out / args.env
    out.mkdir(parents=True, exist_ok=True)
    for name in args.algos:
        policy = train(args.env, name, args.seed, out)
        score = source_return(policy, args.env)
        print(f"{args.env} {name}: {ZOO[args.env, name][1]} steps, greedy return {score:.1f}", flush=True)


if __name__ == "__main__":
    main()
