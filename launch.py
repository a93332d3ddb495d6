"""Launch GSRL experiments: ``python launch.py [overrides]`` or ``python launch.py -m a=1,2``."""

from __future__ import annotations

import sys

import hydra
from omegaconf import DictConfig

from gsrl.config import ConfigError, register_configs
from gsrl.pipeline import run
from gsrl.report import print_summary

register_configs()


@hydra.main(version_base="1.3", config_path="conf", config_name="config")
def main(cfg: DictConfig) -> float:
    """Run one job and return the scalar a sweeper maximises (mean eval return over the run)."""
    try:
        summary = run(cfg)
    except ConfigError as exc:
        print(f"gsrl: error: {exc}", file=sys.stderr)
        sys.exit(2)
    print_summary(summary)
    return summary["objective"]


if __name__ == "__main__":
    main()
