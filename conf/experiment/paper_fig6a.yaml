# @package _global_
# Figure 6a: GSRL (λ = 10, learned forward model, DQN source policy) against retraining a DQN from
# scratch, 10 seeds each, both on the same env-step budget: `python launch.py -m experiment=paper_fig6a`,
# then `python -m gsrl.report <the sweep dir>`.
defaults:
  - override /policy: dqn
  - override /forward_model: learned
  - override /method: gsrl   # swept below

lookahead: 10
steps: 50000       # the paper's GSRL converges after ≈ 300 episodes; retraining needs more
eval_every: 1000

hydra:
  sweep:
    dir: multirun/${now:%Y-%m-%d}/paper_fig6a_${now:%H-%M-%S}   # its name is the W&B group
  sweeper:
    params:
      method: gsrl,retrain
      seed: range(10)
