# One W&B run per job; offline by default (no account needed; `wandb sync` the run dir later).
_target_: gsrl.loggers.WandbLogger
project: gsrl
mode: offline     # offline | online | disabled
entity: null
group: null       # null: the sweep directory's name in multirun, none otherwise
job_type: ${method.name}   # gsrl | retrain: W&B tells the methods apart
tags: []
