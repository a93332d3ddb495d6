# SB3 DQN trained on the original encoding with rl-baselines3-zoo's hyperparameters for env.id
# (conf/env/<env>.yaml, key `dqn`), cached under ${cache_dir}/policy/<hash of this node>/model.zip.
_target_: gsrl.source.trained_dqn
env_id: ${env.id}
cache_dir: ${cache_dir}
seed: 0              # the pre-change policy is fixed across adaptation seeds (override: policy.seed=${seed})
timesteps: ${env.dqn.timesteps}
hyperparams: ${env.dqn.hyperparams}
min_return: ${env.competent_return}   # below it: retrain with seed + 1,000,000 k (null: no check)
attempts: 5          # seeds tried (seed, seed + 1,000,000, …: no other policy.seed's) before the run stops with one line (MountainCar's zoo DQN: competent on 12 of 23 seeds, AVX-512 EPYC)
