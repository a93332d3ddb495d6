"""Run loggers: local files always (metrics.csv, summary.json); Weights & Biases optionally.

wandb trouble never changes a run's result: every wandb call is guarded and degrades to a warning.
"""

from __future__ import annotations

import csv
import math
import warnings
from pathlib import Path
from typing import Any

from gsrl.errors import ConfigError
from gsrl.files import atomic_write

WANDB_MODES = ("offline", "online", "disabled")


class MetricsCSV:
    """One row per evaluation, columns fixed by the first row (later new keys are appended)."""

    def __init__(self, path: Path):
        self.path = path
        self.rows: list[dict[str, Any]] = []

    def log(self, row: dict[str, Any]) -> None:
        self.rows.append(row)
        self._write()

    def restore(self, rows: list[dict[str, Any]]) -> None:
        """Continue a resumed run: its rows up to the checkpoint, and nothing logged after it."""
        self.rows = list(rows)
        self._write()

    def _write(self) -> None:
        keys = list(dict.fromkeys(k for r in self.rows for k in r))
        with atomic_write(self.path) as fh:
            writer = csv.DictWriter(fh, fieldnames=keys)
            writer.writeheader()
            writer.writerows(self.rows)


class NullLogger:
    """``logger=none``: nothing beyond the local files."""

    run_id: str | None = None  # kept in checkpoints, so that a resumed job continues its W&B run

    def start(
        self,
        config: dict[str, Any],
        output_dir: Path,
        name: str | None,
        group: str | None,
        run_id: str | None = None,
    ) -> None:
        pass

    def log(self, metrics: dict[str, Any], step: int) -> None:
        pass

    def log_image(self, key: str, path: Path, step: int) -> None:
        pass

    def log_artifact(self, path: Path, name: str, kind: str) -> None:
        pass

    def finish(self, summary: dict[str, Any], failed: bool) -> None:
        pass


class WandbLogger(NullLogger):
    """One wandb run per job (offline by default: no account needed; ``wandb sync`` later)."""

    def __init__(
        self,
        project: str = "gsrl",
        mode: str = "offline",
        entity: str | None = None,
        group: str | None = None,
        job_type: str | None = "gsrl",
        tags: list[str] | None = None,
    ):
        if mode not in WANDB_MODES:  # a typo is bad input, not W&B trouble: stop before any work
            raise ConfigError(f"logger.mode={mode!r} is invalid: allowed: {WANDB_MODES}")
        self.settings = dict(
            project=project,
            mode=mode,
            entity=entity,
            group=group,
            job_type=job_type,
            tags=list(tags or []),
        )
        self.run = None

    def _guard(self, what: str, fn, *args, **kwargs):
        if self.run is None and what != "init":
            return None
        try:
            return fn(*args, **kwargs)
        except Exception as exc:  # wandb must never break a run: warn and go on without it
            warnings.warn(f"wandb {what} failed, continuing with local files only: {exc}", stacklevel=3)
            if what == "init":
                self.run = None
            return None

    def start(
        self,
        config: dict[str, Any],
        output_dir: Path,
        name: str | None,
        group: str | None,
        run_id: str | None = None,
    ) -> None:
        """Start the job's W&B run, or continue run ``run_id`` (a resumed job: same id, resume="allow")."""
        import wandb

        settings = dict(self.settings)
        settings["group"] = settings["group"] or group
        self.run = self._guard(
            "init",
            wandb.init,
            config=config,
            dir=str(output_dir),
            name=name,
            id=run_id,
            resume="allow" if run_id else None,
            reinit="finish_previous",
            **settings,
        )
        self.run_id = self.run.id if self.run is not None else run_id

    def log(self, metrics: dict[str, Any], step: int) -> None:
        clean = {k: v for k, v in metrics.items() if not (isinstance(v, float) and math.isnan(v))}
        self._guard("log", self.run.log if self.run else None, clean, step=step)

    def log_image(self, key: str, path: Path, step: int) -> None:
        import wandb

        self._guard("log", lambda: self.run.log({key: wandb.Image(str(path))}, step=step))

    def log_artifact(self, path: Path, name: str, kind: str) -> None:
        import wandb

        def upload() -> None:
            artifact = wandb.Artifact(name, type=kind)
            artifact.add_file(str(path))
            self.run.log_artifact(artifact)

        self._guard("artifact", upload)

    def finish(self, summary: dict[str, Any], failed: bool) -> None:
        def close() -> None:
            for key, value in summary.items():
                if key != "config":
                    self.run.summary[key] = value
            self.run.finish(exit_code=1 if failed else 0)

        self._guard("finish", close)
        self.run = None
