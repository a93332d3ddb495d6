"""Fast paths through private or deprecated torch APIs, each behind a probe decided once per process.

A fast path (``torch._fused_adam_``, oneDNN's packed bfloat16 linear, ``aten.threshold_backward``,
TorchScript) is tried at first use on a tiny input against public torch. If its op is missing, raises
or computes something else, the code falls back to public torch, logs why, and :func:`fast_paths`
reports the path as off. Paths register when their module is imported (gsrl.optim, gsrl.dynamics).
"""

from __future__ import annotations

import functools
import logging
from collections.abc import Callable

import torch

log = logging.getLogger(__name__)

PROBES: dict[str, functools._lru_cache_wrapper[bool]] = {}  # name -> its decision, cached


class Mismatch(RuntimeError):
    """A private op ran but did not compute what public torch does: its meaning changed."""


def require_equal(fast: torch.Tensor, public: torch.Tensor, what: str) -> None:
    """Raise :class:`Mismatch` unless the fast path's ``what`` is the public one's, bit for bit."""
    if not torch.equal(fast, public):
        raise Mismatch(f"{what} differs from public torch's")


def fast_path(name: str) -> Callable[[Callable[[], bool]], functools._lru_cache_wrapper[bool]]:
    """Register a probe as fast path ``name``: it returns False where the path does not apply and raises
    where its op is broken; the decorated function answers once, under a forked RNG (probes never move a
    run's random numbers), then from cache."""

    def register(probe: Callable[[], bool]) -> functools._lru_cache_wrapper[bool]:
        @functools.cache
        @functools.wraps(probe)
        def decided() -> bool:
            try:
                with torch.random.fork_rng(devices=[]):
                    return bool(probe())
            except Exception as exc:  # any failure of a private op means: use public torch
                log.warning(
                    "torch %s: fast path %s is off, public torch instead (%s: %s)",
                    torch.__version__,
                    name,
                    type(exc).__name__,
                    (str(exc).splitlines() or [""])[0],
                )
                return False

        PROBES[name] = decided
        return decided

    return register


def fast_paths() -> dict[str, bool]:
    """Which fast paths this process runs (probing those not decided yet): for summaries and tests."""
    return {name: decided() for name, decided in sorted(PROBES.items())}


def forget() -> None:
    """Forget every decision, so each path probes again at its next use (tests simulating another torch)."""
    for decided in PROBES.values():
        decided.cache_clear()
