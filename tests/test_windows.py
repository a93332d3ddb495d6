"""λ-step windows: true futures of their starts, masked at episode ends, sampled uniformly."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from test_adaptation import ENV, PERTURBATIONS, SPEC, make_agent

from gsrl.dynamics import MountainCarOracle, rollout
from gsrl.envs import make_env
from gsrl.policies import action_changed
from gsrl.specs import env_spec
from gsrl.windows import WindowCollector


def replay(perturbation: str, max_steps: int, seed: int, episodes: list[dict]):
    """Re-run the recorded actions in a fresh env: per episode (obs, hidden states, ended)."""
    env = make_env(ENV, PERTURBATIONS[perturbation](), True, max_steps)
    out = []
    obs, _ = env.reset(seed=seed)
    for k, rec in enumerate(episodes):
        if k:
            obs, _ = env.reset()
        seen, hidden, ended = [obs], [SPEC.get_state(env).copy()], False
        for a in rec["actions"]:
            obs, _, terminated, truncated, _ = env.step(a)
            seen.append(obs)
            hidden.append(SPEC.get_state(env).copy())
            ended = terminated or truncated
        out.append((np.array(seen), np.array(hidden), ended))
    return out


def window_masks(buf) -> np.ndarray:
    """(size, λ) bool: which steps of each stored window are real (the buffer stores lengths)."""
    return np.arange(buf.actions.shape[1])[None] < buf.length[: buf.size, None]


def expected_windows(episodes, lookahead: int):
    """(start index, real steps) of every window, in the order the docstring promises."""
    windows = []
    for e, (obs, _, ended) in enumerate(episodes):
        t_end = len(obs) - 1
        for t in range(1, t_end + 1):
            if t >= lookahead:
                windows.append((e, t - lookahead, lookahead))
            if ended and t == t_end:
                windows += [(e, s, t - s) for s in range(max(0, t - lookahead + 1), t)]
    return windows


@pytest.mark.parametrize("perturbation", ["identity", "swap_scale"])
def test_windows_are_true_futures_that_stop_at_episode_ends(perturbation):
    """Every stored window is a real λ-step future of its start, masked after the episode ends."""
    lookahead, max_steps, seed = 5, 30, 3
    agent = make_agent(perturbation, lookahead, max_steps, seed, record=True)
    for _ in range(400):
        agent.step()
    assert agent.episodes >= 10 and agent.updates > 0
    episodes = replay(perturbation, max_steps, seed, agent.env.episodes)
    for rec, (obs, _, ended) in zip(agent.env.episodes, episodes, strict=True):
        np.testing.assert_array_equal(np.array(rec["obs"]), obs)  # the replay is the same world
        assert ended == rec["ended"]
    windows = expected_windows(episodes, lookahead)
    buf = agent.buffer
    assert buf.size == len(windows)
    masks = window_masks(buf)
    partial = 0
    perturb = PERTURBATIONS[perturbation]()
    oracle = MountainCarOracle()
    for i, (e, s, k) in enumerate(windows):
        obs, hidden, _ = episodes[e]
        actions = np.array(agent.env.episodes[e]["actions"])
        np.testing.assert_array_equal(buf.start[i], obs[s])
        np.testing.assert_array_equal(masks[i], np.arange(lookahead) < k)
        np.testing.assert_array_equal(buf.actions[i, :k], actions[s : s + k])
        np.testing.assert_array_equal(buf.future[i, :k], obs[s + 1 : s + 1 + k])
        assert np.all(buf.future[i, k:] == 0) and np.all(buf.actions[i, k:] == 0)
        # the true dynamics from the TRUE start state reproduce the stored observations
        true_start = torch.tensor(hidden[s][None])
        pred = rollout(oracle, true_start, torch.tensor(buf.actions[i : i + 1, :k]))[0].numpy()
        np.testing.assert_allclose(perturb(pred), buf.future[i, :k], rtol=1e-6, atol=1e-7)
        partial += k < lookahead
    assert partial >= 4 * (lookahead - 1)  # many episode ends were exercised


def test_windows_with_lookahead_longer_than_episodes():
    """λ larger than an episode yields only masked windows, one per real start."""
    agent = make_agent(lookahead=12, max_steps=8, learning_starts=10_000, record=True)
    while agent.episodes < 5:
        agent.step()
    assert agent.buffer.size == agent.env_steps  # every real start has exactly one window
    lengths = [len(e["actions"]) for e in agent.env.episodes[:5]]
    expected = np.concatenate([np.arange(t, 0, -1) for t in lengths])
    np.testing.assert_array_equal(window_masks(agent.buffer).sum(1), expected)


def test_sampled_k_is_uniform_inside_each_window():
    """k of a sampled pair is uniform over its window's real steps (the paper's replay of pairs)."""
    agent = make_agent(lookahead=10, max_steps=30)
    for _ in range(200):
        agent.step()
    buf = agent.buffer
    idx, k = buf.sample(np.random.default_rng(0), 200_000)
    k = k[:, 0]
    assert (k < buf.length[idx]).all() and (k >= 0).all()
    full = buf.length[idx] == 10
    np.testing.assert_allclose(np.bincount(k[full], minlength=10) / full.sum(), 0.1, atol=0.005)


def test_pairs_per_window_draws_batch_size_pairs_from_fewer_windows():
    """pairs_per_window m: ⌈B / m⌉ windows, m pairs inside each, every k inside its window."""
    agent = make_agent(lookahead=6, pairs_per_window=4, batch_size=30)
    for _ in range(120):
        agent.step()
    buf = agent.buffer
    idx, k = buf.sample(np.random.default_rng(0), 30, per_window=4)
    assert idx.shape == (8,) and k.shape == (8, 4)  # 32 pairs: the batch rounded up to whole windows
    assert ((k >= 0) & (k < buf.length[idx, None])).all()
    pairs = agent.sample()
    assert pairs.obs_plus.shape == (8 * 4, 2) and pairs.start.shape == (8, 2) and pairs.stored is None


def test_windows_know_which_steps_terminated_their_episode():
    """A window is flagged exactly when its last real step left CartPole's termination box (not
    when a time limit cut the episode): what the termination term of the loss reads."""
    spec = env_spec("CartPole-v1")
    low, high = spec.termination_box
    env = make_env("CartPole-v1", None, True, 12)  # full-state resets: many episodes end early
    collector = WindowCollector(env, 4, seed=0)
    rng = np.random.default_rng(0)
    for _ in range(600):
        collector.step(int(rng.integers(2)))
    w = collector.drain()
    last = w.future[np.arange(len(w.length)), w.length - 1]
    outside = ((last < low) | (last > high)).any(1)
    np.testing.assert_array_equal(w.terminated, outside)
    assert 0 < w.terminated.sum() < (w.length < 4).sum()  # some episodes were cut by the limit instead


def test_switched_share_draws_that_share_of_windows_among_those_whose_actions_changed():
    """With ``switched_share`` q, the first q of the sampled windows saw their action change at or
    before every one of their pairs' steps (the pairs that pin the phase along a flow); the rest stay
    uniform, and at q = 0 the draws are the uniform ones exactly."""
    agent = make_agent(lookahead=10, max_steps=60)
    for _ in range(400):
        agent.step()
    buf = agent.buffer
    a = buf.actions[: buf.size]
    changed_by = np.logical_or.accumulate(a != a[:, :1], axis=1) & window_masks(buf)
    idx, k = buf.sample(np.random.default_rng(1), 4000, per_window=4, switched_share=0.75)
    n = 750
    assert 0.05 < changed_by[window_masks(buf)].mean() < 0.5  # most pairs kept one action
    assert changed_by[idx[:n, None], k[:n]].all() and (k[:n] < buf.length[idx[:n], None]).all()
    rest = changed_by[idx[n:, None], k[n:]].mean()
    assert rest < changed_by[window_masks(buf)].mean() + 0.05  # the rest as uniform as the buffer
    uniform = buf.sample(np.random.default_rng(1), 4000, per_window=4)
    np.testing.assert_array_equal(buf.sample(np.random.default_rng(1), 4000, 4, 0.0)[0], uniform[0])


def test_one_step_windows_have_no_switch_and_stay_uniform():
    """At λ = 1 no window's actions can change: every draw is the uniform one."""
    agent = make_agent(lookahead=1, max_steps=30)
    for _ in range(100):
        agent.step()
    buf = agent.buffer
    draws = [buf.sample(np.random.default_rng(2), 64, 4, share) for share in (0.0, 0.9)]
    np.testing.assert_array_equal(draws[0][0], draws[1][0])
    np.testing.assert_array_equal(draws[0][1], draws[1][1])


def test_a_windows_switch_marks_the_steps_by_which_its_actions_changed():
    """``switch[w] <= k`` is whether window w's actions changed by its step k, at every real step: the
    record the label-free probe reads instead of the actions."""
    agent = make_agent(lookahead=10, max_steps=60)
    for _ in range(400):
        agent.step()
    buf, real = agent.buffer, window_masks(agent.buffer)
    changed = action_changed(buf.actions[: buf.size], discrete=True, tolerance=0.0)
    by_switch = buf.switch[: buf.size, None] <= np.arange(buf.actions.shape[1])
    assert 0 < changed[real].mean() < 1
    np.testing.assert_array_equal(by_switch[real], changed[real])
