# SB3 DQN trained on the original encoding with rl-baselines3-zoo's MountainCar-v0 hyperparameters,
# cached under ${cache_dir}/policy/<hash of this node>/model.zip.
_target_: gsrl.policies.trained_dqn
env_id: ${env.id}
cache_dir: ${cache_dir}
seed: 0              # the pre-change policy is fixed across adaptation seeds (override: policy.seed=${seed})
timesteps: 120000
hyperparams:
  learning_rate: 0.004
  batch_size: 128
  buffer_size: 10000
  learning_starts: 1000
  gamma: 0.98
  target_update_interval: 600
  train_freq: 16
  gradient_steps: 8
  exploration_fraction: 0.2
  exploration_final_eps: 0.07
  policy_kwargs:
    net_arch: [256, 256]
