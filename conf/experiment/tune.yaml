# @package _global_
# Tune λ, β and the translator's learning rate with Optuna (TPE sampler), maximising `objective`
# (summary.json: the mean evaluation return over the run): `python launch.py -m experiment=tune`.
# The best trial is written to the sweep dir's optimization_results.yaml.
defaults:
  - override /hydra/sweeper: optuna   # hydra-optuna-sweeper

hydra:
  sweep:
    dir: multirun/${now:%Y-%m-%d}/tune_${now:%H-%M-%S}
  sweeper:
    direction: maximize
    study_name: gsrl_tune
    n_trials: 30
    n_jobs: 2          # trials per batch: run in parallel with hydra/launcher=joblib
    max_failure_rate: 1.0   # a failed trial is marked failed; the study goes on (README, Failed jobs)
    sampler:
      seed: 0
    params:
      lookahead: int(interval(1, 10))         # integers 1..10
      beta: interval(0.0, 3.0)
      adaptation.lr: tag(log, interval(0.0003, 0.01))
