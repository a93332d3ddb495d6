# Slurm through submitit, one array job per sweep: `python launch.py -m hydra/launcher=slurm ...`,
# plus `hydra.launcher.partition=<yours>` (and `hydra.launcher.account=...`) where the cluster needs it.
# Every job is single-threaded (threads=1) and small: one CPU and 4 GB fit the default learned model.
defaults:
  - submitit_slurm   # the plugin's schema (hydra-submitit-launcher); the keys below override it

timeout_min: 120       # 10,000 GSRL steps take ~3 min (learned f); retraining 120,000 steps ~7 min
cpus_per_task: 1
mem_gb: 4
nodes: 1
tasks_per_node: 1
partition: null        # the cluster's default partition
array_parallelism: 64  # jobs of the sweep running at once
# Preempted jobs are requeued by submitit and run again in the same output dir: from the start (a run
# is seeded, so it is the same run) or, with resume=true and a fixed hydra.sweep.dir, from their last
# checkpoint (README, "Faults, resume and determinism"); timeouts are not retried: raise timeout_min.
max_num_timeout: 0
signal_delay_s: 120
