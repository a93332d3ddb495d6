"""Content-addressed artifact cache: build once, atomic, keyed by exactly the config."""

from __future__ import annotations

import json
import multiprocessing as mp
from pathlib import Path

import pytest
from omegaconf import OmegaConf

from gsrl.cache import cached_artifact, config_hash
from gsrl.errors import ConfigError
from gsrl.files import writable_dir


class CountingBuild:
    """A build function that writes a file and counts its calls."""

    def __init__(self, content: str = "artifact"):
        self.calls = 0
        self.content = content

    def __call__(self, path: Path) -> None:
        self.calls += 1
        path.write_text(self.content)


def test_builds_once_then_reuses(tmp_path):
    """The second request for the same key returns the same file without building."""
    build = CountingBuild()
    key = {"env_id": "MountainCar-v0", "seed": 0}
    first = cached_artifact(tmp_path, "policy", key, "model.zip", build)
    second = cached_artifact(tmp_path, "policy", dict(reversed(list(key.items()))), "model.zip", build)
    assert build.calls == 1
    assert first == second and first.read_text() == "artifact"
    assert first.parent.parent == tmp_path / "policy"
    assert json.loads((first.parent / "key.json").read_text()) == key


def test_an_entry_under_the_earlier_key_is_adopted_not_rebuilt(tmp_path):
    """A key whose form changed keeps its entry: the new key links to it, and both stay valid."""
    build = CountingBuild()
    old, new = {"hyperparams": "{'lr': 0.1}"}, {"hyperparams": {"lr": 0.1}}
    first = cached_artifact(tmp_path, "policy", old, "model.zip", build)
    adopted = cached_artifact(tmp_path, "policy", new, "model.zip", build, earlier=old)
    again = cached_artifact(tmp_path, "policy", new, "model.zip", build)
    assert build.calls == 1
    assert adopted.read_text() == again.read_text() == "artifact" and adopted.resolve() == first.resolve()
    assert cached_artifact(tmp_path, "policy", old, "model.zip", build) == first
    assert build.calls == 1


def test_different_keys_get_different_dirs(tmp_path):
    """Any change to the key (even nested) is a different artifact."""
    build = CountingBuild()
    a = cached_artifact(tmp_path, "fm", {"lr": 1e-3, "net": [256, 256]}, "m.pt", build)
    b = cached_artifact(tmp_path, "fm", {"lr": 1e-3, "net": [256, 128]}, "m.pt", build)
    c = cached_artifact(tmp_path, "fm", {"lr": 2e-3, "net": [256, 256]}, "m.pt", build)
    assert build.calls == 3
    assert len({a.parent, b.parent, c.parent}) == 3


def test_failed_build_leaves_nothing_and_can_be_retried(tmp_path):
    """A build that raises leaves no final file or temp dir; the next call builds successfully."""

    def broken(path: Path) -> None:
        path.write_text("half")
        raise RuntimeError("out of memory")

    key = {"k": 1}
    with pytest.raises(RuntimeError, match="out of memory"):
        cached_artifact(tmp_path, "policy", key, "model.zip", broken)
    root = tmp_path / "policy"
    assert not (root / config_hash(key)).exists()
    assert not [p for p in root.iterdir() if p.name.startswith(".tmp-")]
    build = CountingBuild("good")
    path = cached_artifact(tmp_path, "policy", key, "model.zip", build)
    assert build.calls == 1 and path.read_text() == "good"


def test_config_hash_is_stable_and_order_insensitive():
    """The hash depends on content only, not on dict order; it is short and hex."""
    h = config_hash({"a": 1, "b": {"c": [1, 2]}})
    assert h == config_hash({"b": {"c": [1, 2]}, "a": 1})
    assert h != config_hash({"a": 1, "b": {"c": [2, 1]}})
    assert len(h) == 16 and int(h, 16) >= 0
    assert config_hash({"a": 1, "b": OmegaConf.create({"c": [1, 2]})}) == h  # a config hashes as its values


def test_unwritable_cache_dir_is_a_config_error(tmp_path):
    """A cache_dir that cannot be created fails in one line naming the key."""
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(ConfigError, match="cache_dir=.*not writable"):
        writable_dir(blocker / "sub", "cache_dir")
    with pytest.raises(ConfigError, match="cache_dir"):
        cached_artifact(blocker, "policy", {}, "x", CountingBuild())


def _build_in_child(cache: str, log: str) -> None:
    def build(path: Path) -> None:
        with open(log, "a") as fh:
            fh.write("built\n")
        path.write_text("shared")

    cached_artifact(cache, "policy", {"shared": True}, "model.zip", build)


def test_parallel_jobs_build_once(tmp_path):
    """Concurrent jobs asking for the same artifact build it exactly once (file lock)."""
    ctx = mp.get_context("fork")
    log = tmp_path / "builds.log"
    procs = [ctx.Process(target=_build_in_child, args=(str(tmp_path / "c"), str(log))) for _ in range(4)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(60)
    assert all(p.exitcode == 0 for p in procs)
    assert log.read_text().count("built") == 1
    assert list((tmp_path / "c" / "policy").glob("*/model.zip"))[0].read_text() == "shared"


@pytest.mark.parametrize("key", ["output_dir", "cache_dir"])
def test_unwritable_dirs_stop_a_run_before_any_work(compose_cfg, tmp_path, key):
    """run(): an output or cache dir under a regular file fails (even as root) in one line naming it."""
    from gsrl.pipeline import run

    blocker = tmp_path / "afile"
    blocker.write_text("")
    bad = blocker / "sub"
    overrides = ["policy=heuristic", "forward_model=oracle", "logger=none"]
    if key == "cache_dir":
        overrides.append(f"cache_dir={bad}")
    cfg = compose_cfg(*overrides)
    out = bad if key == "output_dir" else tmp_path / "out"
    with pytest.raises(ConfigError) as info:
        run(cfg, output_dir=out)
    message = str(info.value)
    assert message.startswith(f"{key}='{bad}'") and "not writable" in message and "\n" not in message
    assert not (tmp_path / "out" / "summary.json").exists()


def test_a_build_leaves_the_global_rngs_as_a_cache_hit_does(tmp_path):
    """Builders reseed torch/numpy/random (SB3, forward-model training); the caller's streams go on
    as if the artifact had been cached already, so a cold cache changes no run's numbers."""
    import random

    import numpy as np
    import torch

    def reseeding_build(path):
        torch.manual_seed(123), np.random.seed(123), random.seed(123)
        path.write_text("built")

    draws = []
    for _ in ("cold", "warm"):
        torch.manual_seed(0), np.random.seed(0), random.seed(0)
        cached_artifact(str(tmp_path), "thing", {"a": 1}, "x.txt", reseeding_build)
        draws.append((torch.rand(3).tolist(), np.random.rand(3).tolist(), random.random()))
    assert draws[0] == draws[1]
