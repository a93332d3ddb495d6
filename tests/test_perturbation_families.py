"""Perturbation families (permute, affine, monotone, noise, redundant, chain) on every supported env."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from hydra.utils import instantiate
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from gsrl.envs import make_env
from gsrl.errors import ConfigError
from gsrl.perturbations import Compose, Linear, Monotone, Noise, affine, permute, redundant
from gsrl.specs import env_spec

ENVS = {"mountain_car": "MountainCar-v0", "cartpole": "CartPole-v1", "acrobot": "Acrobot-v1"}
FAMILIES = ["permute", "affine", "monotone", "noise", "redundant", "chain"]


def family(name: str, env_id: str, seed: int = 0):
    """One member of a family, as its conf/perturbation/<name>.yaml builds it (seeded parts re-seeded)."""
    return {
        "permute": lambda: permute(env_id, seed),
        "affine": lambda: affine(env_id, seed),
        "monotone": lambda: Monotone(env_id, "tanh", 2.0, seed),
        "noise": lambda: Noise(0.02, env_id),
        "redundant": lambda: redundant(env_id, seed),
        "chain": lambda: Compose([Noise(0.02, env_id), Monotone(env_id, seed=seed), permute(env_id, seed)]),
    }[name]()


def old_states(env_id: str, n: int, seed: int) -> np.ndarray:
    """Old observations g(s) of states drawn uniformly from the env's state box."""
    spec = env_spec(env_id)
    return spec.observe(
        np.random.default_rng(seed).uniform(spec.state_low, spec.state_high, (n, len(spec.state_low)))
    )


@pytest.mark.filterwarnings("ignore:.*different from the unwrapped version")
@pytest.mark.filterwarnings("ignore:.*Box observation space m.*infinity")  # CartPole's own velocities
@pytest.mark.filterwarnings("ignore:.*maximum and minimum values are equal")  # redundant's dead channel
@pytest.mark.parametrize("env", ENVS)
@pytest.mark.parametrize("name", FAMILIES)
def test_every_family_config_builds_an_env_gymnasium_accepts(compose_cfg, env, name):
    """conf/perturbation/<name>.yaml on env=<env>: check_env passes and 200 steps stay in the space."""
    cfg = compose_cfg(f"env={env}", f"perturbation={name}")
    env_ = make_env(cfg.env.id, instantiate(cfg.perturbation), full_state_init=True)
    check_env(env_, skip_render_check=True, skip_close_check=True)
    obs, _ = env_.reset(seed=0)
    env_.action_space.seed(0)
    for _ in range(200):
        assert obs.dtype == np.float32 and env_.observation_space.contains(obs), obs
        obs, _, terminated, truncated, _ = env_.step(env_.action_space.sample())
        if terminated or truncated:
            obs, _ = env_.reset()


@pytest.mark.parametrize("env_id", ENVS.values())
def test_permute_reorders_channels_never_as_the_identity(env_id):
    """permute is a seeded permutation matrix: same seed, same order; never the identity."""
    dim = len(env_spec(env_id).obs_low)
    orders = [np.argmax(permute(env_id, seed).matrix, axis=1) for seed in range(6)]
    for seed, order in enumerate(orders):
        assert sorted(order) == list(range(dim)) and not np.array_equal(order, np.arange(dim))
        np.testing.assert_array_equal(order, np.argmax(permute(env_id, seed).matrix, axis=1))
    obs = old_states(env_id, 5, 0)
    np.testing.assert_array_equal(permute(env_id, 3)(obs), obs[:, orders[3]])
    if dim > 2:
        assert len({tuple(o) for o in orders}) > 1


@pytest.mark.parametrize("env_id", ENVS.values())
def test_drawn_affine_is_well_conditioned_in_old_normalised_units(env_id):
    """The drawn M has singular values in [1/2, 2] on (o - centre) / half_range, so it is invertible."""
    spec = env_spec(env_id)
    half = (spec.obs_high - spec.obs_low) / 2
    for seed in range(5):
        p = affine(env_id, seed)
        singular = np.linalg.svd(p.matrix * half, compute_uv=False)
        assert singular.min() >= 0.5 - 1e-9 and singular.max() <= 2 + 1e-9
    assert not np.allclose(affine(env_id, 0).matrix, affine(env_id, 1).matrix)


@pytest.mark.parametrize(
    "matrix, match",
    [
        ([[1.0, 2.0], [2.0, 4.0]], "singular or ill-conditioned"),
        ([[1.0, 0.0], [0.0, 1e-6]], "singular or ill-conditioned"),
        ([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], r"shape \(2, 3\).*square 2×2"),
        ([[1.0, 0.0]], r"shape \(1, 2\)"),
    ],
)
def test_affine_rejects_singular_ill_conditioned_or_wrong_shape_matrices(matrix, match):
    """A user matrix that is not an invertible, well-conditioned d×d one: one line naming the key."""
    with pytest.raises(ConfigError, match=match) as info:
        affine("MountainCar-v0", matrix=matrix)
    message = str(info.value)
    assert message.startswith("perturbation.matrix=") and "\n" not in message and "allowed" in message


def test_affine_accepts_the_papers_swap_and_rejects_a_wrong_offset():
    """A valid user matrix gives exactly that Linear map; a wrong-length offset names perturbation.offset."""
    p = affine("MountainCar-v0", matrix=[[0.0, 2.0], [0.5, 0.0]], offset=[0.1, 0.0])
    np.testing.assert_allclose(p(np.array([0.4, -0.02])), [0.06, 0.2], rtol=1e-6)
    with pytest.raises(ConfigError, match="perturbation.offset"):
        affine("MountainCar-v0", matrix=[[0.0, 2.0], [0.5, 0.0]], offset=[0.1])


@pytest.mark.parametrize("kind", ["tanh", "cubic"])
def test_monotone_is_strictly_monotone_per_channel_with_exact_bounds(kind):
    """Each channel is a strictly monotone function of the same old channel; the box's image is exact."""
    env_id = "Acrobot-v1"
    spec = env_spec(env_id)
    p = Monotone(env_id, kind, 2.0, seed=4)
    ramp = np.linspace(spec.obs_low, spec.obs_high, 101)
    out = p(ramp).astype(np.float64)
    steps = np.diff(out, axis=0)
    assert np.all((steps > 0).all(0) | (steps < 0).all(0))
    assert (p.sign < 0).any() and (p.sign > 0).any()  # both directions occur
    low, high = p.bounds(spec.obs_low, spec.obs_high)
    np.testing.assert_allclose(np.sort([out[0], out[-1]], axis=0), [low, high], rtol=1e-6)


@pytest.mark.parametrize("key, kwargs", [("kind", {"kind": "sigmoid"}), ("scale", {"scale": -1.0})])
def test_monotone_rejects_bad_values(key, kwargs):
    """An unknown warp or a non-positive scale is one line naming the key."""
    with pytest.raises(ConfigError, match=f"perturbation.{key}=.*allowed"):
        Monotone("MountainCar-v0", **kwargs)


def test_noise_is_reproducible_by_reset_seed_and_has_the_stated_std():
    """Sensor noise follows reset(seed=): same seed, same o⁺; its spread is std × the old half-range."""
    env_id = "MountainCar-v0"

    def trace(seed: int) -> np.ndarray:
        env = make_env(env_id, Noise(0.05, env_id), full_state_init=True)
        obs, _ = env.reset(seed=seed)
        rows = [obs - env.unwrapped.state]
        for _ in range(400):
            obs, *_ = env.step(1)
            rows.append(obs - env.unwrapped.state)
        return np.array(rows)

    a, b, c = trace(3), trace(3), trace(4)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    np.testing.assert_allclose(a.std(0), 0.05 * np.array([0.9, 0.07]), rtol=0.15)
    assert np.all(np.abs(a) <= 4 * 0.05 * np.array([0.9, 0.07]) + 1e-6)


def test_noise_leaves_the_env_dynamics_alone():
    """The noise has its own RNG: the hidden states of a noisy and a clean env stay identical."""
    noisy, clean = make_env("CartPole-v1", Noise(0.1, "CartPole-v1")), make_env("CartPole-v1")
    noisy.reset(seed=5), clean.reset(seed=5)
    for _ in range(5):
        noisy.reset(), clean.reset()
        np.testing.assert_array_equal(noisy.unwrapped.state, clean.unwrapped.state)


def test_noise_without_an_rng_is_the_clean_sensor():
    """The evaluation grid calls the perturbation without an RNG: no noise there."""
    obs = old_states("Acrobot-v1", 7, 0)
    np.testing.assert_array_equal(Noise(0.5, "Acrobot-v1")(obs), obs)


@pytest.mark.parametrize("env_id", ENVS.values())
def test_redundant_has_more_channels_one_dead_and_keeps_the_state_recoverable(env_id):
    """o⁺ has d + 1 mixed sensors and one constant channel; least squares recovers o from the sensors."""
    dim = len(env_spec(env_id).obs_low)
    p = redundant(env_id, seed=2)
    obs = old_states(env_id, 50, 1)
    out = p(obs).astype(np.float64)
    assert out.shape == (50, dim + 2)
    assert np.all(out[:, -1] == 0.0) and np.ptp(out[:, :-1], axis=0).min() > 0
    mixing, offset = p.matrix[:-1], p.offset[:-1]
    recovered = np.linalg.lstsq(mixing, (out[:, :-1] - offset).T, rcond=None)[0].T
    np.testing.assert_allclose(recovered, obs, atol=1e-4 * np.abs(obs).max())


def test_redundant_rejects_too_few_sensors():
    """Fewer mixed sensors than old channels would lose the state: one line naming the key."""
    with pytest.raises(ConfigError, match=r"perturbation.sensors=1 is invalid: allowed: >= 2"):
        redundant("MountainCar-v0", sensors=1)


def test_compose_applies_parts_in_order_and_passes_the_rng_to_noise_only():
    """Compose equals applying its parts one after the other; it is stochastic iff a part is."""
    env_id = "CartPole-v1"
    parts = [Monotone(env_id, seed=1), permute(env_id, 1), Linear(np.eye(4).tolist(), [1.0, 2.0, 3.0, 4.0])]
    obs = old_states(env_id, 9, 2)
    expected = parts[2](parts[1](parts[0](obs)))
    np.testing.assert_allclose(Compose(parts)(obs), expected, rtol=1e-6)
    assert not Compose(parts).stochastic and Compose([Noise(0.1, env_id), *parts]).stochastic
    noisy = Compose([Noise(0.1, env_id), permute(env_id, 1)])
    rng_a, rng_b = np.random.default_rng(0), np.random.default_rng(0)
    np.testing.assert_array_equal(noisy(obs, rng_a), noisy(obs, rng_b))
    assert not np.allclose(noisy(obs, np.random.default_rng(1)), noisy(obs))
    with pytest.raises(ConfigError, match=r"perturbation.parts=\[\]"):
        Compose([])


def test_perturbation_seed_is_independent_of_the_run_seed(compose_cfg):
    """Runs of a seed sweep share one drawn perturbation, unless perturbation.seed follows ${seed}."""
    a = instantiate(compose_cfg("perturbation=affine", "seed=0").perturbation)
    b = instantiate(compose_cfg("perturbation=affine", "seed=1").perturbation)
    c = instantiate(compose_cfg("perturbation=affine", "seed=1", "perturbation.seed=${seed}").perturbation)
    np.testing.assert_array_equal(a.matrix, b.matrix)
    assert not np.allclose(a.matrix, c.matrix)


# --- property tests ---

PROPERTY = settings(max_examples=25, deadline=None)
envs = st.sampled_from(list(ENVS.values()))


@PROPERTY
@given(
    name=st.sampled_from(FAMILIES),
    env_id=envs,
    seed=st.integers(0, 2**31 - 1),
    units=hnp.arrays(np.float64, (8, 4), elements=st.floats(0, 1)),
)
def test_family_outputs_are_float32_of_a_fixed_shape_inside_the_declared_space(name, env_id, seed, units):
    """For any seed and any state in the box, o⁺ is float32, of the space's shape, inside its bounds."""
    spec = env_spec(env_id)
    p = family(name, env_id, seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        env = make_env(env_id, p)
    space = env.observation_space
    states = spec.state_low + units[:, : len(spec.state_low)] * (spec.state_high - spec.state_low)
    for obs in spec.observe(states):
        out = env.observation(obs)
        assert out.dtype == np.float32 and out.shape == space.shape
        assert space.contains(out), (out, space)
    assert p(spec.observe(states)).shape == (8, *space.shape)


@PROPERTY
@given(
    name=st.sampled_from(FAMILIES),
    env_id=envs,
    seed=st.integers(0, 2**31 - 1),
    reset_seed=st.integers(0, 2**31 - 1),
)
def test_family_envs_are_reproducible_by_seed(name, env_id, seed, reset_seed):
    """The same perturbation seed and reset seed with the same actions give identical o⁺ traces."""

    def trace() -> np.ndarray:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            env = make_env(env_id, family(name, env_id, seed), full_state_init=True)
        env.action_space.seed(reset_seed)
        obs, _ = env.reset(seed=reset_seed)
        rows = [obs]
        for _ in range(15):
            obs, _, terminated, truncated, _ = env.step(env.action_space.sample())
            rows.append(obs)
            if terminated or truncated:  # CartPole from a full-state reset may end at once
                break
        return np.stack(rows)

    np.testing.assert_array_equal(trace(), trace())


def test_gym_make_from_spec_rebuilds_a_noisy_env():
    """gym.make(env.spec) (vector envs, SB3) rebuilds the same perturbed, noisy env."""
    env = make_env("MountainCar-v0", Noise(0.05, "MountainCar-v0"))
    again = gym.make(env.spec)
    np.testing.assert_array_equal(again.reset(seed=7)[0], env.reset(seed=7)[0])
