"""Shared fixtures: Hydra composition of the real conf/ tree, isolated cache and output dirs."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import DictConfig

from gsrl.config import register_configs

REPO = Path(__file__).resolve().parents[1]
CONF = REPO / "conf"
TESTS = Path(__file__).resolve().parent

# Cheap defaults for anything that runs the pipeline: no training, no network, small evaluations.
FAST = [
    "policy=heuristic",
    "forward_model=oracle",
    "logger=none",
    "eval.episodes=2",
    "eval.grid=11",
    "eval.policy_maps=1",
]


@pytest.fixture(autouse=True)
def _isolated_cache(tmp_path_factory, monkeypatch):
    """Never touch ~/.cache: the config's default cache_dir reads GSRL_CACHE_DIR."""
    cache = tmp_path_factory.mktemp("gsrl-cache-default")
    monkeypatch.setenv("GSRL_CACHE_DIR", str(cache))
    monkeypatch.setenv("WANDB_SILENT", "true")
    monkeypatch.setenv("WANDB_MODE", "offline")


@pytest.fixture
def compose_cfg(tmp_path):
    """compose_cfg(*overrides) -> the config launch.py would build, with cache_dir under tmp_path."""
    register_configs()

    def _compose(*overrides: str, cache: bool = True) -> DictConfig:
        extra = [f"cache_dir={tmp_path / 'cache'}"] if cache else []
        with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
            return compose(config_name="config", overrides=[*extra, *overrides])

    return _compose


def subprocess_env(tmp_path: Path) -> dict[str, str]:
    """Environment for launch.py subprocesses: isolated cache, silent offline wandb, test fns importable."""
    env = dict(os.environ)
    env.update(
        GSRL_CACHE_DIR=str(tmp_path / "cache-env"),
        WANDB_SILENT="true",
        WANDB_MODE="offline",
        PYTHONPATH=os.pathsep.join([str(TESTS), env.get("PYTHONPATH", "")]),
        HYDRA_FULL_ERROR="0",
    )
    return env


def launch_cmd(*args: str) -> list[str]:
    return [sys.executable, str(REPO / "launch.py"), *args]
