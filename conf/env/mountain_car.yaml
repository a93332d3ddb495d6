id: MountainCar-v0
full_state_init: true      # training env resets uniformly over the state space (paper, section 5)
max_episode_steps: null    # null: gymnasium's registered limit (200)
adaptation_episode_steps: null   # the env the loop trains in cuts its episodes here (null: max_episode_steps; CartPole: 50, Pendulum: 10)
competent_return: -130     # a source policy the framework trains must reach this: the zoo DQNs score -100 to -125 (not gymnasium's -110)
lookahead: 10              # λ here: the paper's
scale_free_delta: 0.02     # adaptation.scale_free_delta here: Huber δ of the scale-free loss (caps walls, clips)
scale_free_loss: true      # adaptation.scale_free_loss here: with a learned f too (auto: the oracle only), whose raw loss let μ contract
rank_input: true           # adaptation.rank_input here: μ reads (and half the members reconstruct) each channel's CDF
gradient_steps: 4          # adaptation.gradient_steps here: at 1-2, 10,000 steps leave a mixing or warped sensor's fit unfinished
circle_outputs: false      # adaptation.circle_outputs here: no angles
reflections: false         # adaptation.reflections here: no mirror-symmetric dynamics measured
max_grad_norm: null        # adaptation.max_grad_norm here: no clip (no runaway gradients measured)
switched_share: 0.5        # adaptation.switched_share here: half the sampled windows among those whose actions changed; the pushes are bang-bang, so most windows keep one action and cannot pin the phase along its flow (benchmarks/README.md, sessions 39, 43)
batch_size: 256            # adaptation.batch_size here: 64 windows of 4 pairs, 32 uniform beside 32 switched (at 64 and share 0.9: 2 uniform of 16, and the held-out exp_shear fit less precisely; benchmarks/README.md, session 43)
dqn:                       # policy=dqn: rl-baselines3-zoo's dqn.yml, MountainCar-v0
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
