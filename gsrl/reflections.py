"""Reflections: a discrete move across the barriers that gradient descent on the consistency loss
cannot cross.

A member can settle on a mirror image of the right translation, some old channels negated about the
centre of the old box. Where the dynamics are nearly symmetric under it, the mirror image is
nearly as consistent as the truth (Acrobot: θ₁, θ₂, θ̇₁, θ̇₂ all negated is a symmetry of the
unforced double pendulum; only the torque breaks it), and no path of small steps leads from one to
the other: on the way a channel passes through zero, where μ explains nothing. So every
``REFLECT_EVERY`` env steps each member's translations are tried with every pattern of signs, on the
same kind of probe of the buffer as the label-free confidence's (o⁺, the loop's actions, f; no
ground truth), and a member takes the pattern that makes it clearly more consistent. A member
that is right never does: each of its reflections breaks the dynamics it follows. The probe has its
own generator, so a run in which no member takes a reflection is the run without them.

Where the symmetry is broken only weakly (Acrobot's torque moves θ̇₂ by under 2 % of its range a
step), the acting member and its mirror image are about equally consistent on the buffer (ratios
0.93–1.05 over 4,096 windows, and the sign of the difference flips between tries), so neither is
*clearly* better. Then the mirror image is kept as a **rival**: the worst member becomes a reflected
copy of the acting one, both train on, and selection takes whichever the data come to favour: the
truth can fit the torque's effect, its mirror image cannot.

The residuals tell the two apart poorly because the torque's effect is a small part of them; the
**actions** tell them apart directly. A mirror image of the state maps the dynamics under an action
onto those under the mirrored action (a → n − 1 − a), so a member on the mirror image sees transitions
that the actions it did *not* take explain: the share c of f(x, ā) − f(x, a) in its residual is ≈ 1,
against ≈ 0 for the truth, to a few hundredths on 4,096 transitions where the residual ratio is
0.8–1.3 (benchmarks/README.md, session 29). Where that evidence decides (``CONTRAST_Z`` standard
errors), it chooses between a member and its reflection; the rival is kept for the acting member
the actions lean against without deciding.
"""

from __future__ import annotations

import itertools
import logging
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from gsrl.confidence import draw_probe, probe_residuals
from gsrl.consistency import repeat_rows
from gsrl.dynamics import rollout

log = logging.getLogger(__name__)

REFLECT_EVERY = 500  # env steps between tries
REFLECT_WINDOWS = 256  # buffered windows each try is judged on
REFLECT_GAIN = 0.8  # a member takes a reflection whose residual is below this share of its own
REFLECT_SEED = 0x5EF  # the probes' own generator, seeded with the env step: the loop's draws are untouched
MIRROR_LEARNED = 0.3  # a member below this residual has learned: only the actions decide its reflections,
# and if acting, its mirror image is worth keeping ...
MIRROR_RIVAL = 1.25  # ... if that image's residual is within this factor of its own ...
MIRROR_HELD = 0.1  # ... and no member's translations are within this RMS of it (normalised units)
CONTRAST_WINDOWS = 4096  # buffered transitions the action contrast is measured on
CONTRAST_Z = 3.0  # standard errors from ½ at which the action contrast decides between two images


def sign_patterns(dims: int) -> torch.Tensor:
    """Every pattern of signs over the old channels but the identity: (2^d − 1, d), ±1."""
    return torch.tensor(list(itertools.product((1.0, -1.0), repeat=dims))[1:])


@torch.no_grad()
def reflected_residuals(agent: Any, patterns: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Every member's scale-free residual on a probe of the buffer, as it is (column 0) and with each
    sign pattern applied to its translations in normalised old units: (P, 1 + patterns); and the
    probe's start translations (P, W, d), normalised."""
    buf, tr = agent.buffer, agent.translator
    idx, k = draw_probe(buf, np.random.default_rng([REFLECT_SEED, agent.env_steps]), REFLECT_WINDOWS)
    signs = torch.cat([torch.ones(1, patterns.shape[1]), patterns])  # (S, d)
    start = tr.encode(torch.from_numpy(buf.start[idx]))  # (P, W, d) normalised
    future = tr.encode(torch.from_numpy(buf.future[idx, k[:, 0]]))  # (P, W, d)
    members, windows, dims = start.shape
    starts = (start[:, None] * signs[None, :, None]).reshape(-1, windows, dims)  # (P·S, W, d)
    y = (future[:, None] * signs[None, :, None]).reshape(-1, windows, dims)
    return probe_residuals(agent, tr.to_old(starts), y, idx, k).reshape(members, len(signs)), start


def mirrored_actions(space: gym.Space, actions: np.ndarray) -> np.ndarray:
    """Each action reflected about the middle of the action space: a → n − 1 − a, or low + high − a."""
    if isinstance(space, gym.spaces.Discrete):
        return space.start + space.n - 1 - (actions - space.start)
    return (space.low + space.high - actions).astype(actions.dtype)


@torch.no_grad()
def action_contrast(
    agent: Any, start: torch.Tensor, future: torch.Tensor, idx: np.ndarray
) -> tuple[torch.Tensor, torch.Tensor]:
    """How much of each set of translated one-step transitions (start, future: (B, W, d), normalised)
    the mirrored actions explain: the least-squares share c of f(x, ā) − f(x, a) in the residual
    (0: the actions taken explain them; 1: their mirror images do), and its standard error: (B,), (B,)."""
    tr, buf = agent.translator, agent.buffer
    sets, windows, dims = start.shape
    x0 = tr.to_old(start).reshape(sets * windows, dims)
    taken = buf.actions[idx, :1]
    pred = [
        tr.to_normalised(rollout(agent.forward_model, x0, repeat_rows(a, sets))[:, 0])
        for a in (taken, mirrored_actions(agent.action_space, taken))
    ]
    spread = future.std(-2, keepdim=True).clamp_min(1e-6)
    residual = (future - pred[0].view_as(start)) / spread
    delta = (pred[1] - pred[0]).view_as(start) / spread
    u, v = (residual * delta).sum(-1), delta.pow(2).sum(-1)
    total = v.sum(-1).clamp_min(1e-12)
    c = u.sum(-1) / total
    return c, (u - c[:, None] * v).pow(2).sum(-1).sqrt() / total


@torch.no_grad()
def action_evidence(agent: Any, signs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Each member's action contrast as it is and with its ``signs`` (P, d) applied, in standard
    errors from ½: positive where the mirrored actions explain its transitions better than the
    actions taken, negative where the actions taken do: (P,), (P,)."""
    buf, tr = agent.buffer, agent.translator
    rng = np.random.default_rng([REFLECT_SEED, agent.env_steps, 1])
    idx = rng.integers(0, buf.size, min(CONTRAST_WINDOWS, buf.size))
    start = tr.encode(torch.from_numpy(buf.start[idx]))  # (P, W, d)
    future = tr.encode(torch.from_numpy(buf.future[idx, 0]))
    flips = signs[:, None, :]
    c, se = action_contrast(
        agent, torch.cat([start, start * flips]), torch.cat([future, future * flips]), idx
    )
    z = (c - 0.5) / se.clamp_min(1e-12)
    return z[: len(signs)], z[len(signs) :]


def best_patterns(residuals: torch.Tensor, patterns: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Each member's most consistent reflection (P, d), and its residual over the member's own (P,)."""
    best = residuals[:, 1:].argmin(1)
    gains = residuals[:, 1:].gather(1, best[:, None])[:, 0] / residuals[:, 0].clamp_min(1e-12)
    return patterns[best], gains


def choose_reflections(
    residuals: torch.Tensor,
    gains: torch.Tensor,
    signs: torch.Tensor,
    own: torch.Tensor,
    reflected: torch.Tensor,
) -> dict[int, torch.Tensor]:
    """The members that take their best reflection (``signs``, at ``gains``). A member that has
    learned (``residuals`` (P,) below ``MIRROR_LEARNED``) only where the actions say it is the mirror
    image and its reflection is not (``own``, ``reflected``: their action evidence beyond
    ``CONTRAST_Z``) and the reflection is about as consistent (``MIRROR_RIVAL``): its residuals
    cannot tell the two apart (a right member's mirror image came out at 0.45–0.78 × its residual
    on the probe). One that has not, where the reflection is clearly more consistent
    (``REFLECT_GAIN``): its contrast sits near ½ whatever it translates, and decides nothing."""
    learned = residuals < MIRROR_LEARNED
    by_actions = learned & (own > CONTRAST_Z) & (reflected < -CONTRAST_Z) & (gains < MIRROR_RIVAL)
    take = by_actions | (~learned & (gains < REFLECT_GAIN))
    return {int(p): signs[p] for p in torch.nonzero(take).flatten()}


def mirror_rival(
    residuals: torch.Tensor,
    patterns: torch.Tensor,
    acting: int,
    scores: torch.Tensor,
    translations: torch.Tensor,
    leans_mirror: bool = True,
) -> tuple[int, torch.Tensor] | None:
    """The member to become the acting member's mirror image, and its pattern, where the residuals
    barely tell the two apart, the actions lean to the image without deciding (``leans_mirror``),
    and no member holds that image yet: the worst-scoring member (fresh ones first). None otherwise."""
    best = int(residuals[acting, 1:].argmin())
    ratio = float(residuals[acting, 1 + best] / residuals[acting, 0].clamp_min(1e-12))
    if not leans_mirror or not (residuals[acting, 0] < MIRROR_LEARNED and ratio < MIRROR_RIVAL):
        return None
    signs = patterns[best]
    gap = (translations - translations[acting] * signs).pow(2).mean((1, 2)).sqrt()
    gap[acting] = float("inf")
    if gap.min() < MIRROR_HELD:
        return None
    worst = scores.clone()
    worst[acting] = -float("inf")
    return int(torch.argmax(torch.nan_to_num(worst, posinf=1e30))), signs


def reflect(agent: Any) -> None:
    """One try: members that a mirror image of their translation makes more consistent, by the
    residuals or by the actions, take it; where the data cannot tell the acting member from its
    mirror image, a member becomes that image."""
    residuals, translations = reflected_residuals(agent, agent.patterns)
    signs, gains = best_patterns(residuals, agent.patterns)
    own, reflected = action_evidence(agent, signs)
    pop = agent.population
    acting = pop.selected
    leans = bool(0 < own[acting] <= CONTRAST_Z)
    rival = mirror_rival(residuals, agent.patterns, acting, pop.running_loss, translations, leans)
    if rival is not None:
        pop.mirror_into(acting, *rival)
        log.info(
            "mirror rival at env step %d: member %d is member %d's mirror", agent.env_steps, rival[0], acting
        )
    for member, pattern in choose_reflections(residuals[:, 0], gains, signs, own, reflected).items():
        pop.reflect(member, pattern)
        flipped = [i for i, sign in enumerate(pattern.tolist()) if sign < 0]
        log.info(
            "reflection at env step %d: member %d negates old channels %s "
            "(residual %.3g -> %.3g; action evidence %+.1f -> %+.1f)",
            agent.env_steps,
            member,
            flipped,
            residuals[member, 0],
            gains[member] * residuals[member, 0],
            own[member],
            reflected[member],
        )
