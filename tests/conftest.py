"""Shared fixtures: Hydra composition of the real conf/ tree, isolated cache and output dirs."""

from __future__ import annotations

import atexit
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

# Before gsrl (and so matplotlib) is imported: keep matplotlib's font cache out of ~/.cache too.
if "MPLCONFIGDIR" not in os.environ:
    os.environ["MPLCONFIGDIR"] = tempfile.mkdtemp(prefix="gsrl-tests-mpl-")
    atexit.register(shutil.rmtree, os.environ["MPLCONFIGDIR"], ignore_errors=True)

import pytest  # noqa: E402
import torch  # noqa: E402
from hydra import compose, initialize_config_dir  # noqa: E402
from omegaconf import DictConfig  # noqa: E402

from gsrl.config import register_configs  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
CONF = REPO / "conf"
TESTS = Path(__file__).resolve().parent

# One torch thread, as every job runs (conf: threads=1): tiny nets, and no oversubscription on CI.
torch.set_num_threads(1)


def isolated_env(root: Path) -> dict[str, str]:
    """Variables that keep gsrl, W&B and matplotlib caches under ``root``, W&B offline and quiet."""
    return {
        "GSRL_CACHE_DIR": str(root / "gsrl-cache"),  # the config's default cache_dir
        "WANDB_MODE": "offline",
        "WANDB_SILENT": "true",
        "WANDB_CACHE_DIR": str(root / "wandb-cache"),  # wandb-core's debug logs go here
        "WANDB_CONFIG_DIR": str(root / "wandb-config"),
        "WANDB_DATA_DIR": str(root / "wandb-data"),
        "XDG_CACHE_HOME": str(root / "xdg-cache"),
        "MPLBACKEND": "Agg",
    }


@pytest.fixture(autouse=True)
def _isolated_env(tmp_path_factory, monkeypatch):
    """Never touch the user's ~/.cache (or W&B's servers) from any test."""
    for key, value in isolated_env(tmp_path_factory.mktemp("env")).items():
        monkeypatch.setenv(key, value)


@pytest.fixture
def compose_cfg(tmp_path):
    """compose_cfg(*overrides) -> the config launch.py would build, cache_dir under tmp_path."""
    register_configs()

    def _compose(*overrides: str, cache: bool = True) -> DictConfig:
        extra = [f"cache_dir={tmp_path / 'cache'}"] if cache else []
        with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
            return compose(config_name="config", overrides=[*extra, *overrides])

    return _compose


@pytest.fixture
def launch(tmp_path):
    """launch(*args) runs ``python launch.py *args`` in a subprocess, isolated environment."""
    env = {**os.environ, **isolated_env(tmp_path / "env"), "TQDM_DISABLE": "1"}
    env["PYTHONPATH"] = os.pathsep.join(p for p in [str(TESTS), env.get("PYTHONPATH", "")] if p)
    env.pop("HYDRA_FULL_ERROR", None)

    def _launch(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
        return subprocess.run(
            [sys.executable, str(REPO / "launch.py"), *args],
            cwd=tmp_path,
            env=env,
            capture_output=True,
            text=True,
            timeout=timeout,
        )

    return _launch
