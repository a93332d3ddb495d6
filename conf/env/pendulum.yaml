# Pendulum-v1: continuous torque in [-2, 2]. Its source policy is policy=sac (chosen here;
# policy=heuristic also works); policy=dqn has no hyperparameters here (env.dqn) and stops with an
# error naming that key.
defaults:
  - override /policy@_global_.policy: sac   # the group's absolute package
  - _self_

id: Pendulum-v1
full_state_init: true      # training env resets uniformly over θ ∈ [-π, π], θ̇ ∈ [-8, 8]
max_episode_steps: null    # null: gymnasium's registered limit (200)
adaptation_episode_steps: 10   # the env the loop trains in cuts its episodes here (null: max_episode_steps): 20× the resets, so its buffer covers the box, not mostly a balanced pendulum (at 50 the mixing sensors fit visited states only; benchmarks/README.md, session 37)
competent_return: -200     # a source policy the framework trains must reach this: no gymnasium threshold; the zoo's SAC scores about -100, one that never swings up -1,000 or below
lookahead: 10              # λ here: the paper's
scale_free_delta: 0.02     # adaptation.scale_free_delta here: Huber δ of the scale-free loss (caps walls, clips)
scale_free_loss: auto      # adaptation.scale_free_loss here: with the oracle only (with a learned f: not measured)
rank_input: false          # off: affine 0/3 with it, 1/3 without (agreements 0.54-0.78 against up to 0.96)
gradient_steps: 2          # adaptation.gradient_steps here: at 1 the held-out mixing sensors stall at errors 0.004-0.008 (0/8), at 2 half of them recover (benchmarks/README.md, session 36)
circle_outputs: false      # adaptation.circle_outputs here: off, as measured (10/10 without); not measured with the oracle
reflections: false         # adaptation.reflections here: no mirror-symmetric dynamics measured
max_grad_norm: null        # adaptation.max_grad_norm here: no clip (no runaway gradients measured)
switched_share: 0.0        # adaptation.switched_share here: uniform windows (torques change at most steps; no flow shift hides; not measured)
batch_size: 64             # adaptation.batch_size here: 16 windows of 4 pairs (not measured at 256)
sac:                       # policy=sac: rl-baselines3-zoo's sac.yml, Pendulum-v1
  timesteps: 20000
  hyperparams:
    learning_rate: 0.001
