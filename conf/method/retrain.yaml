# The paper's baseline: train a new SB3 DQN from scratch on the *perturbed* observations o⁺,
# for `steps` env steps seeded with `seed`, evaluated and logged like GSRL (one chart for both).
# The training env uses env.full_state_init like GSRL's adaptation env; evaluation keeps the original
# initialisation. Ignores adaptation, forward_model, lookahead and beta. Exploration decays over
# exploration_fraction × steps (a fraction of this run's budget, as in SB3).
name: retrain
# rl-baselines3-zoo's MountainCar-v0 DQN hyperparameters, the same as conf/policy/dqn.yaml's.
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
