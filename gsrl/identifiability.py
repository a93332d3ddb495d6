"""Which old channels the dynamics pin down: measured before the change, from f and old data alone.

GSRL learns μ only through f: if the dynamics carry a shift of channel i along unchanged,
f^k(o + δ·e_i) = f^k(o) + δ·e_i for every k ≤ λ, then μ and μ + δ·e_i are equally consistent and
no amount of adaptation can tell them apart. CartPole's cart position is such a channel (nothing
in its dynamics depends on where the cart is). Whether that matters depends on π: if π's actions
change under the same shift, the translated policy can disagree with π wherever that offset lands.
CartPole's termination rule bounds x, and the loop uses it (gsrl.consistency.termination_term): that
pins x's offset, not a warp of its interior, so such a channel is named apart from those at risk.
Both figures use only f, π and transitions from before the change (no reward, no ground truth of
the new encoding), so a run can say in its summary where it cannot work, and why.

A third says whether f's λ-step targets are stable: how much its rollout magnifies a small error of
the start. Acrobot's magnifies it ×128 at λ = 3 and ×2,300 at λ = 10 (99th percentile; MountainCar
×2, CartPole ×3 at λ = 10): there even the right translator drifted off (at λ = 3, not at λ = 1),
because its residual error, magnified, drives the fit (benchmarks/README.md, "Acrobot").

A fourth says whether they pin down the *phase*: the truth moved τ steps along f's flow (one
constant action) is another translator, exactly consistent on every window that kept that action
(the flow commutes with itself), so only windows whose actions changed can expose it (where one
hides from the typical pair, the fit reads them too: gsrl.confidence.fit_residual). On MountainCar,
whose push is weak beside gravity, a one-step shift still fits within the declaration's allowance
(the DQN π's old data: 0.0046 against 0.005 with the oracle) and changes π's actions on 4 % of old
states; two steps do not (0.009). Where a shift the allowance admits changes π more than the
recovery criterion allows, the log says so (benchmarks/README.md, session 38).
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np
import torch

from gsrl.confidence import window_residuals
from gsrl.dynamics import ForwardModel, Transitions, lookahead_windows, rollout
from gsrl.policies import Policy, same_actions

log = logging.getLogger(__name__)
SHIFT = 0.1  # the probing shift, in half-ranges of the channel
AMBIGUOUS = 0.01  # an offset residual below this: the dynamics carry the shift along unchanged
AT_RISK = 0.01  # π's actions change on more than this fraction of states under the shift
GROWTH_PROBE = 1e-3  # the start error probed for the rollout's growth, in half-ranges (linear regime)
UNSTABLE_GROWTH = 100.0  # 99th-percentile growth above this: f's λ-step targets are unstable
FLOW_STEPS = 3  # the flow shifts probed: τ = 1 … FLOW_STEPS steps of one constant action


@torch.no_grad()
def offset_residuals(
    f: ForwardModel, start: torch.Tensor, actions: torch.Tensor, base: torch.Tensor, half_range: torch.Tensor
) -> np.ndarray:
    """Per old channel i, how far f's λ-step rollout from o + δ·e_i departs from the rollout from o
    (``base``) shifted by δ·e_i (RMS over steps and starts, normalised old units, per unit of δ): 0
    when the dynamics are blind to the channel's offset."""
    residuals = []
    for i in range(start.shape[1]):
        shift = torch.zeros_like(half_range)
        shift[i] = SHIFT * half_range[i]
        moved = rollout(f, start + shift, actions)
        residuals.append(float(((moved - (base + shift)) / half_range).pow(2).mean().sqrt()) / SHIFT)
    return np.array(residuals)


@torch.no_grad()
def rollout_growth(
    f: ForwardModel, start: torch.Tensor, actions: torch.Tensor, base: torch.Tensor, half_range: torch.Tensor
) -> np.ndarray:
    """Per window, the factor by which f's λ-step rollout (from o: ``base``) magnifies a small random
    error of its start (normalised old units, seeded directions): how sensitive the loop's targets
    are to μ(o⁺_s)."""
    directions = torch.randn(start.shape, generator=torch.Generator().manual_seed(0))
    error = GROWTH_PROBE * directions / directions.norm(dim=1, keepdim=True)
    moved = rollout(f, start + error * half_range, actions)
    return (((moved[:, -1] - base[:, -1]) / half_range).norm(dim=1) / GROWTH_PROBE).numpy()


@torch.no_grad()
def policy_sensitivity(
    policy: Policy, obs: torch.Tensor, half_range: torch.Tensor, tolerance: float
) -> np.ndarray:
    """Per old channel i, the fraction of old observations whose action π changes when channel i moves
    by the probing shift (continuous actions: by more than ``tolerance`` in an entry)."""
    actions = policy.act(obs).numpy().reshape(len(obs), -1)
    changed = []
    for i in range(obs.shape[1]):
        shift = torch.zeros_like(half_range)
        shift[i] = SHIFT * half_range[i]
        moved = policy.act(obs + shift).numpy().reshape(len(obs), -1)
        changed.append(float(1 - same_actions(moved, actions, bool(policy.n_actions), tolerance).mean()))
    return np.array(changed)


def identifiability(
    f: ForwardModel,
    policy: Policy,
    data: Transitions,
    lookahead: int,
    half_range: np.ndarray,
    names: tuple[str, ...],
    tolerance: float,
    termination_box: tuple[np.ndarray, np.ndarray] | None = None,
) -> dict[str, Any]:
    """Summary entries: each channel's offset residual and π's sensitivity to it, the channels the
    dynamics cannot pin down, those of them π depends on and nothing pins (at risk: recovery can
    fail there, and the label-free alarm stands), those that only the termination rule pins
    (``termination_box``: their offset, at the box's ends, not a warp of their interior), and how
    much f's λ-step rollout magnifies a start's error (where the targets are unstable)."""
    windows, acts, _ = lookahead_windows(data, lookahead)
    start, actions = torch.as_tensor(windows, dtype=torch.float32), torch.as_tensor(acts)
    scale = torch.as_tensor(half_range, dtype=torch.float32)
    obs = torch.as_tensor(data.obs, dtype=torch.float32)
    base = rollout(f, start, actions)  # from the true starts: both probes compare against it
    residuals = offset_residuals(f, start, actions, base, scale)
    sensitivity = policy_sensitivity(policy, obs, scale, tolerance)
    growth = rollout_growth(f, start, actions, base, scale)
    median, p99 = (float(q) for q in np.quantile(growth, [0.5, 0.99]))
    if p99 > UNSTABLE_GROWTH:
        log.warning(
            "identifiability: f's %d-step rollout magnifies a start's error ×%.0f (99th percentile, median "
            "×%.1f): targets that far ahead are unstable, so even the right translator can drift off",
            lookahead,
            p99,
            median,
        )
    ambiguous = [n for n, r in zip(names, residuals) if r < AMBIGUOUS]
    finite = np.isfinite(termination_box[1]) if termination_box is not None else np.zeros(len(names), bool)
    bounded = [n for n, b in zip(names, finite) if b]
    read = [n for n, r, s in zip(names, residuals, sensitivity) if r < AMBIGUOUS and s > AT_RISK]
    held = [n for n in read if n in bounded]
    at_risk = [n for n in read if n not in bounded]
    if held:
        log.warning(
            "identifiability: the dynamics carry a shift of %s along unchanged and π's actions depend on "
            "it; only the termination rule pins it (the loop's termination term), at the ends of its "
            "range: a warp of its interior can stay, and recovery fail there",
            ", ".join(held),
        )
    if at_risk:
        log.warning(
            "identifiability: the dynamics carry a shift of %s along unchanged, so no translator can pin "
            "its offset down, and π's actions depend on it: recovery can fail there",
            ", ".join(at_risk),
        )
    return {
        **{f"identifiability/offset_residual_{n}": float(r) for n, r in zip(names, residuals)},
        **{f"identifiability/policy_sensitivity_{n}": float(s) for n, s in zip(names, sensitivity)},
        "identifiability/ambiguous_channels": ambiguous,
        "identifiability/at_risk_channels": at_risk,
        "identifiability/termination_held_channels": held,
        "identifiability/rollout_growth_median": median,
        "identifiability/rollout_growth_p99": p99,
        "identifiability/unstable_rollout": p99 > UNSTABLE_GROWTH,
    }


def constant_actions(policy: Policy, data: Transitions) -> list[np.ndarray]:
    """The actions a flow shift is held at: every index, or for continuous actions the middle of the
    range the old data spans (the weakest push)."""
    if policy.n_actions:
        return [np.array(a) for a in range(policy.n_actions)]
    return [(data.actions.min(0) + data.actions.max(0)) / 2]


@torch.no_grad()
def flow_shift(f: ForwardModel, obs: torch.Tensor, action: np.ndarray, steps: int) -> torch.Tensor:
    """Old observations (N, d) moved ``steps`` steps along f's flow under one constant ``action``."""
    actions = torch.as_tensor(np.broadcast_to(action, (len(obs), steps, *np.shape(action))).copy())
    return rollout(f, obs, actions)[:, -1]


@torch.no_grad()
def flow_shifts(
    f: ForwardModel,
    policy: Policy,
    data: Transitions,
    lookahead: int,
    half_range: np.ndarray,
    tolerance: float,
    allowances: tuple[float, float],
    agreement: float,
) -> dict[str, Any]:
    """Summary entries: per shift τ, how consistent the truth moved τ steps along f's flow looks on
    old windows (the most consistent constant action), by the typical pair and with the switched
    pairs (gsrl.confidence.fit_residual), and on what fraction of old states it changes π's actions;
    the longest shift the typical pair admits within its ``allowances[0]`` (0: none; else the fit
    reads the switched pairs too), and a warning where even they admit one (``allowances[1]``) that
    changes π more than the recovery criterion's ``agreement`` allows."""
    windows, acts, future = lookahead_windows(data, lookahead)
    start, actions = torch.as_tensor(windows, dtype=torch.float32), torch.as_tensor(acts)
    future = torch.as_tensor(future, dtype=torch.float32)
    obs = torch.as_tensor(data.obs, dtype=torch.float32)
    scale = torch.as_tensor(half_range, dtype=torch.float32)
    d, discrete = start.shape[1], bool(policy.n_actions)
    truth_actions = policy.act(obs).numpy().reshape(len(obs), -1)
    shifts = []  # per τ: (typical, with switched, changes) of the action the typical pair sees least
    for steps in range(1, FLOW_STEPS + 1):
        best = (np.inf, np.inf, 0.0)
        for action in constant_actions(policy, data):
            moved_future = flow_shift(f, future.reshape(-1, d), action, steps).reshape(future.shape) / scale
            pred = rollout(f, flow_shift(f, start, action, steps), actions) / scale
            residuals = window_residuals(pred, moved_future, acts, discrete, tolerance)
            moved = policy.act(flow_shift(f, obs, action, steps)).numpy().reshape(len(obs), -1)
            changes = float(1 - same_actions(moved, truth_actions, discrete, tolerance).mean())
            best = min(best, (*residuals, changes))
        shifts.append(best)
    typical, switched, changes = (list(column) for column in zip(*shifts, strict=True))
    hidden = max((k + 1 for k, r in enumerate(typical) if r <= allowances[0]), default=0)
    still = max((k + 1 for k, r in enumerate(switched) if r <= allowances[1]), default=0) if hidden else 0
    if still and changes[still - 1] > 1 - agreement:
        log.warning(
            "identifiability: the truth moved %d steps along f's flow fits old data within the declaration's "
            "allowance even on the pairs whose actions changed (residual %.4f <= %.4f), yet changes π's "
            "actions on %.0f%% of old states: the dynamics barely pin the phase, so neither the loop nor "
            "the declaration can rule such a shift out",
            still,
            switched[still - 1],
            allowances[1],
            100 * changes[still - 1],
        )
    return {
        "identifiability/flow_shift_residual": typical,
        "identifiability/flow_shift_switched_residual": switched,
        "identifiability/flow_shift_changes": changes,
        "identifiability/hidden_flow_shift": hidden,
    }
