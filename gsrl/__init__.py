"""gsrl: Greedy State Representation Learning, self-supervised policy adaptation after a sensor change."""

from gsrl.pipeline import run

__all__ = ["run"]
