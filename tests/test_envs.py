"""Environments: full-state initialisation, episode limits and the hidden-state interface."""

from __future__ import annotations

import numpy as np
import pytest

from gsrl.envs import make_env, old_observation, training_env
from gsrl.errors import ConfigError
from gsrl.perturbations import Linear
from gsrl.specs import env_spec

ENV = "MountainCar-v0"


def test_full_state_init_covers_the_whole_state_space():
    """The paper's training env resets uniformly over position × velocity, not just the valley."""
    env = make_env(ENV, full_state_init=True)
    spec = env_spec(ENV)
    starts = np.array([env.reset(seed=i)[0] for i in range(400)])
    assert np.all(starts >= spec.state_low.astype(np.float32))
    assert np.all(starts <= spec.state_high.astype(np.float32))
    # A uniform draw of 400 puts points in every tenth of each axis (the default init never does).
    for dim in range(2):
        bins = np.linspace(spec.state_low[dim], spec.state_high[dim], 11)
        counts = np.histogram(starts[:, dim], bins)[0]
        assert counts.min() > 10, (dim, counts)


def test_default_init_stays_in_the_valley():
    """The eval env keeps gymnasium's own initialisation (position in [-0.6, -0.4], velocity 0)."""
    env = make_env(ENV)
    starts = np.array([env.reset(seed=i)[0] for i in range(50)])
    assert np.all((starts[:, 0] >= -0.6) & (starts[:, 0] <= -0.4))
    assert np.all(starts[:, 1] == 0)


def test_full_state_init_reset_observation_is_the_hidden_state():
    """After a full-state reset, the returned observation is g(s) of the env's actual state."""
    env = make_env(ENV, full_state_init=True)
    for seed in range(20):
        obs, _ = env.reset(seed=seed)
        np.testing.assert_array_equal(obs, old_observation(env))
        np.testing.assert_array_equal(obs, np.asarray(env.unwrapped.state, np.float32))


def test_full_state_init_is_reproducible_by_seed():
    """Seeded resets give the same start state; different seeds differ."""
    a, b = make_env(ENV, full_state_init=True), make_env(ENV, full_state_init=True)
    np.testing.assert_array_equal(a.reset(seed=11)[0], b.reset(seed=11)[0])
    assert not np.array_equal(a.reset(seed=11)[0], a.reset(seed=12)[0])


def episode_length(env, action) -> int:
    """Steps until the episode ends under a constant action (at most 1,000)."""
    env.reset(seed=0)
    length, done = 0, False
    while not done and length < 1000:
        _, _, terminated, truncated, _ = env.step(action)
        done, length = terminated or truncated, length + 1
    return length


@pytest.mark.parametrize("env, cut, limit", [("pendulum", 10, 200), ("mountain_car", None, 200)])
def test_the_env_the_loop_trains_in_cuts_episodes_at_the_envs_choice(compose_cfg, env, cut, limit):
    """``env.adaptation_episode_steps`` cuts the training env's episodes (Pendulum: 10, more resets
    over the state box); null keeps ``max_episode_steps``; evaluation's episodes keep the limit."""
    cfg = compose_cfg(f"env={env}")
    assert cfg.env.adaptation_episode_steps == cut
    action = np.zeros(1, np.float32) if env == "pendulum" else 1  # MountainCar: noop stays in the valley
    assert episode_length(
        training_env(cfg.env, Linear(np.eye(len(env_spec(cfg.env.id).obs_low)))), action
    ) == (cut or limit)
    assert episode_length(make_env(cfg.env.id, max_episode_steps=cfg.env.max_episode_steps), action) == limit


@pytest.mark.parametrize("limit, expected", [(None, 200), (30, 30)])
def test_max_episode_steps(limit, expected):
    """env.max_episode_steps=null keeps gymnasium's 200-step limit; an integer overrides it."""
    env = make_env(ENV, max_episode_steps=limit)
    env.reset(seed=0)
    length, truncated = 0, False
    while not truncated and length < 1000:
        _, _, terminated, truncated, _ = env.step(1)  # noop never reaches the goal from the valley
        assert not terminated
        length += 1
    assert length == expected


def test_old_observation_sees_through_the_perturbation():
    """The diagnostic ground truth is the unperturbed g(s), while the agent sees g⁺(s)."""
    env = make_env(ENV, Linear([[0.0, 2.0], [0.5, 0.0]]), full_state_init=True)
    obs, _ = env.reset(seed=4)
    for _ in range(20):
        old = old_observation(env)
        np.testing.assert_allclose(obs, [2 * old[1], old[0] / 2], rtol=1e-6)
        obs, *_ = env.step(2)


def test_spec_set_and_get_state_round_trip():
    """set_state/get_state address the same hidden state the dynamics step from."""
    spec = env_spec(ENV)
    env = make_env(ENV)
    env.reset(seed=0)
    spec.set_state(env, np.array([0.1, -0.02]))
    np.testing.assert_array_equal(spec.get_state(env), [0.1, -0.02])
    obs, *_ = env.step(1)
    np.testing.assert_array_equal(obs, spec.observe(spec.get_state(env)))


def test_grid_spans_position_velocity_box():
    """The evaluation grid is points² states covering the corners of the state box."""
    spec = env_spec(ENV)
    grid = spec.grid(5)
    assert grid.shape == (25, 2)
    assert len(np.unique(grid, axis=0)) == 25
    np.testing.assert_allclose(grid.min(0), spec.state_low)
    np.testing.assert_allclose(grid.max(0), spec.state_high)


def test_unknown_env_is_a_config_error():
    """Only envs with a hidden-state interface are supported, and the error says which."""
    with pytest.raises(
        ConfigError, match="env.id='LunarLander-v3'.*'Acrobot-v1', 'CartPole-v1', 'MountainCar-v0'"
    ):
        make_env("LunarLander-v3")
