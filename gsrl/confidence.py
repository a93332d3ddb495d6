"""Knowing when it worked without ground truth: a label-free confidence, a declaration, an alarm.

Read only from what the loop may see — o⁺ (its window buffer), its own actions, f, π and data from
before the change — at every evaluation:

- **fit**: the acting member's consistency residual on probe pairs of the buffer, scale-free (each
  pair's RMS of μ(o⁺_{s+k+1}) − f^{k+1}(μ(o⁺_s)) over the spread of μ's translations, so shrinking
  μ cannot win it; the median pair's, so the few pairs whose future a tiny start error changes — a
  wall, a clip — cannot set it; where a shift along the flow hides from that pair, as on
  MountainCar, also the median of the pairs whose window's actions changed, which alone see it),
  against f's own residual on held-out old data in the same units (``floor``): a right μ is as
  consistent as f allows, no more;
- **margin**: the best residual among the *distinct* members (those that drive π to other actions on
  the probe states, not merely other weights, and are not the acting one's twins) over the acting
  one's: no rival explains the data almost as well;
- **stability**: the acting translation of fixed probe observations has barely moved since the
  previous evaluation.

``label_free/confidence`` is the weakest of the three terms, each in [0, 1]; ``label_free/declared``
holds once all three have been 1, with the **ambiguity alarm** off, at ``STREAK`` evaluations in a
row. The thresholds were chosen on logged runs against their ground truth and checked on runs
that took no part (benchmarks/README.md, "Without ground truth"). The alarm stands while a distinct
member is nearly as consistent as the acting one (a symmetry the dynamics cannot break), or π reads
a channel the dynamics do not pin down (gsrl.identifiability).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from gsrl.consistency import gather_targets, window_rollouts
from gsrl.dynamics import ForwardModel, Transitions, lookahead_windows, rollout
from gsrl.policies import action_changed, same_actions

PROBE_WINDOWS = 256  # windows of the buffer the signals are measured on (a fixed-seed draw)
PROBE_SEED = 0x1AB
# fit is 1 while residual <= FIT_SLACK × floor + FIT_FLOOR, on the median pair's residual since
# 2026-12-24 (the RMS over pairs until then, with 2 × floor + 0.01: it swung 10× between evaluations of
# a right μ, so right runs went undeclared while κ near misses on held-out sensors, whose error is in
# every pair, were declared; benchmarks/README.md, "Session 35")
FIT_SLACK, FIT_FLOOR = 2.0, 0.005
# ... and never above FIT_MOST: an f whose own residual is a large share of the data's spread admits
# wrong fits too (Acrobot's learned f: a wrong mode was declared under the RMS rule's looser caps);
# 0.05 is below that f's median floor (0.071), so nothing is declared through it, and above the
# right μ of MountainCar's and CartPole's learned f (at most 0.019 in session 35)
FIT_MOST = 0.05
ALARM_MARGIN = 1.5  # a distinct rival within this factor of the acting member: the alarm stands
DISTINCT = 0.9  # members whose π-actions agree on fewer probe states than this (and not twins) are distinct
STABLE = 0.015  # the acting translation moved at most this (half-ranges) since the last evaluation
STREAK = 2  # evaluations in a row with every term at 1 and no alarm before the run is declared


def scale_free(residual: torch.Tensor, values: torch.Tensor) -> torch.Tensor:
    """``residual`` (..., N, d) with each dimension divided by the spread of ``values`` over N."""
    return residual / values.std(-2, keepdim=True).clamp_min(1e-6)


def scale_free_rmse(residual: torch.Tensor, values: torch.Tensor) -> torch.Tensor:
    """RMS of ``residual`` (..., N, d) over N and d, each dimension divided by the spread of ``values``."""
    return scale_free(residual, values).pow(2).mean((-2, -1)).sqrt()


def sample_errors(residual: torch.Tensor, values: torch.Tensor) -> torch.Tensor:
    """Each sample's RMS over d of ``residual`` (..., N, d) -> (..., N), scale-free as in
    :func:`scale_free_rmse` (the spread of ``values`` over all N samples)."""
    return scale_free(residual, values).pow(2).mean(-1).sqrt()


def typical(errors: torch.Tensor) -> torch.Tensor:
    """The median of ``errors`` (..., N) over N (the upper one): the typical sample, which a few
    outliers cannot move."""
    return errors.sort(-1).values[..., errors.shape[-1] // 2]


def fit_residual(errors: torch.Tensor, switched: np.ndarray) -> torch.Tensor:
    """The residual the fit term reads from sample errors (..., N) where the dynamics barely pin the
    phase (:attr:`Confidence.read_switched`): the typical sample's, or the typical *switched*
    sample's (its window's actions changed before its future step) where that is larger. Only
    switched samples see a translation moved along the flow of the window's action: elsewhere the
    flow commutes with itself, and on MountainCar the truth shifted three steps looks as consistent
    as the truth (benchmarks/README.md, session 38)."""
    whole = typical(errors)
    if not switched.any():
        return whole
    return torch.maximum(whole, typical(errors[..., torch.from_numpy(switched)]))


def draw_probe(buffer: Any, rng: np.random.Generator, windows: int) -> tuple[np.ndarray, np.ndarray]:
    """A probe of the buffer from a generator of its own: up to ``windows`` windows (W,) and one
    future step in each (W, 1)."""
    idx = rng.integers(0, buffer.size, min(windows, buffer.size))
    k = (rng.random((len(idx), 1)) * buffer.length[idx, None]).astype(np.int64)
    return idx, k


def probe_residuals(
    agent: Any,
    x0: torch.Tensor,
    y: torch.Tensor,
    idx: np.ndarray,
    k: np.ndarray,
    statistic: Callable[[torch.Tensor, torch.Tensor], torch.Tensor] = scale_free_rmse,
) -> torch.Tensor:
    """How consistent each set of start translations x0 (B, W, d; old units) is with its futures y
    (B, W, d; normalised) under f through the probe windows' actions: ``statistic`` over the W
    windows of the residual and y, (B,)."""
    rollouts = window_rollouts(agent.forward_model, x0, agent.buffer.actions[idx], k)
    target = gather_targets(agent.translator, rollouts, k)
    return statistic(y - target, y)


@torch.no_grad()
def forward_model_floor(
    f: ForwardModel,
    data: Transitions,
    lookahead: int,
    half_range: np.ndarray,
    discrete: bool,
    tolerance: float,
) -> tuple[float, float]:
    """f's own scale-free λ-step residual from true old starts on held-out old data, the typical
    pair's and :func:`fit_residual`'s: how consistent a perfect translator can look through this f
    (≈ 0 for the true dynamics), by either reading of the fit."""
    start, actions, future = lookahead_windows(data, lookahead)
    scale = torch.as_tensor(half_range, dtype=torch.float32)
    pred = rollout(f, torch.as_tensor(start, dtype=torch.float32), torch.as_tensor(actions)) / scale
    truth = torch.as_tensor(future, dtype=torch.float32) / scale
    return window_residuals(pred, truth, actions, discrete, tolerance)


def window_residuals(
    pred: torch.Tensor, truth: torch.Tensor, actions: np.ndarray, discrete: bool, tolerance: float
) -> tuple[float, float]:
    """The typical sample's residual and :func:`fit_residual` of λ-step predictions against their
    truths (N, λ, d), every step of every window one sample, its actions (N, λ[, A]) telling the
    switched ones."""
    d = truth.shape[-1]
    errors = sample_errors((pred - truth).reshape(-1, d), truth.reshape(-1, d))
    switched = action_changed(actions, discrete, tolerance).reshape(-1)
    return float(typical(errors)), float(fit_residual(errors, switched))


def fit_allowance(floor: float, fit_floor: float = FIT_FLOOR, slack: float = FIT_SLACK) -> float:
    """The residual up to which the acting member fits as well as f allows: ``slack`` × f's own
    ``floor`` + ``fit_floor``, capped at FIT_MOST, above which f cannot vouch for any fit."""
    return min(slack * floor + fit_floor, FIT_MOST)


def best_rival(residuals: np.ndarray, agree: np.ndarray, gap: np.ndarray) -> int | None:
    """The most consistent member that is another answer, not the acting one's twin: it drives π
    elsewhere on more than 1 − DISTINCT of the probe states *and* its translation lies farther than
    STABLE from the acting one's (the wobble the stability term accepts of the acting member itself
    between evaluations; where π is steep, a twin that close still changes its actions)."""
    distinct = (agree < DISTINCT) & (gap > STABLE)
    return int(np.argmin(np.where(distinct, residuals, np.inf))) if distinct.any() else None


def ramp(value: float, zero: float, one: float) -> float:
    """0 at ``zero``, 1 at ``one``, linear between (either direction), clipped."""
    return float(np.clip((value - zero) / (one - zero), 0.0, 1.0))


@dataclass
class Confidence:
    """The label-free signals of one run, evaluation after evaluation (state: the last probe actions
    and the declaration's history, kept in checkpoints)."""

    floor: float
    at_risk_channels: list[str]
    names: tuple[str, ...]
    tolerance: float  # continuous actions count as the same within this (eval.action_tolerance)
    # the fit reads the switched pairs too: a flow shift hides from the typical pair (identifiability)
    read_switched: bool = False
    previous: np.ndarray | None = None  # the acting translation of the stability probe, last evaluation
    stability_probe: np.ndarray | None = None  # o⁺ of the first probe's starts, fixed for the run
    declared_at: int | None = None
    streak: int = 0  # evaluations in a row that met the declaration's terms
    alarm: dict[str, Any] = field(default_factory=dict)

    def assess(self, agent: Any, steps: int) -> dict[str, Any]:
        """This evaluation's ``label_free/*`` metrics of the loop ``agent`` (a GSRL)."""
        probe = self.probe(agent)
        if probe is None:  # no window stored yet: nothing to judge
            return {"label_free/confidence": 0.0, "label_free/declared": False, "label_free/alarm": False}
        errors, switched, actions, translations = probe
        residuals = typical(errors).numpy()  # (P,): each member's typical pair, for the margin
        acting = agent.selected
        fit = float(fit_residual(errors[acting], switched) if self.read_switched else residuals[acting])
        # (P,): where π's actions through each member match those through the acting one, as evaluation counts
        discrete = bool(agent.policy.n_actions)
        agree = same_actions(actions, actions[acting], discrete, self.tolerance).mean(1)
        gaps = (translations - translations[acting]).pow(2).mean(1).numpy()  # (P, d) mean square, half-ranges
        rival = best_rival(residuals, agree, np.sqrt(gaps.mean(-1)))
        margin = float(residuals[rival] / max(residuals[acting], 1e-12)) if rival is not None else np.inf
        drift = self.drift(agent, acting)
        allowed = fit_allowance(self.floor)
        terms = {
            "fit": ramp(fit, 2 * allowed, allowed),
            "margin": 1.0 if rival is None else ramp(margin, 1.0, ALARM_MARGIN),
            "stability": ramp(drift, 2 * STABLE, STABLE),
        }
        alarm = bool(self.at_risk_channels) or (rival is not None and margin < ALARM_MARGIN)
        self.alarm = self.describe_alarm(acting, rival, agree, gaps) if alarm else {}
        confidence = min(terms.values())
        self.streak = self.streak + 1 if confidence >= 1.0 and not alarm else 0
        declared = self.streak >= STREAK
        self.declared_at = (self.declared_at or steps) if declared else None
        return {
            "label_free/confidence": confidence,
            "label_free/declared": declared,
            "label_free/alarm": alarm,
            "label_free/residual": float(residuals[acting]),
            "label_free/fit_residual": fit,
            "label_free/floor": self.floor,
            "label_free/margin": margin if np.isfinite(margin) else None,
            "label_free/drift": drift if np.isfinite(drift) else None,
            **{f"label_free/{k}_term": v for k, v in terms.items()},
        }

    @torch.no_grad()
    def drift(self, agent: Any, acting: int) -> float:
        """How far the acting translation (as π reads it) moved since the previous evaluation, on o⁺
        kept from the first probe: RMS in half-ranges of the old box (inf at the first evaluation)."""
        if self.stability_probe is None:
            idx = np.random.default_rng(PROBE_SEED).integers(0, agent.buffer.size, PROBE_WINDOWS)
            self.stability_probe = agent.buffer.start[idx].copy()
        obs = torch.from_numpy(self.stability_probe)
        now = agent.translator.to_normalised(agent.translate(obs, acting)).numpy()
        drift = np.inf if self.previous is None else float(np.sqrt(np.mean((now - self.previous) ** 2)))
        self.previous = now
        return drift

    @torch.no_grad()
    def probe(self, agent: Any) -> tuple[torch.Tensor, np.ndarray, np.ndarray, torch.Tensor] | None:
        """On a fixed-seed draw of buffered windows: every member's scale-free pair errors (P, W), the
        pairs whose window's actions changed before their future (W,), π's actions through each member
        on the windows' starts (P, W, A), and the translations (P, W, d)."""
        buf, tr = agent.buffer, agent.translator
        if buf.size == 0:
            return None
        # its own generator: the loop's draws are untouched
        idx, k = draw_probe(buf, np.random.default_rng(PROBE_SEED), PROBE_WINDOWS)
        x0 = tr(torch.from_numpy(buf.start[idx]))  # (P, W, d) old units
        y = tr.encode(torch.from_numpy(buf.future[idx, k[:, 0]]))  # (P, W, d) normalised
        errors = probe_residuals(agent, x0, y, idx, k, sample_errors)
        switched = buf.switch[idx] <= k[:, 0]  # the buffer's record of each window's first change of action
        actions = np.stack([agent.policy.act(x0[m]).numpy().reshape(len(idx), -1) for m in range(tr.members)])
        return errors, switched, actions, tr.to_normalised(x0)

    def describe_alarm(
        self, acting: int, rival: int | None, agree: np.ndarray, gaps: np.ndarray
    ) -> dict[str, Any]:
        """What the alarm is about: the channels π reads that f cannot pin down, and the rival member
        with the fraction of probe states where it drives π elsewhere and the channels it differs in most."""
        out: dict[str, Any] = {"at_risk_channels": self.at_risk_channels}
        if rival is not None:
            gap = np.sqrt(gaps[rival])
            order = np.argsort(-gap)
            out |= {
                "members": [acting, rival],
                "disagree_on": float(1 - agree[rival]),
                "channels": [self.names[i] for i in order if gap[i] > 0.05],
            }
        return out

    def state_dict(self) -> dict[str, Any]:
        return {
            "previous": self.previous,
            "stability_probe": self.stability_probe,
            "declared_at": self.declared_at,
            "streak": self.streak,
            "alarm": self.alarm,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.previous, self.stability_probe = state["previous"], state["stability_probe"]
        self.declared_at, self.streak, self.alarm = state["declared_at"], state["streak"], state["alarm"]
