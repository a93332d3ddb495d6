"""Evaluation with ground truth: lockstep episodes, agreement, ground-truth error, recovery."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from gsrl.envs import make_env
from gsrl.evaluation import Evaluator, run_episodes
from gsrl.perturbations import Linear
from gsrl.policies import MountainCarHeuristic, policy_actions
from gsrl.specs import env_spec

ENV = "MountainCar-v0"
SPEC = env_spec(ENV)
SWAP = Linear([[0.0, 2.0], [0.5, 0.0]])
CENTRE = torch.tensor([-0.3, 0.0])
HALF_RANGE = torch.tensor([0.9, 0.07])


def exact_inverse(obs_plus: torch.Tensor) -> torch.Tensor:
    """μ* for swap_scale: [2·v, p/2] -> [p, v]."""
    return torch.stack([2 * obs_plus[..., 1], obs_plus[..., 0] / 2], dim=-1)


@pytest.fixture(scope="module")
def evaluator() -> Evaluator:
    return Evaluator(SPEC, SWAP, MountainCarHeuristic(), episodes=4, seed=100, grid=15)


def test_perfect_translator_recovers_exactly(evaluator):
    """The exact inverse of the perturbation reproduces the source policy: agreement 1, error 0."""
    metrics = evaluator.evaluate(exact_inverse)
    assert metrics["eval/agreement"] == 1.0
    assert metrics["translator/gt_error"] < 1e-6
    assert metrics["translator/gt_error_grid"] < 1e-6
    assert metrics["eval/return"] == evaluator.source_return
    assert evaluator.source_return > -200  # the heuristic does reach the goal
    assert evaluator.recovered(metrics, tolerance=0.05, threshold=0.95)


def test_constant_translator_agrees_only_by_chance(evaluator):
    """A translator that ignores its input agrees on the share of states with that action only."""
    const = lambda o: CENTRE.expand(o.shape[0], 2).clone()  # noqa: E731  velocity 0 -> push right
    metrics = evaluator.evaluate(const)
    share = float((evaluator.grid_actions == 2).mean())
    assert metrics["eval/agreement"] == pytest.approx(share)
    assert metrics["eval/agreement"] < 0.75
    assert metrics["translator/gt_error_grid"] > 0.3
    assert metrics["eval/return"] < evaluator.source_return
    assert not evaluator.recovered(metrics, tolerance=0.05, threshold=0.95)


def test_gt_error_per_dimension_is_in_normalised_old_units(evaluator):
    """A translator off by a known amount in one dimension reports exactly that error there."""

    def shifted(o):
        x = exact_inverse(o)
        return x + torch.tensor([0.09, 0.0])  # 0.1 half-ranges off in position only

    metrics = evaluator.evaluate(shifted)
    assert metrics["translator/gt_error_position"] == pytest.approx(0.1, rel=1e-4)
    assert metrics["translator/gt_error_velocity"] < 1e-6
    assert metrics["translator/gt_error"] == pytest.approx(0.1 / np.sqrt(2), rel=1e-4)


def test_grid_policy_map_matches_source_for_perfect_translator(evaluator):
    """The translated policy map π(μ(g⁺(s))) is the source map when μ is exact."""
    translated = evaluator.grid_actor_actions(evaluator.translated_actor(exact_inverse))
    np.testing.assert_array_equal(translated, evaluator.grid_actions)
    assert evaluator.grid_actions.shape == (15 * 15,)


def test_lockstep_episodes_equal_one_by_one_episodes():
    """Running seeds together gives the same returns and lengths as running each alone."""
    policy = MountainCarHeuristic()
    act = lambda o: policy_actions(policy, exact_inverse(torch.as_tensor(o)).numpy())  # noqa: E731
    seeds = [5, 6, 7]
    together = run_episodes(ENV, SWAP, act, seeds, SPEC, max_episode_steps=150)
    for i, seed in enumerate(seeds):
        alone = run_episodes(ENV, SWAP, act, [seed], SPEC, max_episode_steps=150)
        assert alone.returns[0] == together.returns[i]
        assert alone.lengths[0] == together.lengths[i]
    assert together.observations.shape == (together.lengths.sum(), 2)
    # the agent saw g⁺(s) while the ground truth is g(s) of the same step
    np.testing.assert_allclose(together.observations, SWAP(together.old_observations), atol=1e-7)


def test_episode_returns_match_a_manual_rollout():
    """A lockstep episode's return is the negative step count to the goal, as gymnasium says."""
    policy = MountainCarHeuristic()
    eps = run_episodes(ENV, None, lambda o: policy_actions(policy, o), [42], SPEC)
    env = make_env(ENV)
    obs, _ = env.reset(seed=42)
    total, done = 0.0, False
    while not done:
        obs, reward, terminated, truncated, _ = env.step(int(policy_actions(policy, obs[None])[0]))
        total += reward
        done = terminated or truncated
    assert eps.returns[0] == total and eps.lengths[0] == -total


def test_recovered_needs_return_agreement_and_kappa(evaluator):
    """Recovery is return within tolerance of the source AND agreement above its threshold AND
    Cohen's κ above its own."""
    src = evaluator.source_return
    ok = {"eval/return": src * 1.04, "eval/agreement": 0.96, "eval/kappa": 0.91}
    assert evaluator.recovered(ok, 0.05, 0.95, 0.9)
    assert not evaluator.recovered({**ok, "eval/return": src * 1.06}, 0.05, 0.95, 0.9)
    assert not evaluator.recovered({**ok, "eval/agreement": 0.94}, 0.05, 0.95, 0.9)
    assert not evaluator.recovered({**ok, "eval/kappa": 0.89}, 0.05, 0.95, 0.9)


def test_a_constant_actor_cannot_score_high_balanced_agreement(evaluator):
    """Always π's most common action on the grid: agreement is that action's share, but the balanced
    agreement is 1 / (number of π's actions) — and an exact translator scores 1 on both."""
    counts = np.bincount(evaluator.grid_actions)
    common = int(np.argmax(counts))
    constant = np.full(len(evaluator.grid_actions), common)
    assert evaluator.agreement(constant) == pytest.approx(counts.max() / counts.sum())
    assert evaluator.balanced_agreement(constant) == pytest.approx(1 / np.count_nonzero(counts))
    exact = evaluator.grid_actor_actions(evaluator.translated_actor(exact_inverse))
    assert evaluator.balanced_agreement(exact) == evaluator.agreement(exact) == 1.0


def test_kappa_is_zero_for_chance_actors_and_one_for_an_exact_one(evaluator):
    """Cohen's κ: a constant actor, or π's own grid actions shuffled over the states, agrees only
    by chance (κ ≈ 0); an exact translator scores 1."""
    common = int(np.argmax(np.bincount(evaluator.grid_actions)))
    assert evaluator.kappa(np.full(len(evaluator.grid_actions), common)) == pytest.approx(0.0, abs=1e-12)
    shuffled = np.random.default_rng(0).permutation(evaluator.grid_actions)
    assert abs(evaluator.kappa(shuffled)) < 0.1 < evaluator.agreement(shuffled)
    exact = evaluator.grid_actor_actions(evaluator.translated_actor(exact_inverse))
    assert evaluator.kappa(exact) == 1.0


def test_kappa_of_continuous_actions_counts_chance_within_the_tolerance():
    """Pendulum's torques: a constant torque agrees by chance only (κ = 0), π itself fully."""
    from gsrl.policies import PendulumHeuristic

    spec = env_spec("Pendulum-v1")
    ev = Evaluator(spec, Linear(np.eye(3)), PendulumHeuristic(), episodes=1, seed=0, grid=9)
    assert ev.kappa(np.full_like(ev.grid_actions, 2.0)) == pytest.approx(0.0, abs=1e-12)
    assert ev.kappa(ev.grid_actions.copy()) == 1.0


def test_continuous_actions_are_balanced_by_quartiles_of_the_source_action():
    """Pendulum's torques: four classes by π's torque quartiles (saturated torques share one)."""
    from gsrl.evaluation import action_classes

    torques = np.concatenate([np.full(50, -2.0), np.linspace(-1, 1, 100), np.full(50, 2.0)])[:, None]
    classes = action_classes(torques)
    assert classes.min() == 0 and len(np.unique(classes)) >= 3
    assert len(np.unique(classes[:50])) == 1 and len(np.unique(classes[-50:])) == 1
