"""A run's record as it happens: evaluations into metrics.csv and the logger, recovery steps, policy
maps, checkpoints, and the summary they add up to. Shared by every method (gsrl.pipeline)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from omegaconf import DictConfig

from gsrl.checkpoint import CHECKPOINT, global_rng_state, save_atomic
from gsrl.evaluation import Evaluator
from gsrl.loggers import MetricsCSV
from gsrl.plots import save_policy_maps
from gsrl.runner import Runner
from gsrl.specs import EnvSpec

RECOVERY_KEYS = ("steps_to_recovery", "episodes_to_recovery", "steps_to_return")  # set once, by evaluate()


def checkpoint_steps(steps: int, eval_every: int, maps: int, explicit: list[int] | None = None) -> set[int]:
    """Steps with a policy map: ``explicit`` ones (figure 7), else step 0 and ``maps`` evenly spaced evals."""
    if explicit is not None:
        return set(explicit)
    evals = np.array(sorted(set(range(0, steps, eval_every)) | {steps}))
    wanted = np.linspace(0, steps, maps + 1)
    return {int(evals[np.abs(evals - w).argmin()]) for w in wanted}


class Recording:
    """The evaluations of one run and what follows from them."""

    def __init__(self, cfg: DictConfig, out: Path, spec: EnvSpec, evaluator: Evaluator, diagnostics: dict):
        self.out, self.spec, self.evaluator = out, spec, evaluator
        self.steps, self.eval_every, self.criterion, self.stop = cfg.steps, cfg.eval_every, cfg.eval, cfg.stop
        self.map_steps = checkpoint_steps(
            cfg.steps, cfg.eval_every, cfg.eval.policy_maps, cfg.eval.get("map_steps")
        )
        self.metrics = MetricsCSV(out / "metrics.csv")
        self.maps: list[tuple[str, np.ndarray]] = [("source policy", evaluator.grid_actions)]
        self.returns: list[float] = []
        self.last: dict[str, Any] = {}
        self.summary: dict[str, Any] = {
            "source_return": evaluator.source_return,
            "source_return_std": evaluator.source_return_std,
            **dict.fromkeys(RECOVERY_KEYS),  # steps_to_return: the return criterion alone (retrain's too)
            "torch_threads": torch.get_num_threads(),  # as applied in this worker (``threads``)
            **diagnostics,
        }
        self.adapt_started = time.perf_counter()  # the wall-time column counts from here

    def stops(self) -> bool:
        """``stop=declared``: the last evaluation declared the run recovered (label-free), so stop."""
        return self.stop == "declared" and bool(self.last.get("label_free/declared"))

    def due(self, steps: int) -> bool:
        """Whether this env step has an evaluation: every ``eval_every``, the last, the map steps."""
        return steps % self.eval_every == 0 or steps == self.steps or steps in self.map_steps

    def evaluate(self, runner: Runner, logger: Any) -> dict[str, Any]:
        """One evaluation row: metrics.csv, the logger, recovery steps and (if due) a policy map."""
        steps = runner.env_steps
        metrics, actor = runner.evaluate(self.evaluator)
        row = {
            "env_steps": steps,
            "episodes": runner.episodes,
            **metrics,
            **runner.label_free(steps),
            "time/adaptation_s": time.perf_counter() - self.adapt_started,
        }
        row["eval/recovered"] = self.recovered(row, True)
        self._note_recovery(row, steps, runner.episodes)
        self.returns.append(row["eval/return"])
        self.metrics.log(row)
        logger.log({k: v for k, v in row.items() if k != "env_steps"}, step=steps)
        if steps in self.map_steps:
            self.maps.append((f"after {steps} steps", self.evaluator.grid_actor_actions(actor)))
            path = self.out / f"policy_map_{steps:07d}.png"
            image = save_policy_maps(
                path, self.spec, self.evaluator.grid_states, [self.maps[0], self.maps[-1]]
            )
            logger.log_image("eval/policy_map", image, step=steps)
        self.last = row
        return row

    def recovered(self, row: dict[str, Any], agreement: bool) -> bool:
        """The recovery criterion (``eval.*``), or with ``agreement`` false its return part alone."""
        c = self.criterion
        if not agreement:
            return self.evaluator.recovered(row, c.return_tolerance, 0.0)
        return self.evaluator.recovered(row, c.return_tolerance, c.agreement_threshold, c.kappa_threshold)

    def _note_recovery(self, row: dict[str, Any], steps: int, episodes: int) -> None:
        """The first steps at which the criterion (and the return criterion alone) held."""
        if self.summary["steps_to_return"] is None and self.recovered(row, False):
            self.summary["steps_to_return"] = steps
        if row["eval/recovered"] and self.summary["steps_to_recovery"] is None:
            self.summary["steps_to_recovery"] = steps
            self.summary["episodes_to_recovery"] = episodes

    def save_checkpoint(self, runner: Runner, config: dict, wandb_id: str | None, wall_s: float) -> None:
        """Everything needed to continue from this env step (gsrl.checkpoint), written atomically."""
        state = {
            "config": config,
            "runner": runner.state_dict(),
            "rng": global_rng_state(),
            "recovery": {k: self.summary[k] for k in RECOVERY_KEYS},
            "returns": self.returns,
            "maps": self.maps,
            "last": self.last,
            "rows": self.metrics.rows,
            "wall_s": wall_s,
            "adapt_s": time.perf_counter() - self.adapt_started,
            "wandb_id": wandb_id,
        }
        save_atomic(self.out / CHECKPOINT, state)

    def restore(self, saved: dict[str, Any]) -> None:
        """Continue a checkpoint's record: its rows, recovery steps, maps and clocks."""
        self.summary.update(saved["recovery"])
        self.returns, self.maps, self.last = saved["returns"], saved["maps"], saved["last"]
        self.metrics.restore(saved["rows"])
        self.adapt_started -= saved["adapt_s"]

    def final_summary(self, runner: Runner, status: str, config: dict, wall_s: float) -> dict[str, Any]:
        """The summary of a run that ended (finished, diverged or failed) after its last evaluation."""
        adapt_s = time.perf_counter() - self.adapt_started
        last, returns = self.last, self.returns
        self.summary.update(
            status=status,
            final_return=last.get("eval/return"),
            final_agreement=last.get("eval/agreement"),
            final_balanced_agreement=last.get("eval/balanced_agreement"),
            final_kappa=last.get("eval/kappa"),
            final_gt_error=last.get("translator/gt_error"),
            recovered_at_end=bool(last.get("eval/recovered", False)),
            **runner.declaration(),
            auc_return=float(np.mean(returns)) if returns else None,
            objective=float(np.mean(returns)) if returns else None,
            env_steps=runner.env_steps,
            episodes=runner.episodes,
            wall_s=wall_s,
            env_steps_per_s=runner.env_steps / adapt_s if adapt_s > 0 else None,
            output_dir=str(self.out),
            config=config,
        )
        return self.summary

    def save_policy_maps(self) -> None:
        """Every policy map of the run in one figure and one .npz (figure 7)."""
        if len(self.maps) > 1:
            states = self.evaluator.grid_states
            np.savez(self.out / "policy_maps.npz", states=states, **{title: a for title, a in self.maps})
            save_policy_maps(self.out / "policy_maps.png", self.spec, states, self.maps)
