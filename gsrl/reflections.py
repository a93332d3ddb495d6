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
"""

from __future__ import annotations

import itertools
import logging
from typing import Any

import numpy as np
import torch

from gsrl.confidence import draw_probe, probe_residuals

log = logging.getLogger(__name__)

REFLECT_EVERY = 500  # env steps between tries
REFLECT_WINDOWS = 256  # buffered windows each try is judged on
REFLECT_GAIN = 0.8  # a member takes a reflection whose residual is below this share of its own
REFLECT_SEED = 0x5EF  # the probes' own generator, seeded with the env step: the loop's draws are untouched
MIRROR_LEARNED = 0.3  # an acting member whose residual is below this has a mirror image worth keeping ...
MIRROR_RIVAL = 1.25  # ... if that image's residual is within this factor of its own ...
MIRROR_HELD = 0.1  # ... and no member's translations are within this RMS of it (normalised units)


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


def choose_reflections(residuals: torch.Tensor, patterns: torch.Tensor) -> dict[int, torch.Tensor]:
    """The members that take a reflection, each with its best pattern: those whose best reflected
    residual is below ``REFLECT_GAIN`` × their own."""
    best = residuals[:, 1:].argmin(1)
    gains = residuals[:, 1:].gather(1, best[:, None])[:, 0] / residuals[:, 0].clamp_min(1e-12)
    return {int(p): patterns[best[p]] for p in torch.nonzero(gains < REFLECT_GAIN).flatten()}


def mirror_rival(
    residuals: torch.Tensor,
    patterns: torch.Tensor,
    acting: int,
    scores: torch.Tensor,
    translations: torch.Tensor,
) -> tuple[int, torch.Tensor] | None:
    """The member to become the acting member's mirror image, and its pattern, where the data barely
    tell the two apart and no member holds that image yet: the worst-scoring member (fresh ones
    first). None otherwise."""
    best = int(residuals[acting, 1:].argmin())
    ratio = float(residuals[acting, 1 + best] / residuals[acting, 0].clamp_min(1e-12))
    if not (residuals[acting, 0] < MIRROR_LEARNED and ratio < MIRROR_RIVAL):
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
    """One try: members that a mirror image of their translation makes clearly more consistent take
    it; where the acting member's is about as consistent, a member becomes it."""
    residuals, translations = reflected_residuals(agent, agent.patterns)
    pop = agent.population
    rival = mirror_rival(residuals, agent.patterns, pop.selected, pop.running_loss, translations)
    if rival is not None:
        pop.mirror_into(pop.selected, *rival)
        log.info(
            "mirror rival at env step %d: member %d is member %d's mirror",
            agent.env_steps,
            rival[0],
            pop.selected,
        )
    for member, signs in choose_reflections(residuals, agent.patterns).items():
        pop.reflect(member, signs)
        flipped = [i for i, sign in enumerate(signs.tolist()) if sign < 0]
        log.info(
            "reflection at env step %d: member %d negates old channels %s (residual %.3g -> %.3g)",
            agent.env_steps,
            member,
            flipped,
            residuals[member, 0],
            residuals[member, 1:].min(),
        )
