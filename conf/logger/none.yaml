# Local files only (metrics.csv, summary.json in the job's output dir).
_target_: gsrl.loggers.NullLogger
