"""Content-addressed cache of pre-change artifacts (source policies, forward models).

Each artifact lives in ``<cache_dir>/<kind>/<hash>/`` where the hash is taken over exactly the
config that determines it. It is built in a private temporary folder under a file lock and then
renamed into place, so parallel jobs build it once and nobody ever reads a half-written file. A job
killed mid-build leaves only its temporary folder, which the next builder of that artifact removes.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from filelock import FileLock
from omegaconf import DictConfig, ListConfig, OmegaConf

from gsrl.files import writable_dir

log = logging.getLogger(__name__)


def plain(value: Any) -> Any:
    """A key's value as JSON can hold it: a config as its container (so its key order never counts),
    anything else as its str."""
    if isinstance(value, DictConfig | ListConfig):
        return OmegaConf.to_container(value, resolve=True)
    return str(value)


def config_hash(key: dict[str, Any]) -> str:
    """Stable short hash of a JSON-able config."""
    blob = json.dumps(key, sort_keys=True, default=plain).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


def entry_dir(cache_dir: str | Path, kind: str, key: dict[str, Any]) -> Path:
    """Where the artifact of ``key`` lives (or would): ``<cache_dir>/<kind>/<hash of key>``."""
    return Path(cache_dir).expanduser() / kind / config_hash(key)


@contextmanager
def preserved_rngs() -> Iterator[None]:
    """Builders seed the global RNGs (SB3, forward-model training): restore them afterwards."""
    import random

    import numpy as np
    import torch

    states = random.getstate(), np.random.get_state(), torch.get_rng_state()
    try:
        yield
    finally:
        random.setstate(states[0])
        np.random.set_state(states[1])
        torch.set_rng_state(states[2])


def cached_artifact(
    cache_dir: str | Path,
    kind: str,
    key: dict[str, Any],
    filename: str,
    build: Callable[[Path], None],
    earlier: dict[str, Any] | None = None,
) -> Path:
    """Return ``<cache>/<kind>/<hash>/<filename>``, building it once (atomically) if missing; an
    entry cached under the ``earlier`` key (the form the key took before) is adopted, not rebuilt."""
    final = entry_dir(cache_dir, kind, key)
    root, digest = writable_dir(final.parent, "cache_dir"), final.name
    if (final / filename).exists():
        log.info("cache: using %s/%s", kind, digest)
        return final / filename
    with FileLock(str(root / f"{digest}.lock")):
        if (final / filename).exists():  # built by another job while we waited
            log.info("cache: using %s/%s, built by another job", kind, digest)
            return final / filename
        old = None if earlier is None else config_hash(earlier)
        if old is not None and (root / old / filename).exists():
            os.symlink(old, final, target_is_directory=True)  # one atomic step: both keys, one entry
            log.info("cache: using %s/%s (its earlier key), now also %s", kind, old, digest)
            return final / filename
        for stale in root.glob(f".tmp-{digest}-*"):  # left by a killed builder: we hold the lock
            shutil.rmtree(stale, ignore_errors=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".tmp-{digest}-", dir=root))
        log.info("cache: building %s/%s in %s", kind, digest, tmp.name)
        try:
            with preserved_rngs():  # a run's numbers must not depend on whether the cache was warm
                build(tmp / filename)
            (tmp / "key.json").write_text(json.dumps(key, indent=2, sort_keys=True, default=plain))
            os.replace(tmp, final)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
    return final / filename
