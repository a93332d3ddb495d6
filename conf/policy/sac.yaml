# SB3 SAC trained on the original encoding with rl-baselines3-zoo's hyperparameters for env.id
# (conf/env/<env>.yaml, key `sac`; continuous actions), cached like policy=dqn.
_target_: gsrl.source.trained_sb3
algo: SAC
env_id: ${env.id}
cache_dir: ${cache_dir}
seed: 0
timesteps: ${env.sac.timesteps}
hyperparams: ${env.sac.hyperparams}
min_return: ${env.competent_return}   # below it: retrain with seed + 1,000,000 k (null: no check)
attempts: 5          # seeds tried (seed, seed + 1,000,000, …: no other policy.seed's) before the run stops with one line
