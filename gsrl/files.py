"""Files that readers and parallel runs can trust: atomic writes and checked output directories."""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

from gsrl.errors import ConfigError


@contextmanager
def atomic_write(path: Path, binary: bool = False) -> Iterator[IO]:
    """Write beside ``path``, then rename: readers see the old file or the new one, never half of one,
    and a run killed mid-write leaves the previous file intact."""
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with tmp.open("wb" if binary else "w", **({} if binary else {"newline": ""})) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_json_atomic(path: Path, data: Any) -> None:
    """JSON (sorted keys, numpy scalars as numbers) through :func:`atomic_write`."""
    with atomic_write(path) as fh:
        fh.write(json.dumps(data, indent=2, sort_keys=True, default=_jsonable) + "\n")


def _jsonable(value: Any) -> Any:
    if hasattr(value, "item"):
        return value.item()
    return str(value)


def writable_dir(path: str | Path, key: str) -> Path:
    """Create ``path`` if needed and fail in one line naming ``key`` if it cannot be written."""
    path = Path(path).expanduser()
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path):
            pass
    except OSError as exc:
        raise ConfigError(f"{key}={str(path)!r} is not writable ({exc.strerror})") from None
    return path
