id: Acrobot-v1
full_state_init: true      # training env resets uniformly over the state box of gsrl.envs (see README)
max_episode_steps: null    # null: gymnasium's registered limit (500)
adaptation_episode_steps: null   # the env the loop trains in cuts its episodes here (null: max_episode_steps; CartPole: 50, Pendulum: 10)
competent_return: -100     # a source policy the framework trains must reach this: gymnasium's spec.reward_threshold
lookahead: 3               # λ here: f's rollouts grow errors ×128 (p99) by 3 steps and ×2,325 by 10; at 10 μ inflated its velocities (with the oracle: conf/env_forward_model/acrobot_oracle.yaml)
scale_free_delta: 0.02     # adaptation.scale_free_delta here: Huber δ of the scale-free loss (caps walls, clips)
scale_free_loss: auto      # adaptation.scale_free_loss here: with the oracle only (with a learned f: not measured)
rank_input: false          # off, as on Pendulum (cos/sin channels); not measured in the loop here
gradient_steps: 2          # adaptation.gradient_steps here: with the learned f, two updates per env step fit the held-out mixing sensors further (benchmarks/README.md, session 37); the oracle keeps 1
circle_outputs: true       # adaptation.circle_outputs here: μ's (cos, sin) pairs on the unit circle (without: μ inflated them, f being bounded)
reflections: false         # adaptation.reflections here (on with the oracle: conf/env_forward_model/acrobot_oracle.yaml)
max_grad_norm: null        # adaptation.max_grad_norm here (1.0 with the oracle: conf/env_forward_model/acrobot_oracle.yaml)
switched_share: 0.0        # adaptation.switched_share here: uniform windows (no flow shift hides: identifiability/hidden_flow_shift 0; not measured)
batch_size: 64             # adaptation.batch_size here: 16 windows of 4 pairs (not measured at 256)
dqn:                       # policy=dqn: rl-baselines3-zoo's dqn.yml, Acrobot-v1
  timesteps: 100000
  hyperparams:
    learning_rate: 0.00063
    batch_size: 128
    buffer_size: 50000
    learning_starts: 0
    gamma: 0.99
    target_update_interval: 250
    train_freq: 4
    gradient_steps: -1
    exploration_fraction: 0.12
    exploration_final_eps: 0.1
    policy_kwargs:
      net_arch: [256, 256]
