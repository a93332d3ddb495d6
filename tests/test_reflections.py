"""Reflections: a member on the mirror image of the right translation takes it; a right one never does."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch
from test_adaptation import make_agent

from gsrl.reflections import (
    CONTRAST_Z,
    MIRROR_LEARNED,
    MIRROR_RIVAL,
    REFLECT_GAIN,
    action_contrast,
    action_evidence,
    best_patterns,
    choose_reflections,
    mirror_rival,
    mirrored_actions,
    reflected_residuals,
    sign_patterns,
)


def test_sign_patterns_are_every_pattern_but_the_identity():
    patterns = sign_patterns(3)
    assert patterns.shape == (7, 3) and not (patterns == 1).all(1).any()
    assert len({tuple(p.tolist()) for p in patterns}) == 7 and set(patterns.flatten().tolist()) == {-1.0, 1.0}


def test_a_reflection_negates_the_channels_and_the_decoder_follows():
    """μ's output (and its acting copy) is negated on the marked channels, the decoder reconstructs
    the negated translation as it did the old one, Adam's momentum turns with the weights, and the
    member's running score starts afresh; the other members are untouched."""
    agent = make_agent("swap_scale", population=3, acting_average=0.1, learning_starts=20)
    for _ in range(60):
        agent.step()
    tr, pop = agent.translator, agent.population
    obs = torch.from_numpy(agent.buffer.start[:32])
    before, acting_before = tr.encode(obs), pop.acting_mu(tr.standardise(obs))
    rebuilt = tr.mu_inv(before)
    momentum = agent.optimiser.state[tr.mu.w2]["exp_avg"].clone()
    signs = torch.tensor([-1.0, 1.0])
    pop.reflect(1, signs)
    after = tr.encode(obs)
    torch.testing.assert_close(after[1], before[1] * signs)
    torch.testing.assert_close(pop.acting_mu(tr.standardise(obs))[1], acting_before[1] * signs)
    torch.testing.assert_close(after[[0, 2]], before[[0, 2]])
    torch.testing.assert_close(tr.mu_inv(after), rebuilt)
    torch.testing.assert_close(agent.optimiser.state[tr.mu.w2]["exp_avg"][1], momentum[1] * signs)
    assert torch.isinf(pop.running_loss[1]) and torch.isfinite(pop.running_loss[[0, 2]]).all()
    assert pop.reflections == 1


def linear_member(agent, member: int, signs: torch.Tensor, eps: float = 1e-3) -> None:
    """Make ``member`` translate the identity sensor into ``signs`` × the truth (normalised units): a
    tanh layer in its linear range undoing the input's standardisation."""
    tr = agent.translator
    norm, dims = tr.input_norm, tr.centre.shape[0]
    with torch.no_grad():
        for p in (tr.mu.w1, tr.mu.b1, tr.mu.w2, tr.mu.b2):
            p[member] = 0.0
        tr.mu.w1[member, :dims, :dims] = eps * torch.eye(dims)
        tr.mu.w2[member, :dims, :dims] = torch.diag(norm.var.sqrt() / tr.half_range / eps * signs)
        tr.mu.b2[member, 0] = (norm.mean - tr.centre) / tr.half_range * signs


def test_the_mirror_image_takes_the_reflection_and_the_truth_does_not():
    """With the true dynamics, a member translating into the truth negated takes exactly that
    reflection and becomes the truth; the member on the truth takes none."""
    agent = make_agent("identity", population=2, learning_starts=100_000)  # no training
    for _ in range(400):
        agent.step()
    mirror = torch.tensor([-1.0, 1.0])
    linear_member(agent, 0, torch.ones(2))
    linear_member(agent, 1, mirror)
    patterns = sign_patterns(2)
    residuals, _ = reflected_residuals(agent, patterns)
    assert residuals[0, 0] < 0.01 and residuals[0, 1:].min() > 0.2  # MountainCar has no mirror symmetry
    signs, gains = best_patterns(residuals, patterns)
    undecided = torch.zeros(2)
    chosen = choose_reflections(residuals[:, 0], gains, signs, undecided, undecided)
    assert list(chosen) == [1] and torch.equal(chosen[1], mirror)
    assert residuals[1, 1:].min() < REFLECT_GAIN * residuals[1, 0]
    agent.population.reflect(1, chosen[1])
    obs = torch.from_numpy(agent.buffer.start[:64])
    torch.testing.assert_close(agent.translator.encode(obs)[1], agent.translator.encode(obs)[0])


def test_trying_reflections_changes_nothing_the_loop_uses():
    """The probe draws from its own generator and trains nothing."""
    plain, tried = make_agent("swap_scale", reflections=False), make_agent("swap_scale", reflections=False)
    for step in range(300):
        plain.step()
        tried.step()
        if step % 100 == 99:
            reflected_residuals(tried, tried.patterns)
    assert plain.rng.bit_generator.state == tried.rng.bit_generator.state
    for a, b in zip(plain.translator.parameters(), tried.translator.parameters(), strict=True):
        assert np.array_equal(a.detach().numpy(), b.detach().numpy())


def test_mirror_into_makes_a_reflected_copy_of_the_source():
    """The target translates as the source's mirror image, reconstructs o⁺ as the source does, carries
    its Adam moments (momentum turned with the weights), and starts a fresh score and age; the others
    are untouched."""
    agent = make_agent("swap_scale", population=3, acting_average=0.1, learning_starts=20)
    for _ in range(60):
        agent.step()
    tr, pop = agent.translator, agent.population
    obs = torch.from_numpy(agent.buffer.start[:32])
    before = tr.encode(obs)
    second_moment = agent.optimiser.state[tr.mu.w1]["exp_avg_sq"].clone()
    signs = torch.tensor([1.0, -1.0])
    pop.mirror_into(0, 2, signs)
    after = tr.encode(obs)
    torch.testing.assert_close(after[2], before[0] * signs)
    torch.testing.assert_close(
        pop.acting_mu(tr.standardise(obs))[2], pop.acting_mu(tr.standardise(obs))[0] * signs
    )
    torch.testing.assert_close(tr.mu_inv(after)[2], tr.mu_inv(before)[0])
    torch.testing.assert_close(after[:2], before[:2])
    torch.testing.assert_close(agent.optimiser.state[tr.mu.w1]["exp_avg_sq"][2], second_moment[0])
    assert torch.isinf(pop.running_loss[2]) and pop.member_age[2] == 0 and pop.mirrors == 1


def test_mirror_rival_keeps_an_equally_consistent_mirror_image_once():
    """A learned acting member whose best reflection is about as consistent gets a rival: the worst
    member (a fresh one first). Not when a member already holds that image, not when the image is
    clearly worse, not before the acting member has learned."""
    patterns = sign_patterns(2)
    translations = torch.randn(4, 64, 2, generator=torch.Generator().manual_seed(0))
    scores = torch.tensor([0.05, 0.9, 0.7, float("inf")])
    residuals = torch.tensor([[0.05, 0.5, 0.055, 0.6], *[[1.0, 1.0, 1.0, 1.0]] * 3])
    chosen = mirror_rival(residuals, patterns, 0, scores, translations)
    assert chosen is not None and chosen[0] == 3 and torch.equal(chosen[1], patterns[1])
    held = translations.clone()
    held[2] = translations[0] * patterns[1]
    assert mirror_rival(residuals, patterns, 0, scores, held) is None
    worse = residuals.clone()
    worse[0, 1:] = torch.tensor([0.5, 0.1, 0.6])
    assert mirror_rival(worse, patterns, 0, scores, translations) is None
    unlearned = residuals.clone()
    unlearned[0] = torch.tensor([MIRROR_LEARNED, 0.5, MIRROR_LEARNED, 0.6])
    assert mirror_rival(unlearned, patterns, 0, scores, translations) is None


def test_mirrored_actions_reflect_about_the_middle_of_the_space():
    assert mirrored_actions(gym.spaces.Discrete(3), np.array([[0], [1], [2]])).tolist() == [[2], [1], [0]]
    assert mirrored_actions(gym.spaces.Discrete(2, start=1), np.array([1, 2])).tolist() == [2, 1]
    box = gym.spaces.Box(np.array([-2.0], np.float32), np.array([1.0], np.float32))
    np.testing.assert_allclose(mirrored_actions(box, np.array([[-2.0], [0.5]], np.float32)), [[1.0], [-1.5]])


def test_the_action_contrast_says_which_actions_explain_a_translation():
    """With the true dynamics the right translation's transitions are those of the actions taken
    (c ≈ 0, tightly); had the buffer stored the mirrored actions, they are their mirror's (c ≈ 1)."""
    agent = make_agent("identity", population=1, learning_starts=100_000)
    for _ in range(400):
        agent.step()
    linear_member(agent, 0, torch.ones(2))
    idx = np.arange(agent.buffer.size)
    start = agent.translator.encode(torch.from_numpy(agent.buffer.start[idx]))
    future = agent.translator.encode(torch.from_numpy(agent.buffer.future[idx, 0]))
    c, se = action_contrast(agent, start, future, idx)
    assert abs(float(c[0])) < 0.02 and float(se[0]) < 0.05
    both = torch.tensor([[-1.0, -1.0]])  # no symmetry of MountainCar: its contrast decides nothing
    own, reflected = action_evidence(agent, both)
    assert own[0] < -CONTRAST_Z and abs(reflected[0]) < CONTRAST_Z
    agent.buffer.actions[:] = mirrored_actions(agent.action_space, agent.buffer.actions)
    c, se = action_contrast(agent, start, future, idx)
    assert abs(float(c[0]) - 1) < 0.02 and float(se[0]) < 0.05
    own, reflected = action_evidence(agent, both)
    assert own[0] > CONTRAST_Z and abs(reflected[0]) < CONTRAST_Z


def test_the_actions_decide_a_reflection_the_residuals_cannot():
    """A learned member takes its reflection where the actions say it is the mirror image, even when
    the reflection is no more consistent, and only then: not where they are undecided, whatever the
    residuals say. A member that has not learned follows the residuals. An acting member the
    actions do not lean against gets no rival."""
    signs = torch.tensor([[-1.0, 1.0]] * 5)
    gains = torch.tensor([1.1, 0.5, 0.5, 1.1, MIRROR_RIVAL + 0.05])
    decided = CONTRAST_Z + 0.5
    own = torch.tensor([decided, -decided, 1.0, decided, decided])
    reflected = torch.tensor([-decided, decided, -1.0, 1.0, -decided])
    learned = torch.full((5,), MIRROR_LEARNED / 2)
    assert list(choose_reflections(learned, gains, signs, own, reflected)) == [0]
    assert list(choose_reflections(torch.full((5,), 1.0), gains, signs, own, reflected)) == [1, 2]
    patterns = sign_patterns(2)
    residuals = torch.tensor([[0.05, 0.5, 0.055, 0.6], *[[1.0, 1.0, 1.0, 1.0]] * 3])
    translations = torch.randn(4, 64, 2, generator=torch.Generator().manual_seed(0))
    scores = torch.tensor([0.05, 0.9, 0.7, float("inf")])
    assert mirror_rival(residuals, patterns, 0, scores, translations) is not None
    assert mirror_rival(residuals, patterns, 0, scores, translations, leans_mirror=False) is None
