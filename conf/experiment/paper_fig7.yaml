# @package _global_
# Figure 7: the translated policy π(μ(g⁺(s))) over the true state grid at 0, 5k, 10k, 25k and 40k
# steps, next to the source policy's map (policy_maps.png in the output dir):
# `python launch.py experiment=paper_fig7` (one run; add `-m seed=0,1,2` for more).
defaults:
  - override /policy: dqn
  - override /forward_model: learned
  - override /method: gsrl

lookahead: 10
steps: 40000
eval_every: 1000
eval:
  map_steps: [0, 5000, 10000, 25000, 40000]

hydra:
  sweep:
    dir: multirun/${now:%Y-%m-%d}/paper_fig7_${now:%H-%M-%S}
