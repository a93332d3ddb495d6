id: CartPole-v1
full_state_init: true      # training env resets uniformly over the state box of gsrl.envs (see README)
max_episode_steps: null    # null: gymnasium's registered limit (500)
adaptation_episode_steps: 50   # the env the loop trains in cuts its episodes here (null: max_episode_steps): 10× the resets, so μ sees the box's states, not mostly a balanced pole
competent_return: 475     # a source policy the framework trains must reach this: gymnasium's spec.reward_threshold
lookahead: 10              # λ here: the paper's
scale_free_delta: 1000.0   # quadratic: no walls or clips to cap; the pole's large residuals are the signal
scale_free_loss: auto      # adaptation.scale_free_loss here: with the oracle only (learned f, affine: 10/10 on either loss, 2026-12-24)
rank_input: true           # on since 2026-12-20: the termination term pins the cart's offset, which the CDF features once moved
gradient_steps: 1          # adaptation.gradient_steps here (not measured at 2)
circle_outputs: false      # adaptation.circle_outputs here: no angles (θ itself is a channel)
reflections: false         # adaptation.reflections here: no mirror-symmetric dynamics measured
max_grad_norm: null        # adaptation.max_grad_norm here: no clip (no runaway gradients measured)
switched_share: 0.0        # adaptation.switched_share here: uniform windows (no flow shift hides: identifiability/hidden_flow_shift 0; not measured)
batch_size: 64             # adaptation.batch_size here: 16 windows of 4 pairs (not measured at 256)
dqn:                       # policy=dqn: rl-baselines3-zoo's dqn.yml, CartPole-v1
  timesteps: 50000
  hyperparams:
    learning_rate: 0.0023
    batch_size: 64
    buffer_size: 100000
    learning_starts: 1000
    gamma: 0.99
    target_update_interval: 10
    train_freq: 256
    gradient_steps: 128
    exploration_fraction: 0.16
    exploration_final_eps: 0.04
    policy_kwargs:
      net_arch: [256, 256]
