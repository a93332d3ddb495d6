"""Checkpoints of an adaptation run, so that a killed job resumes to the same numbers (``resume=true``).

A checkpoint is one file, ``checkpoint.pt`` in the job's output dir: the loop's state (translators,
target copy, optimiser, window buffer, pending windows, member selection, counters, its numpy RNG),
the training env's hidden state and RNGs, the global python/numpy/torch RNGs and the pipeline's
bookkeeping (metrics rows, recovery steps, policy maps, the W&B run id). It is written to a temporary
file and renamed into place, so a kill mid-write leaves the previous checkpoint intact. The evaluator
needs no state: its episodes are reset with fixed seeds.
"""

from __future__ import annotations

import json
import random
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from gsrl.errors import ConfigError
from gsrl.files import atomic_write
from gsrl.specs import EnvSpec

CHECKPOINT = "checkpoint.pt"
# Keys a resumed job may change: they do not enter the run's numbers (cache_dir also where interpolated).
RESUMABLE_CHANGES = ("resume", "checkpoint_every", "threads", "cache_dir", "logger")
FINAL_STATUSES = ("finished", "diverged")


def save_atomic(path: Path, state: dict[str, Any]) -> None:
    """Write the checkpoint atomically: a kill mid-write leaves the previous checkpoint intact."""
    with atomic_write(path, binary=True) as fh:
        torch.save(state, fh)


def load(path: Path) -> dict[str, Any]:
    """A checkpoint this code wrote (numpy arrays inside: a pickle, so load only your own)."""
    return torch.load(path, weights_only=False)


def global_rng_state() -> dict[str, Any]:
    """The python, numpy and torch global generators (restarts and library code draw from them)."""
    return {"python": random.getstate(), "numpy": np.random.get_state(), "torch": torch.get_rng_state()}


def set_global_rng_state(state: dict[str, Any]) -> None:
    """Put the global generators back where a checkpoint found them."""
    random.setstate(state["python"])
    np.random.set_state(state["numpy"])
    torch.set_rng_state(state["torch"])


def _layers(env: gym.Env) -> list[gym.Env]:
    """The wrapper chain, outermost first, down to the unwrapped env."""
    layers = [env]
    while isinstance(layers[-1], gym.Wrapper):
        layers.append(layers[-1].env)
    return layers


def env_state(env: gym.Env, spec: EnvSpec) -> dict[str, Any]:
    """What a gymnasium env carries between steps: hidden state, its RNGs and TimeLimit's counters."""
    base = env.unwrapped
    return {
        "state": spec.get_state(env).copy(),
        "np_random": base.np_random.bit_generator.state,
        "action_space": env.action_space.np_random.bit_generator.state,
        "elapsed_steps": [getattr(layer, "_elapsed_steps", None) for layer in _layers(env)],
        "noise_rng": [  # sensor noise of perturbation wrappers: its own stream, not the env's
            layer.noise_rng.bit_generator.state if hasattr(layer, "noise_rng") else None
            for layer in _layers(env)
        ],
    }


def load_env_state(env: gym.Env, spec: EnvSpec, state: dict[str, Any]) -> None:
    """Restore :func:`env_state` into an env built from the same config and reset once."""
    spec.set_state(env, state["state"])
    env.unwrapped.np_random.bit_generator.state = state["np_random"]
    env.action_space.np_random.bit_generator.state = state["action_space"]
    for layer, steps, noise in zip(_layers(env), state["elapsed_steps"], state["noise_rng"], strict=True):
        if steps is not None:
            layer._elapsed_steps = steps
        if noise is not None:
            layer.noise_rng.bit_generator.state = noise


def _flatten(node: Any, prefix: str = "") -> dict[str, Any]:
    if not isinstance(node, dict):
        return {prefix: node}
    flat: dict[str, Any] = {}
    for key, value in node.items():
        flat.update(_flatten(value, f"{prefix}.{key}" if prefix else str(key)))
    return flat


def check_same_config(saved: dict[str, Any], current: dict[str, Any], source: Path) -> None:
    """A resumed job must run the interrupted job's config; one line names every changed key."""
    free = lambda key: key.split(".")[0] in RESUMABLE_CHANGES or key.endswith(".cache_dir")  # noqa: E731
    old, new = _flatten(saved), _flatten(current)
    changed = sorted(k for k in old.keys() | new.keys() if not free(k) and old.get(k) != new.get(k))
    if changed:
        diffs = ", ".join(f"{k}={new.get(k)!r} (was {old.get(k)!r})" for k in changed)
        raise ConfigError(f"resume=true: {diffs}; {source} was made with another config: use a new dir")


def refuse_ended(out: Path) -> None:
    """Without ``resume``, a dir whose run already ended is not written over: its files are results."""
    if (out / "summary.json").is_file():
        raise ConfigError(
            f"hydra.run.dir={str(out)!r} holds a run that ended (summary.json): give each run its own "
            "hydra.run.dir (resume=true returns that run's summary)"
        )


def previous_run(out: Path, config: dict[str, Any]) -> tuple[dict[str, Any] | None, dict[str, Any] | None]:
    """What ``resume=true`` finds in ``out``: the summary of a run that already ended, or the checkpoint
    of one that was interrupted; neither means starting from scratch (e.g. killed before a checkpoint)."""
    summary_path = out / "summary.json"
    if summary_path.is_file():
        summary = json.loads(summary_path.read_text())
        if summary.get("status") in FINAL_STATUSES:
            check_same_config(summary["config"], config, summary_path)
            return summary, None
    path = out / CHECKPOINT
    if not path.is_file():
        return None, None
    saved = load(path)
    check_same_config(saved["config"], config, path)
    return None, saved
