# The paper's baseline: train a new SB3 DQN from scratch on the *perturbed* observations o⁺,
# for `steps` env steps seeded with `seed`, evaluated and logged like GSRL (one chart for both).
# The training env uses env.full_state_init like GSRL's adaptation env; evaluation keeps the original
# initialisation. Ignores adaptation, forward_model, lookahead and beta. Exploration decays over
# exploration_fraction × steps (a fraction of this run's budget, as in SB3).
_target_: gsrl.retrain.Retrain
_partial_: true
_convert_: all
name: retrain
hyperparams:   # the env's rl-baselines3-zoo DQN values (conf/env/*.yaml, env.dqn), as policy=dqn's;
  # one interpolation per key, so that method.hyperparams.learning_starts=100 overrides just that key
  learning_rate: ${env.dqn.hyperparams.learning_rate}
  batch_size: ${env.dqn.hyperparams.batch_size}
  buffer_size: ${env.dqn.hyperparams.buffer_size}
  learning_starts: ${env.dqn.hyperparams.learning_starts}
  gamma: ${env.dqn.hyperparams.gamma}
  target_update_interval: ${env.dqn.hyperparams.target_update_interval}
  train_freq: ${env.dqn.hyperparams.train_freq}
  gradient_steps: ${env.dqn.hyperparams.gradient_steps}
  exploration_fraction: ${env.dqn.hyperparams.exploration_fraction}
  exploration_final_eps: ${env.dqn.hyperparams.exploration_final_eps}
  policy_kwargs: ${env.dqn.hyperparams.policy_kwargs}
