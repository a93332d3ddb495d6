"""The consistency loss (equation 9) on sampled target pairs, with its gradient written out.

For a pair (window s, step k) the translation μ(o⁺_{s+k+1}) should agree with the forward model's
prediction ô_{s+k+1} = f^{k+1}(μ(o⁺_s), a_s..a_{s+k}) (Huber), and the decoder should reconstruct
o⁺_{s+k+1} from it (β × Huber). One function per target mode (``adaptation.targets``):

- :func:`attached_loss` (robust): targets recomputed from the online μ in the same forward pass, and
  the gradient also flows back through f's rollout into μ(o⁺_s), so the residual is minimised from
  both ends instead of chasing a fixed target;
- :func:`stored_loss` (the paper's): targets computed at insertion by a target copy μ̄
  (:func:`insertion_targets`) and read back as constants.

The gradient is written out (autograd's graph of the translator's ~10 small ops cost more than their
arithmetic); autograd is used only through the forward model's rollout. Every function runs all P
members at once and sets the translator's ``.grad``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from gsrl.dynamics import ForwardModel, rollout, rollout_prefix
from gsrl.translator import PopulationMLP, Translator


@dataclass
class Pairs:
    """Sampled target pairs: windows' starts, actions and k (W, m), and each pair's o⁺_{s+k+1}."""

    start: np.ndarray  # (W, d⁺)
    actions: np.ndarray  # (W, λ[, A])
    k: np.ndarray  # (W, m)
    obs_plus: np.ndarray  # (W·m, d⁺), pairs in window order, then in draw order
    stored: np.ndarray | None  # (W·m, P, d) the pairs' stored targets (targets=stored)
    terminal: np.ndarray | None = None  # (W·m,) bool: o⁺_{s+k+1} ended its episode by termination


@dataclass
class Loss:
    """Every member's loss terms: translation per dimension (P, d), reconstruction (P,), the
    translations μ(o⁺_{s+k+1}) (P, d, B) in normalised old units (for the scale-free score), and the
    termination rule's term (P,) (0 without one)."""

    per_dim: torch.Tensor
    reconstruction: torch.Tensor
    translations: torch.Tensor
    termination: torch.Tensor | float = 0.0


@dataclass(frozen=True)
class LossSettings:
    """The loss's constants: Huber's δ, the reconstruction weight β, the scale-free form and its δ,
    and the env's termination box in normalised old units (2, d), if it has one."""

    huber_delta: float
    beta: float
    scale_free: bool
    scale_free_delta: float
    termination_box: torch.Tensor | None = None


def repeat_rows(actions: np.ndarray, members: int) -> torch.Tensor:
    """One copy of the action rows per member (discrete (B, λ) or continuous (B, λ, A))."""
    return torch.from_numpy(np.tile(actions, (members,) + (1,) * (actions.ndim - 1)))


def pair_columns(k: np.ndarray, horizon: int) -> torch.Tensor:
    """Each sampled pair's column in the windows' rollouts flattened to (P, W · horizon, d), for
    windows' k (W, m): pairs in window order, then in draw order."""
    return torch.from_numpy((np.arange(len(k))[:, None] * horizon + k).reshape(-1))


MIN_VAR = 1e-6  # the least variance any spread is divided by, before the buffer's was measured
# The share of a member's spread over the buffer (gsrl.adaptation.GSRL.measure_spread) below which a
# batch's spread does not go: 16 windows can all sit at one state (Pendulum balanced: 61 % of its
# buffer by 4,000 steps, batch spreads 0.0003-0.016 against the buffer's 0.34-0.56), and dividing by
# such a spread blew one update's gradient up and the fit with it (benchmarks/README.md, "Pendulum: a
# spread floor"). Between collapses the narrowest of 50 batches spread 0.03-0.2.
SPREAD_FLOOR = 0.1


def scale_free_score(
    per_dim: torch.Tensor,
    translations: torch.Tensor,
    rec: torch.Tensor,
    beta: float,
    least_var: torch.Tensor | float = MIN_VAR,
) -> torch.Tensor:
    """Members' selection score: translation loss per dimension over the spread of the member's own
    translations (P, B, d) (at least ``least_var`` (P, d)), plus β × reconstruction. A translator that
    shrinks its outputs toward a fixed point of f looks consistent under the raw loss; this score
    does not reward the shrinking."""
    spread = translations.var(1).clamp_min(least_var)  # (P, d) over the batch
    return (per_dim / spread).mean(1) + beta * rec


def scale_free_gradients(
    y: torch.Tensor,
    residual: torch.Tensor,
    delta: float,
    least_var: torch.Tensor | float = MIN_VAR,
    boxed: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """∂/∂y of the scale-free loss, mean Huber_δ((y − ô)/σ) with σ each dimension's spread (standard
    deviation) of the member's own translations y (P, d, B) over the batch (σ² at least ``least_var``
    (P, d), where it has no gradient), ``residual`` = y − ô: the residual's part (P, d, B), which the
    target's gradient mirrors, and the whole gradient, which adds the spread's part.

    Why divided by σ: near the valley floor MountainCar is nearly linear, so f(α·x) ≈ α·f(x) and the
    raw loss falls as μ shrinks toward the floor (the selected member's gain drifted from 0.93 to 0.3
    in 3,000 steps); in units of σ, shrinking gains nothing. Why Huber in those units, with a small δ:
    with the true dynamics, 1 % of windows (a wall or a clip that a translation off by 1e-3 crosses
    or not) held 99.7 % of the squared residual and kept the fit 5x from the truth; beyond δ they pull
    with a bounded force, and since the threshold scales with σ, inflating μ gains nothing either
    (benchmarks/README.md, "A robust scale-free loss"). The channels ``boxed`` (d,) marks, which the
    env's termination box bounds, get no spread part: the box holds their scale, and the spread's
    push, held at the box's ends, warped CartPole's x inside it (benchmarks/README.md, session 46)."""
    var = y.var(2, keepdim=True)
    floor = torch.as_tensor(least_var).unsqueeze(-1)  # (P, d, 1), or (1,) for a number
    sigma = var.clamp_min(floor).sqrt()
    u = residual / sigma
    psi = u.clamp(-delta, delta) / (sigma * y[0].numel())  # ∂loss/∂residual
    d_sigma = (psi * u).sum(2, keepdim=True) * (var > floor)  # −∂loss/∂σ
    if boxed is not None:
        d_sigma = d_sigma * ~boxed[:, None]
    grad = psi - d_sigma * (y - y.mean(2, keepdim=True)) / ((y.shape[2] - 1) * sigma)
    return psi, grad


def termination_term(
    y: torch.Tensor, terminal: torch.Tensor, box: torch.Tensor, scale: torch.Tensor | float
) -> tuple[torch.Tensor, torch.Tensor]:
    """The termination rule's loss (P,) and ∂/∂y (P, d, B) on translations y (P, d, B): one whose
    step did not end the episode lies inside the box (low, high) (2, d), one that ended it lies
    outside (squared distance to the box, or inside it to its nearest face, over ``scale``).

    Why: the rule is known from before the change and the loop sees when an episode ends, so it
    anchors what the dynamics leave free (CartPole's x offset: f is the same for every x)."""
    low, high = box[0][None, :, None], box[1][None, :, None]
    inside = ~terminal[None, None, :]
    beyond = ((y - high).clamp_min(0) - (low - y).clamp_min(0)) * inside  # (P, d, B), signed
    to_high, to_low = high - y, y - low
    depth = torch.minimum(to_high, to_low)  # > 0 inside; inf where a channel has no bound
    face = depth.argmin(1, keepdim=True)  # the nearest face's channel (P, 1, B)
    gap = depth.gather(1, face).clamp_min(0) * terminal  # how deep inside a terminal translation is
    toward = torch.where(to_high.gather(1, face) <= to_low.gather(1, face), 1.0, -1.0)
    scale = torch.as_tensor(scale, dtype=y.dtype).expand_as(y)
    face_scale = scale.gather(1, face)
    n = y.shape[1] * y.shape[2]
    loss = ((beyond**2 / scale).sum((1, 2)) + (gap**2 / face_scale).sum((1, 2))) / n
    grad = 2 * beyond / (scale * n)
    grad = grad.scatter_add(1, face, -2 * toward * gap / (face_scale * n))
    return loss, grad


def pair_loss(
    tr: Translator,
    y: torch.Tensor,
    obs_columns: torch.Tensor,
    target: torch.Tensor,
    s: LossSettings,
    least_var: torch.Tensor | float = MIN_VAR,
    terminal: np.ndarray | None = None,
) -> tuple[Loss, torch.Tensor, torch.Tensor]:
    """Equation 9 on the pairs' translations y (P, d, B) against targets (P, B, d), with the decoder's
    weight gradients set: the loss, ∂loss/∂y, and the residual's part of it (what the target's
    gradient mirrors, with the opposite sign); the scale-free spreads are at least ``least_var``.
    With the env's termination box and the pairs' ``terminal`` flags, its term too."""
    target_columns = target.transpose(1, 2)  # (P, d, B)
    delta = s.huber_delta
    per_dim = nn.functional.huber_loss(y, target_columns, delta=delta, reduction="none").mean(2)
    if s.scale_free:
        boxed = torch.isfinite(s.termination_box[1]) if s.termination_box is not None else None
        grad_target_y, grad_y = scale_free_gradients(
            y, y - target_columns, s.scale_free_delta, least_var, boxed
        )
    else:
        grad_y = (y - target_columns).clamp(-delta, delta) / y[0].numel()
        grad_target_y = grad_y
    recon, hidden_decoder = tr.mu_inv.forward_columns(y)
    rec = nn.functional.huber_loss(recon, obs_columns.expand_as(recon), delta=delta, reduction="none")
    weights, batch = tr.recon_weights, recon.shape[2]  # (P, view, 1): each member's target entries
    grad_recon = (recon - obs_columns).clamp(-delta, delta) * weights * (s.beta / batch)
    grad_y = grad_y + tr.mu_inv.backward_columns(y, hidden_decoder, grad_recon, input_grad=True)
    termination = 0.0
    if s.termination_box is not None and terminal is not None:
        floor = torch.as_tensor(least_var).unsqueeze(-1)
        scale = y.var(2, keepdim=True).clamp_min(floor) if s.scale_free else 1.0  # as the residual's
        termination, grad_term = termination_term(y, torch.from_numpy(terminal), s.termination_box, scale)
        grad_y = grad_y + grad_term
    return Loss(per_dim, (rec * weights).sum(1).mean(1), y, termination), grad_y, grad_target_y


def window_rollouts(f: ForwardModel, x0: torch.Tensor, actions: np.ndarray, k: np.ndarray) -> torch.Tensor:
    """f's predictions from start translations x0 (P, W, d) in old units through the windows' actions,
    each window once, to the largest of its k (W, m): (P, W, max k + 1, d) in old units.
    Differentiable w.r.t. x0 in the caller's grad mode."""
    members, windows = x0.shape[:2]
    return rollout_prefix(
        f,
        x0.reshape(members * windows, -1),
        repeat_rows(actions, members),
        torch.from_numpy(np.tile(k.max(1) + 1, members)),
    ).reshape(members, windows, -1, x0.shape[-1])


def gather_targets(tr: Translator, preds: torch.Tensor, k: np.ndarray) -> torch.Tensor:
    """The sampled pairs' predictions out of the windows' rollouts (P, W, horizon, d), in
    normalised old units: (P, W·m, d)."""
    flat = preds.flatten(1, 2)[:, pair_columns(k, preds.shape[2])]
    return tr.to_normalised(flat)


def through_rollout(
    tr: Translator, preds: torch.Tensor, x0: torch.Tensor, grad_target_y: torch.Tensor, k: np.ndarray
) -> torch.Tensor:
    """∂loss/∂μ(o⁺_s) (P, d, W) through the targets: the residual's gradient, negated, scattered back
    onto the rollout's pairs (the gather's backward sums repeats) and through f to its starts."""
    grad_target = -grad_target_y.transpose(1, 2) / tr.half_range
    grad_preds = torch.zeros_like(preds).flatten(1, 2)
    grad_preds.index_add_(1, pair_columns(k, preds.shape[2]), grad_target)
    (grad_x0,) = torch.autograd.grad(preds, x0, grad_preds.view_as(preds))
    return (grad_x0 * tr.half_range).transpose(1, 2)


@torch.no_grad()
def attached_loss(
    tr: Translator, f: ForwardModel, pairs: Pairs, s: LossSettings, least_var: torch.Tensor | float = MIN_VAR
) -> Loss:
    """``targets=attached``: starts and pairs in one forward pass of μ, the targets rolled out from
    μ(o⁺_s) with autograd, and the gradient through both ends of the residual (spreads at least
    ``least_var``, as in :func:`pair_loss`)."""
    windows = len(pairs.start)
    rows = torch.cat([torch.from_numpy(pairs.start), torch.from_numpy(pairs.obs_plus)])
    columns = tr.standardise(rows).T.contiguous()  # (d⁺, W + B); contiguous: 1.7x faster backward
    y_all, hidden = tr.mu.forward_columns(columns)
    y = y_all[:, :, windows:].contiguous()  # the decoder's input
    x0 = tr.to_old(y_all[:, :, :windows].transpose(1, 2)).requires_grad_()
    with torch.enable_grad():
        preds = window_rollouts(f, x0, pairs.actions, pairs.k)
    target = gather_targets(tr, preds.detach(), pairs.k)
    loss, grad_y, grad_target_y = pair_loss(tr, y, columns[:, windows:], target, s, least_var, pairs.terminal)
    grad_starts = through_rollout(tr, preds, x0, grad_target_y, pairs.k)
    tr.mu.backward_columns(columns, hidden, torch.cat([grad_starts, grad_y], 2))
    return loss


@torch.no_grad()
def stored_loss(
    tr: Translator, pairs: Pairs, s: LossSettings, least_var: torch.Tensor | float = MIN_VAR
) -> Loss:
    """``targets=stored``: the pairs' targets are the constants stored with their windows."""
    columns = tr.standardise(torch.from_numpy(pairs.obs_plus)).T.contiguous()
    y, hidden = tr.mu.forward_columns(columns)
    target = torch.from_numpy(pairs.stored).transpose(0, 1)  # (P, B, d)
    loss, grad_y, _ = pair_loss(tr, y, columns, target, s, least_var, pairs.terminal)
    tr.mu.backward_columns(columns, hidden, grad_y)
    return loss


@torch.no_grad()
def insertion_targets(
    tr: Translator, target_mu: PopulationMLP, f: ForwardModel, start: np.ndarray, actions: np.ndarray
) -> np.ndarray:
    """ô for every member from μ̄(o⁺_s), k = 1..λ, normalised old units (n, P, λ, d): what
    ``targets=stored`` keeps with each window when it enters the buffer."""
    members, batch = tr.members, start.shape[0]
    x0 = tr.to_old(target_mu(tr.standardise(torch.from_numpy(start))))
    future = rollout(f, x0.reshape(members * batch, -1), repeat_rows(actions, members))
    normalised = tr.to_normalised(future).reshape(members, batch, actions.shape[1], -1)
    return normalised.transpose(0, 1).numpy()
