"""Human-readable results: the one-run summary printed by ``launch.py``."""

from __future__ import annotations

from typing import Any


def print_summary(summary: dict[str, Any]) -> None:
    """The few numbers a user wants after a run, and where the rest is."""
    fmt = lambda v, spec: "n/a" if v is None else format(v, spec)  # noqa: E731
    steps = summary.get("steps_to_recovery")
    print(
        f"[gsrl] {summary['status']}: source return {fmt(summary['source_return'], '.1f')}, "
        f"final return {fmt(summary['final_return'], '.1f')}, "
        f"agreement {fmt(summary['final_agreement'], '.3f')}, "
        f"steps to recovery {'never' if steps is None else steps}, "
        f"recovered at end {summary['recovered_at_end']}, "
        f"{fmt(summary['env_steps_per_s'], '.0f')} env steps/s\n"
        f"[gsrl] outputs: {summary['output_dir']}"
    )
