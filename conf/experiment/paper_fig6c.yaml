# @package _global_
# Figure 6c, the lookahead study: GSRL with the true dynamics as forward model (no model error),
# λ ∈ {1, 3, 6, 10}, 10 seeds each: `python launch.py -m experiment=paper_fig6c`.
defaults:
  - override /policy: dqn
  - override /forward_model: oracle
  - override /method: gsrl

steps: 20000
eval_every: 500

hydra:
  sweep:
    dir: multirun/${now:%Y-%m-%d}/paper_fig6c_${now:%H-%M-%S}
  sweeper:
    params:
      lookahead: 1,3,6,10
      seed: range(10)
