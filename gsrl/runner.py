"""What the pipeline drives: one :class:`Runner` per method (``conf/method/*.yaml``'s ``_target_``).

A method's runner is built from the run's config, the env spec, the source policy π and the
perturbation; the pipeline then owns the evaluation schedule, metrics, checkpoints and outputs, so
every method is evaluated and logged alike (one chart for all).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

import torch

from gsrl.evaluation import Actor, Evaluator
from gsrl.translator import Translator


class Runner(Protocol):
    """One method's training, as the pipeline's loop sees it."""

    name: str  # method name: W&B's job type, error messages
    label: str  # progress bar
    artifact: tuple[str, str]  # the saved model's file name and its W&B artifact name
    resumable: bool  # has state_dict/load_state_dict: checkpoints and resume=true
    declares: bool  # has a label-free confidence (label_free, declaration): stop=declared

    @property
    def env_steps(self) -> int: ...

    @property
    def episodes(self) -> int: ...

    def diagnostics(self) -> dict[str, Any]:
        """Summary entries of this method (f's errors, what its ``auto`` settings resolved to, …)."""
        ...

    def evaluate(self, evaluator: Evaluator) -> tuple[dict[str, Any], Actor]:
        """Metrics of the current model and the actor on o⁺ they were measured for."""
        ...

    def train(self, steps: int, after_step: Callable[[], bool]) -> None:
        """Train until ``steps`` env steps, calling ``after_step`` after each one; stop early when it
        returns True."""
        ...

    def label_free(self, steps: int) -> dict[str, Any]:
        """The label-free confidence's metrics at this evaluation ({} for a runner that does not declare)."""
        ...

    def declaration(self) -> dict[str, Any]:
        """The summary's label-free outcome (None values for a runner that does not declare)."""
        ...

    def save(self, path: Path) -> None: ...


class TranslatorRun:
    """The part of a runner that trains a translator in a step loop (``self.agent``)."""

    artifact = ("translator.pt", "translator")
    agent: Any  # a loop with step(), env_steps and episodes
    translator: Translator

    @property
    def env_steps(self) -> int:
        return self.agent.env_steps

    @property
    def episodes(self) -> int:
        return self.agent.episodes

    def train(self, steps: int, after_step: Callable[[], bool]) -> None:
        while self.agent.env_steps < steps:
            self.agent.step()
            if after_step():
                return

    def save(self, path: Path) -> None:
        torch.save(self.translator.state_dict(), path)


class Undeclared:
    """A runner without a label-free confidence: no declaration, and ``stop=declared`` is refused."""

    declares = False

    def label_free(self, steps: int) -> dict[str, Any]:
        return {}

    def declaration(self) -> dict[str, Any]:
        """The same summary keys as a declaring runner's, empty: this method declared nothing."""
        return {"declared_recovered": None, "declared_at": None, "ambiguity": None}
