"""Knowing when it worked without ground truth: a label-free confidence, a declaration, an alarm.

Read only from what the loop may see — o⁺ (its window buffer), its own actions, f, π and data from
before the change — at every evaluation:

- **fit**: the acting member's consistency residual on probe pairs of the buffer, scale-free (each
  pair's RMS of μ(o⁺_{s+k+1}) − f^{k+1}(μ(o⁺_s)) over the spread of μ's translations, so shrinking
  μ cannot win it; the median pair's, so the few pairs whose future a tiny start error changes — a
  wall, a clip — cannot set it; where a shift along the flow hides from that pair, as on
  MountainCar, also the median of the pairs whose window's actions changed, which alone see it),
  against f's own residual on held-out old data in the same units (``floor``): a right μ is as
  consistent as f allows, no more; or, on a noisy sensor, as consistent as the noise allows: the
  pairs beyond the first step against a **null**, the residuals a right μ would show if the
  one-step residuals were all white sensor noise (an error of μ, nearly the same at consecutive
  steps, barely shows in one step and grows with the horizon; a sensor's noise is as large at
  the first step as at the last);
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
# ... or the pairs beyond the first step fit within NOISE_SLACK of the noise null's: the noise
# families' runs read 0.82–1.25 of it, right but imprecise translations (μ's own error, held-out
# sensors) 2.6–5, a wrong one (norm_twist) 3.4 (benchmarks/README.md, "Session 45"); and that
# null never above NOISE_MOST of the data's spread: a noise that large hides errors of its size
NOISE_SLACK, NOISE_MOST = 1.5, 0.1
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


def probe_targets(agent: Any, x0: torch.Tensor, idx: np.ndarray, k: np.ndarray) -> torch.Tensor:
    """f's predictions (B, W, d; normalised) from start translations x0 (B, W, d; old units) through
    the probe windows' actions to their future steps k (W, 1)."""
    rollouts = window_rollouts(agent.forward_model, x0, agent.buffer.actions[idx], k)
    return gather_targets(agent.translator, rollouts, k)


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
    return statistic(y - probe_targets(agent, x0, idx, k), y)


def robust_var(x: torch.Tensor) -> torch.Tensor:
    """Each channel's variance of zero-centred samples (N, d) from their median |x| (0.6745 of a
    normal's σ): a few walls or clips cannot set it."""
    return (x.abs().median(0).values / 0.6745) ** 2


def sensor_noise(one_step: torch.Tensor, next_step: torch.Tensor) -> torch.Tensor:
    """The per-channel σ (d,) of the white sensor noise in consecutive one-step residuals (N, d)
    each, normalised: white noise n gives n₁ − n₀ then n₂ − n₁, whose covariance is −σ², while an
    error of μ that varies smoothly along the path gives a positive one (so no noise, however large
    the residuals); the covariance as (var e₀ + var e₁ − var(e₀ + e₁)) / 2, from robust variances."""
    both = robust_var(one_step) + robust_var(next_step) - robust_var(one_step + next_step)
    return (both / 2).clamp_min(0.0).sqrt()


def noise_null(
    agent: Any, x0: torch.Tensor, idx: np.ndarray, k: np.ndarray, sigma: torch.Tensor
) -> torch.Tensor:
    """The residuals (W, d; normalised) the probe pairs would show if the start translations x0
    (W, d; old units) were right and o⁺ carried white noise of ``sigma``: f's prediction from x0
    moved by one draw of it, against its prediction from x0 with another draw at the future step
    (a generator of its own: the loop's draws are untouched)."""
    g = torch.Generator().manual_seed(PROBE_SEED)
    moved = x0 + torch.randn(x0.shape, generator=g) * sigma * agent.translator.half_range
    future_noise = torch.randn(x0.shape, generator=g) * sigma
    targets = probe_targets(agent, torch.stack([x0, moved]), idx, k)
    return targets[0] + future_noise - targets[1]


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


def noise_allowance(null: float | None) -> float:
    """The fit residual a sensor's noise explains: NOISE_SLACK × the noise null's, at most
    NOISE_MOST; 0 without a null (λ = 1) or noise."""
    return 0.0 if null is None or not np.isfinite(null) else min(NOISE_SLACK * null, NOISE_MOST)


def noise_term(noise_fit: float | None, null: float | None) -> float:
    """The fit term as a sensor's noise explains it: 1 while the pairs beyond the first step fit
    within :func:`noise_allowance`, 0 at twice it; 0 where it is 0."""
    allowed = noise_allowance(null)
    return ramp(noise_fit, 2 * allowed, allowed) if allowed > 0 else 0.0


@dataclass
class Probe:
    """One evaluation's fixed-seed draw of buffered windows and every member's signals on it."""

    idx: np.ndarray  # (W,) the windows
    k: np.ndarray  # (W, 1) one future step in each
    x0: torch.Tensor  # (P, W, d) each member's start translations, old units
    y: torch.Tensor  # (P, W, d) each member's translations of the future steps, normalised
    early: torch.Tensor  # (P, W, 2, d) ... and of each window's first two future steps (one if λ = 1)
    errors: torch.Tensor  # (P, W) scale-free pair errors
    switched: np.ndarray  # (W,) the pairs whose window's actions changed before their future step
    actions: np.ndarray  # (P, W, A) π's actions through each member on the starts
    translations: torch.Tensor  # (P, W, d) the starts' translations, normalised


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
        residuals = typical(probe.errors).numpy()  # (P,): each member's typical pair, for the margin
        acting = agent.selected
        fit = float(self.read(probe.errors[acting], probe.switched))
        noise_fit, null = self.noise_reading(agent, probe, acting)
        # (P,): where π's actions through each member match those through the acting one, as evaluation counts
        discrete = bool(agent.policy.n_actions)
        actions, translations = probe.actions, probe.translations
        agree = same_actions(actions, actions[acting], discrete, self.tolerance).mean(1)
        gaps = (translations - translations[acting]).pow(2).mean(1).numpy()  # (P, d) mean square, half-ranges
        rival = best_rival(residuals, agree, np.sqrt(gaps.mean(-1)))
        margin = float(residuals[rival] / max(residuals[acting], 1e-12)) if rival is not None else np.inf
        drift = self.drift(agent, acting)
        allowed = fit_allowance(self.floor)
        terms = {
            "fit": max(ramp(fit, 2 * allowed, allowed), noise_term(noise_fit, null)),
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
            "label_free/noise_fit": noise_fit,
            "label_free/noise_null": null,
            "label_free/margin": margin if np.isfinite(margin) else None,
            "label_free/drift": drift if np.isfinite(drift) else None,
            **{f"label_free/{k}_term": v for k, v in terms.items()},
        }

    def read(self, errors: torch.Tensor, switched: np.ndarray) -> torch.Tensor:
        """The fit residual of pair errors (N,): the typical pair's, or :func:`fit_residual`'s where
        a flow shift hides from the typical pair (:attr:`read_switched`)."""
        return fit_residual(errors, switched) if self.read_switched else typical(errors)

    @torch.no_grad()
    def noise_reading(self, agent: Any, probe: Probe, acting: int) -> tuple[float | None, float | None]:
        """The acting member's fit on the probe's pairs beyond the first step, and the noise null's
        on the same pairs (:func:`noise_null`, its σ from the acting member's consecutive one-step
        residuals in the windows of two steps or more); None for both where no pair is beyond a
        first step (λ = 1: one step cannot tell a noise from an error)."""
        later, two = probe.k[:, 0] > 0, agent.buffer.length[probe.idx] >= 2
        if not later.any():
            return None, None
        tr, start = agent.translator, probe.x0[acting]
        first, second = probe.early[acting, two, 0], probe.early[acting, two, 1]
        actions = torch.as_tensor(agent.buffer.actions[probe.idx[two]])
        one_step = first - tr.to_normalised(rollout(agent.forward_model, start[two], actions[:, :1])[:, 0])
        next_step = second - tr.to_normalised(
            rollout(agent.forward_model, tr.to_old(first), actions[:, 1:2])[:, 0]
        )
        null = noise_null(agent, start, probe.idx, probe.k, sensor_noise(one_step, next_step))
        null_errors = sample_errors(null, probe.y[acting])  # the data's spread, as the fit's
        switched, later = probe.switched[later], torch.from_numpy(later)
        fit = self.read(probe.errors[acting][later], switched)
        return float(fit), float(self.read(null_errors[later], switched))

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
    def probe(self, agent: Any) -> Probe | None:
        """Every member's signals on a fixed-seed draw of buffered windows (None before the first)."""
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
        steps = buf.future[idx, :2]  # (W, 2, d⁺), one step where λ = 1
        early = tr.encode(torch.from_numpy(steps.reshape(-1, steps.shape[-1]))).unflatten(1, steps.shape[:2])
        return Probe(idx, k, x0, y, early, errors, switched, actions, tr.to_normalised(x0))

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
