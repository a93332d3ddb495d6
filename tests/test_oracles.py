"""True-dynamics oracles against gymnasium, their env specs, and the MountainCar rollout's backward."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

from gsrl.dynamics import oracle, rollout
from gsrl.envs import make_env, old_observation
from gsrl.oracles import AcrobotOracle, CartPoleOracle
from gsrl.policies import heuristic, policy_actions
from gsrl.specs import env_spec

ORACLE_ENVS = ["CartPole-v1", "Acrobot-v1"]


def gymnasium_steps(env_id: str, n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(g(s), a, g(s')) from gymnasium's own step, from states uniform over the spec's state box."""
    spec = env_spec(env_id)
    rng = np.random.default_rng(seed)
    env = gym.make(env_id).unwrapped
    env.reset(seed=seed)
    states = rng.uniform(spec.state_low, spec.state_high, (n, len(spec.state_low)))
    actions = rng.integers(0, env.action_space.n, n)
    nxt = np.empty((n, len(spec.obs_low)))
    for i in range(n):
        spec.set_state(env, states[i])
        env.steps_beyond_terminated = None  # CartPole: no "already terminated" warning
        env.step(int(actions[i]))
        nxt[i] = exact_observe(env_id, spec.get_state(env))
    return exact_observe(env_id, states), actions, nxt


def exact_observe(env_id: str, states: np.ndarray) -> np.ndarray:
    """g(s) in float64 (the spec's g rounds to float32, as the env does)."""
    if env_id == "Acrobot-v1":
        t1, t2 = states[..., 0], states[..., 1]
        return np.stack([np.cos(t1), np.sin(t1), np.cos(t2), np.sin(t2), states[..., 2], states[..., 3]], -1)
    return np.asarray(states, dtype=np.float64)


@pytest.mark.parametrize("env_id", ORACLE_ENVS)
def test_oracle_matches_gymnasium_over_many_random_steps(env_id):
    """One batched oracle call on 5,000 random states equals gymnasium's step to 1e-9 (float64)."""
    obs, actions, nxt = gymnasium_steps(env_id, 5000, seed=0)
    pred = oracle(env_id)(torch.tensor(obs), torch.tensor(actions)).numpy()
    assert pred.shape == nxt.shape and pred.dtype == np.float64
    np.testing.assert_allclose(pred, nxt, rtol=0, atol=1e-9)


def test_acrobot_oracle_clips_velocities_like_gymnasium():
    """The velocity bounds (4π, 9π) are reached and applied on the tested states."""
    obs, actions, nxt = gymnasium_steps("Acrobot-v1", 5000, seed=1)
    assert (np.abs(nxt[:, 5]) == 9 * np.pi).sum() > 50
    pred = AcrobotOracle()(torch.tensor(obs), torch.tensor(actions)).numpy()
    np.testing.assert_allclose(pred, nxt, rtol=0, atol=1e-9)


def test_acrobot_oracle_keeps_a_start_beyond_the_velocity_box_beyond_it():
    """A translated start faster than the box may stay beyond it (clipped at its own speed, not
    pulled back to the box), so f is not flat there; it never gets faster than the larger of the two."""
    rng = np.random.default_rng(0)
    box = np.array([4 * np.pi, 9 * np.pi])
    starts = np.concatenate([rng.uniform(-np.pi, np.pi, (2000, 2)), rng.uniform(-3, 3, (2000, 2)) * box], 1)
    nxt = AcrobotOracle().step_state(starts, rng.integers(0, 3, 2000))
    beyond = np.abs(nxt[:, 2:]) > box
    assert beyond.sum() > 100
    assert (np.abs(nxt[:, 2:]) <= np.maximum(box, np.abs(starts[:, 2:]))).all()


@pytest.mark.parametrize("env_id", ORACLE_ENVS)
def test_oracle_rollout_follows_gymnasium_trajectories(env_id):
    """λ = 20 oracle steps from the exact start stay within 1e-6 of gymnasium's own trajectory."""
    spec = env_spec(env_id)
    env = make_env(env_id, full_state_init=True)
    starts, actions, truth = [], [], []
    rng = np.random.default_rng(3)
    for seed in range(30):
        env.reset(seed=seed)
        start = exact_observe(env_id, spec.get_state(env))
        acts = rng.integers(0, env.action_space.n, 20)
        traj = []
        for a in acts:
            env.unwrapped.steps_beyond_terminated = None
            env.step(int(a))
            traj.append(exact_observe(env_id, spec.get_state(env)))
        starts.append(start), actions.append(acts), truth.append(traj)
    pred = rollout(
        oracle(env_id), torch.tensor(np.array(starts), dtype=torch.float64), torch.tensor(np.array(actions))
    )
    assert np.abs(pred.numpy() - np.array(truth)).max() < 1e-6


@pytest.mark.parametrize("env_id", ORACLE_ENVS)
def test_full_state_init_observation_is_g_of_the_hidden_state(env_id):
    """Full-state resets draw inside the state box and return g(s) of the state the env steps from."""
    spec = env_spec(env_id)
    env = make_env(env_id, full_state_init=True)
    states = []
    for seed in range(100):
        obs, _ = env.reset(seed=seed)
        np.testing.assert_array_equal(obs, old_observation(env))
        states.append(spec.get_state(env))
    states = np.array(states)
    assert np.all(states >= spec.state_low) and np.all(states <= spec.state_high)
    assert np.all(np.ptp(states, axis=0) > 0.5 * (spec.state_high - spec.state_low))


@pytest.mark.parametrize("env_id, per_dim", [("MountainCar-v0", 41), ("CartPole-v1", 7), ("Acrobot-v1", 7)])
def test_grid_has_about_grid_squared_states_with_the_centre_on_it(env_id, per_dim):
    """eval.grid=41 is 41² states in 2-D and 7⁴ in 4-D; the map slice holds one 2-D sheet of it."""
    spec = env_spec(env_id)
    grid = spec.grid(41)
    assert grid.shape == (per_dim ** len(spec.state_low), len(spec.state_low))
    np.testing.assert_allclose(grid.min(0), spec.state_low)
    np.testing.assert_allclose(grid.max(0), spec.state_high)
    assert spec.map_slice(grid).sum() == per_dim**2


@pytest.mark.parametrize("env_id, floor", [("CartPole-v1", 400), ("Acrobot-v1", -150)])
def test_heuristic_controllers_solve_their_env(env_id, floor):
    """policy=heuristic is a competent source policy on CartPole and Acrobot (no training)."""
    policy = heuristic(env_id)
    returns = []
    for seed in range(5):
        env = make_env(env_id)
        obs, _ = env.reset(seed=seed)
        total, done = 0.0, False
        while not done:
            obs, reward, terminated, truncated, _ = env.step(int(policy_actions(policy, obs[None])[0]))
            total, done = total + reward, terminated or truncated
        returns.append(total)
    assert np.mean(returns) > floor, returns


def test_cartpole_oracle_ignores_the_cart_position():
    """CartPole's dynamics do not depend on x (the paper's ambiguity, section 4.3)."""
    f = CartPoleOracle()
    obs = torch.tensor([[0.0, 0.3, 0.05, -0.2], [1.7, 0.3, 0.05, -0.2]], dtype=torch.float64)
    out = f(obs, torch.tensor([1, 1]))
    torch.testing.assert_close(out[1] - out[0], torch.tensor([1.7, 0, 0, 0], dtype=torch.float64))


def test_pendulum_oracle_matches_gymnasium_with_continuous_torques():
    """Pendulum's oracle takes (B, 1) torques, clips them to ±2 and θ̇ to ±8 like gymnasium (float32 u)."""
    spec = env_spec("Pendulum-v1")
    env = gym.make("Pendulum-v1").unwrapped
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    states = rng.uniform(spec.state_low, spec.state_high, (5000, 2))
    torques = rng.uniform(-3, 3, (5000, 1)).astype(np.float32)  # a third beyond the ±2 clip
    nxt = []
    for state, torque in zip(states, torques):
        spec.set_state(env, state)
        env.step(torque)
        nxt.append([np.cos(env.state[0]), np.sin(env.state[0]), env.state[1]])
    obs = np.stack([np.cos(states[:, 0]), np.sin(states[:, 0]), states[:, 1]], -1)
    pred = oracle("Pendulum-v1")(torch.tensor(obs), torch.tensor(torques)).numpy()
    assert (np.abs(np.array(nxt)[:, 2]) == 8).sum() > 100  # the speed clip was exercised
    np.testing.assert_allclose(pred, np.array(nxt), rtol=0, atol=1e-6)  # gymnasium multiplies u in float32
    many = rollout(
        oracle("Pendulum-v1"), torch.tensor(obs[:50]), torch.tensor(rng.uniform(-2, 2, (50, 7, 1)))
    )
    assert many.shape == (50, 7, 3)


def test_pendulum_heuristic_swings_up():
    """policy=heuristic on Pendulum: energy pumping then PD, continuous (N, 1) torques in [-2, 2]."""
    policy = heuristic("Pendulum-v1")
    actions = policy_actions(policy, env_spec("Pendulum-v1").observe(env_spec("Pendulum-v1").grid(9)))
    assert actions.shape == (81, 1) and actions.dtype == np.float32 and np.abs(actions).max() <= 2
    returns = []
    for seed in range(4):
        env = make_env("Pendulum-v1")
        obs, _ = env.reset(seed=seed)
        total, done = 0.0, False
        while not done:
            obs, reward, terminated, truncated, _ = env.step(policy_actions(policy, obs[None])[0])
            total, done = total + reward, terminated or truncated
        returns.append(total)
    assert np.mean(returns) > -400, returns  # a random policy scores about -1200


def test_mountain_car_rollout_backward_matches_autograd_through_the_steps():
    """The numpy rollout's hand-written backward (adaptation.gradient=full) equals autograd through
    the torch step, at the walls and speed limits too."""
    f = oracle("MountainCar-v0")
    g = torch.Generator().manual_seed(0)
    rows, steps = 2000, 10
    position = torch.rand(rows, generator=g, dtype=torch.float64) * 1.8 - 1.2
    velocity = (torch.rand(rows, generator=g, dtype=torch.float64) * 2 - 1) * 0.07
    start = torch.stack([position, velocity], 1)
    actions = torch.randint(0, 3, (rows, steps), generator=g)
    weights = torch.randn(rows, steps, 2, generator=g, dtype=torch.float64)
    fused = start.clone().requires_grad_(True)
    (f.rollout(fused, actions) * weights).sum().backward()
    stepped = start.clone().requires_grad_(True)
    obs, preds = stepped, []
    for k in range(steps):
        obs = f(obs, actions[:, k])
        preds.append(obs)
    (torch.stack(preds, 1) * weights).sum().backward()
    assert (fused.grad == 0).any(dim=1).any() and fused.grad.abs().max() > 1  # walls cut, slopes grow
    torch.testing.assert_close(fused.grad, stepped.grad, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("env_id", ["CartPole-v1", "Acrobot-v1", "Pendulum-v1"])
def test_numpy_oracle_rollouts_are_differentiable(env_id):
    """gradient=full through a numpy oracle: the finite-difference Jacobians' backward passes
    torch.autograd.gradcheck against the rollout itself, on states inside the box."""
    f = oracle(env_id)
    spec = env_spec(env_id)
    rng = np.random.default_rng(0)
    states = rng.uniform(spec.state_low, spec.state_high, (6, len(spec.state_low))) * 0.5
    start = torch.tensor(spec.observe(states), dtype=torch.float64, requires_grad=True)
    space = make_env(env_id).action_space
    if isinstance(space, gym.spaces.Discrete):
        actions = torch.as_tensor(rng.integers(space.n, size=(6, 4)))
    else:
        actions = torch.as_tensor(rng.uniform(-1.0, 1.0, (6, 4, 1)))
    assert torch.autograd.gradcheck(lambda s: f.rollout(s, actions), (start,), eps=1e-6, atol=1e-5)
