# SB3 SAC trained on the original encoding with rl-baselines3-zoo's hyperparameters for env.id
# (conf/env/<env>.yaml, key `sac`; continuous actions), cached like policy=dqn.
_target_: gsrl.policies.trained_sb3
algo: SAC
env_id: ${env.id}
cache_dir: ${cache_dir}
seed: 0
timesteps: ${env.sac.timesteps}
hyperparams: ${env.sac.hyperparams}
