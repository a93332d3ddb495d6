"""Shared fixtures: Hydra composition of the real conf/ tree, isolated cache and output dirs."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import DictConfig

from gsrl.config import register_configs

REPO = Path(__file__).resolve().parents[1]
CONF = REPO / "conf"
TESTS = Path(__file__).resolve().parent


@pytest.fixture(autouse=True)
def _isolated_cache(tmp_path_factory, monkeypatch):
    """Never touch ~/.cache: the config's default cache_dir reads GSRL_CACHE_DIR."""
    cache = tmp_path_factory.mktemp("gsrl-cache-default")
    monkeypatch.setenv("GSRL_CACHE_DIR", str(cache))
    monkeypatch.setenv("WANDB_SILENT", "true")
    monkeypatch.setenv("WANDB_MODE", "offline")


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
    env = dict(os.environ)
    env.update(
        GSRL_CACHE_DIR=str(tmp_path / "cache-env"),
        WANDB_SILENT="true",
        WANDB_MODE="offline",
        MPLBACKEND="Agg",
        TQDM_DISABLE="1",
        PYTHONPATH=os.pathsep.join(p for p in [str(TESTS), env.get("PYTHONPATH", "")] if p),
    )
    env.pop("HYDRA_FULL_ERROR", None)

    def _launch(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, str(REPO / "launch.py"), *args], cwd=tmp_path,
                              env=env, capture_output=True, text=True, timeout=timeout)

    return _launch
