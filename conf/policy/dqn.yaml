# SB3 DQN trained on the original encoding with rl-baselines3-zoo's hyperparameters for env.id
# (conf/env/<env>.yaml, key `dqn`), cached under ${cache_dir}/policy/<hash of this node>/model.zip.
_target_: gsrl.policies.trained_dqn
env_id: ${env.id}
cache_dir: ${cache_dir}
seed: 0              # the pre-change policy is fixed across adaptation seeds (override: policy.seed=${seed})
timesteps: ${env.dqn.timesteps}
hyperparams: ${env.dqn.hyperparams}
