"""How much each env's true dynamics magnify a start's error over λ steps: the table behind
``identifiability/unstable_rollout`` (benchmarks/README.md, "Acrobot: why it fails").

    python benchmarks/rollout_growth.py            # every env, λ = 1, 3, 10

The transitions are the heuristic policy's with ε = 0.3 and full-state resets, as a run's
diagnostics collect them; f is the oracle. Growth is measured by gsrl.identifiability itself.
"""

from __future__ import annotations

import os

os.environ.setdefault("TQDM_DISABLE", "1")

from gsrl.dynamics import ORACLES, collect_transitions  # noqa: E402
from gsrl.identifiability import identifiability  # noqa: E402
from gsrl.policies import heuristic  # noqa: E402
from gsrl.specs import env_spec  # noqa: E402

LOOKAHEADS = (1, 3, 10)


def growth_row(env_id: str) -> str:
    """One markdown row: median and 99th-percentile growth at each λ, and whether it is flagged."""
    spec = env_spec(env_id)
    data = collect_transitions(env_id, heuristic(env_id), 2000, 0.3, 1, True)
    half_range = (spec.obs_high - spec.obs_low) / 2
    cells = []
    for lookahead in LOOKAHEADS:
        found = identifiability(
            ORACLES[env_id](), heuristic(env_id), data, lookahead, half_range, spec.obs_names, 0.2
        )
        flag = " (unstable)" if found["identifiability/unstable_rollout"] else ""
        median, p99 = (
            found["identifiability/rollout_growth_median"],
            found["identifiability/rollout_growth_p99"],
        )
        cells.append(f"×{median:.2f} / ×{p99:.1f}{flag}")
    return f"| {env_id} | " + " | ".join(cells) + " |"


if __name__ == "__main__":
    print("| env | " + " | ".join(f"λ = {k}: median / p99" for k in LOOKAHEADS) + " |")
    print("|---|" + "---|" * len(LOOKAHEADS))
    for env_id in ("MountainCar-v0", "CartPole-v1", "Pendulum-v1", "Acrobot-v1"):
        print(growth_row(env_id), flush=True)
