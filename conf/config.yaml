# GSRL: re-use a trained policy after its observation encoding changes.
# Groups mirror the modules of the `gsrl` package; see README.md for every option.
defaults:
  - gsrl_schema
  - policy: dqn          # listed before env: an env may choose its own source policy (pendulum: sac)
  - env: mountain_car
  - perturbation: swap_scale
  - forward_model: learned
  - adaptation: robust
  - logger: wandb
  - method: gsrl
  - optional env_forward_model: ${env}_${forward_model}   # an env's values for one f (acrobot_oracle)
  - _self_
  - experiment: null   # a preset of conf/experiment/ (paper figures, tuning), over everything above

seed: 0            # seeds the adaptation run (translator init, exploration, env resets, sampling)
lookahead: ${env.lookahead}   # λ: forward-model steps per target (appendix A); each env's own (10; Acrobot 3, with the oracle 1)
beta: 1.0          # β: weight of the decoder's reconstruction loss (equation 9)
steps: 10000       # adaptation budget in real env steps
eval_every: 500    # env steps between evaluations
threads: 1         # torch threads per job (1 is fastest for these small nets, and safe in sweeps)
cache_dir: ${oc.env:GSRL_CACHE_DIR,"~/.cache/gsrl"}   # trained source policies and forward models
checkpoint_every: 2000   # env steps between checkpoints in the output dir (0: none); method=gsrl only
resume: false      # true: continue the interrupted job in hydra.run.dir from its checkpoint
stop: budget       # budget: all `steps` | declared: stop at the first evaluation the label-free declaration holds

eval:
  episodes: 10            # fixed-seed episodes on the eval env (original initialisation, greedy)
  seed: 10000             # episode i uses seed eval.seed + i
  grid: 41                # grid × grid true states for agreement, gt error and policy maps
  return_tolerance: 0.05  # recovered: return within 5 % of the source policy's ...
  agreement_threshold: 0.95  # ... and agreement >= 95 % on the grid ...
  kappa_threshold: 0.9       # ... and Cohen's κ >= 0.9 on it (0 for a constant policy: agreement by chance does not count)
  policy_maps: 4          # policy-map checkpoints besides step 0, evenly spaced evaluations ...
  map_steps: null         # ... or these env steps (also evaluated), e.g. [0,5000,10000] (figure 7)
  action_tolerance: 0.2   # continuous actions agree when every entry differs by less (Pendulum: 5 % of [-2, 2])

hydra:
  run:   # microseconds too: two runs started in the same second must not share (and overwrite) a dir
    dir: outputs/${now:%Y-%m-%d}/${now:%H-%M-%S-%f}
  sweep:
    dir: multirun/${now:%Y-%m-%d}/${now:%H-%M-%S-%f}
  job:
    chdir: false
    config:
      override_dirname:   # a job's W&B run name: its overrides, minus keys that do not change results
        exclude_keys: [cache_dir, threads, logger.mode, resume, checkpoint_every]
