"""Launch GSRL experiments: ``python launch.py [overrides]`` or ``python launch.py -m a=1,2``."""

from __future__ import annotations

import logging
import os
import sys

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig
from omegaconf.errors import OmegaConfBaseException

from gsrl.config import register_configs
from gsrl.errors import ConfigError
from gsrl.pipeline import run
from gsrl.report import print_summary

register_configs()
log = logging.getLogger("gsrl")
# When a joblib sweep stops on a bad value, loky's resource tracker (a process of its own, which
# inherits this) cleans up the semaphores of the workers it stopped and warns about each; the
# warnings would follow the one-line error. Only messages starting "resource_tracker" are muted.
os.environ.setdefault("PYTHONWARNINGS", "ignore:resource_tracker:UserWarning")


def config_error_line(exc: Exception) -> str:
    """One line naming the key for a ConfigError or an OmegaConf error (missing or mistyped value)."""
    if isinstance(exc, ConfigError):
        return str(exc)
    full_key = getattr(exc, "full_key", None)
    msg = str(getattr(exc, "msg", None) or exc).strip().splitlines()[0]
    if full_key and full_key not in msg:
        msg = f"{full_key}: {msg}"
    if type(exc).__name__ == "MissingMandatoryValue" and full_key:
        msg = f"{msg} (set it on the command line: {full_key}=...)"
    return msg


@hydra.main(version_base="1.3", config_path="conf", config_name="config")
def main(cfg: DictConfig) -> float | None:
    """Run one job; return the scalar a sweeper maximises (``objective``), None if a sweep's job failed."""
    try:
        summary = run(cfg)
    except (ConfigError, OmegaConfBaseException) as exc:
        if os.environ.get("HYDRA_FULL_ERROR") == "1":
            raise
        print(f"gsrl: error: {config_error_line(exc)}", file=sys.stderr)
        sys.exit(2)
    except Exception:  # RunFailed, or a crash while building (training the policy, …)
        # A runtime failure must not cost the sweep's other jobs: log it here (the job's launch.log),
        # let the sweep go on; its summary.json says "failed" and FailedJobsCheck exits 1 at the end.
        if HydraConfig.get().mode != RunMode.MULTIRUN:
            raise
        log.exception("job failed; the sweep goes on")
        return None
    print_summary(summary)
    return summary["objective"]


if __name__ == "__main__":
    main()
