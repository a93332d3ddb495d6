"""Perturbations g⁺ = p ∘ g and the observation wrapper that applies them."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from gsrl.envs import make_env
from gsrl.errors import ConfigError
from gsrl.perturbations import Custom, Identity, Linear, PerturbationWrapper

SWAP = [[0.0, 2.0], [0.5, 0.0]]
ENV = "MountainCar-v0"


def _perturbations():
    return {
        "identity": Identity(),
        "swap_scale": Linear(SWAP, [0.0, 0.0]),
        "custom": Custom("custom_perturbations.three_features"),
    }


@pytest.mark.filterwarnings("ignore:.*different from the unwrapped version")
@pytest.mark.filterwarnings("ignore:.*Box observation space m.*infinity")  # custom: unknown range
@pytest.mark.parametrize("name", ["identity", "swap_scale", "custom"])
@pytest.mark.parametrize("full_state_init", [False, True])
def test_wrapped_env_passes_gymnasium_checker(name, full_state_init):
    """Every shipped perturbation yields an env that gymnasium's own checker accepts."""
    # The close check re-creates the env from env.spec: tested on its own below.
    env = make_env(ENV, _perturbations()[name], full_state_init=full_state_init)
    check_env(env, skip_render_check=True, skip_close_check=True)
    env.close()


@pytest.mark.parametrize("full_state_init", [False, True])
def test_wrapped_env_can_be_recreated_from_its_spec(full_state_init):
    """gym.make(env.spec) (used by check_env, vector envs, SB3) rebuilds the same perturbed env."""
    env = make_env(ENV, Linear(SWAP), full_state_init=full_state_init)
    again = gym.make(env.spec)
    assert again.observation_space == env.observation_space
    np.testing.assert_array_equal(again.reset(seed=7)[0], env.reset(seed=7)[0])


@pytest.mark.parametrize("name, dim", [("identity", 2), ("swap_scale", 2), ("custom", 3)])
def test_observations_are_float32_and_inside_the_declared_space(name, dim):
    """Observations are float32, of the inferred shape, and contained in observation_space."""
    env = make_env(ENV, _perturbations()[name], full_state_init=True)
    space = env.observation_space
    assert isinstance(space, gym.spaces.Box)
    assert space.dtype == np.float32 and space.shape == (dim,)
    obs, _ = env.reset(seed=3)
    env.action_space.seed(3)
    for _ in range(300):
        assert obs.dtype == np.float32 and obs.shape == (dim,)
        assert space.contains(obs), obs
        obs, _, terminated, truncated, _ = env.step(env.action_space.sample())
        if terminated or truncated:
            obs, _ = env.reset()
    env.close()


def test_custom_infers_shape_from_the_function():
    """A user function returning 3 values gives a 3-D Box with unknown (infinite) bounds."""
    env = make_env(ENV, Custom("custom_perturbations.three_features"))
    assert env.observation_space.shape == (3,)
    assert np.all(np.isinf(env.observation_space.low)) and np.all(env.observation_space.low < 0)
    assert np.all(np.isinf(env.observation_space.high)) and np.all(env.observation_space.high > 0)
    obs, _ = env.reset(seed=0)
    state = env.unwrapped.state
    np.testing.assert_allclose(obs, [10 * state[1], state[0], state[0] * state[1]], rtol=1e-6, atol=1e-7)


def test_swap_scale_maps_position_velocity_as_in_the_paper():
    """swap_scale is [position, velocity] -> [2·velocity, position/2], in float32."""
    p = Linear(SWAP)
    obs = np.array([[-0.5, 0.03], [0.4, -0.07]], dtype=np.float32)
    out = p(obs)
    assert out.dtype == np.float32
    np.testing.assert_array_equal(out, np.array([[0.06, -0.25], [-0.14, 0.2]], np.float32))
    np.testing.assert_array_equal(p(obs[0]), out[0])


def test_linear_bounds_are_the_exact_image_of_the_box():
    """Interval arithmetic gives bounds that contain every image and are attained at corners."""
    rng = np.random.default_rng(0)
    matrix = [[1.0, -2.0], [0.5, 3.0], [-1.0, 0.0]]
    p = Linear(matrix, [0.1, -0.2, 0.3])
    low, high = np.array([-1.2, -0.07]), np.array([0.6, 0.07])
    new_low, new_high = p.bounds(low, high)
    pts = rng.uniform(low, high, size=(2000, 2))
    imgs = np.asarray(pts @ np.asarray(matrix).T + p.offset)
    assert np.all(imgs >= new_low - 1e-12) and np.all(imgs <= new_high + 1e-12)
    corners = np.array([[x, y] for x in (low[0], high[0]) for y in (low[1], high[1])])
    corner_imgs = corners @ np.asarray(matrix).T + p.offset
    np.testing.assert_allclose(corner_imgs.min(0), new_low)
    np.testing.assert_allclose(corner_imgs.max(0), new_high)


def test_identity_keeps_values_and_bounds():
    """The control perturbation changes nothing but the dtype."""
    env = make_env(ENV, Identity())
    base = make_env(ENV)
    np.testing.assert_array_equal(env.observation_space.low, base.observation_space.low)
    np.testing.assert_array_equal(env.observation_space.high, base.observation_space.high)
    np.testing.assert_array_equal(env.reset(seed=5)[0], base.reset(seed=5)[0])


@pytest.mark.parametrize(
    "matrix, offset, word",
    [([1.0, 2.0], None, "matrix"), ([[1.0, 0.0], [0.0, 1.0]], [0.0], "offset")],
)
def test_linear_rejects_malformed_config(matrix, offset, word):
    """A non-2-D matrix or an offset of the wrong length is a ConfigError naming the key."""
    with pytest.raises(ConfigError, match=f"perturbation.{word}"):
        Linear(matrix, offset)


def test_linear_rejects_wrong_observation_width():
    """A matrix whose columns do not match the observation is reported, not broadcast."""
    with pytest.raises(ConfigError, match="columns"):
        make_env(ENV, Linear([[1.0, 0.0, 0.0]]))


def test_custom_applies_row_by_row_on_batches():
    """Batched calls (evaluation grids) equal the row-wise results and keep leading dims."""
    p = Custom("custom_perturbations.three_features")
    batch = np.random.default_rng(1).uniform([-1.2, -0.07], [0.6, 0.07], (4, 5, 2))
    out = p(batch)
    assert out.shape == (4, 5, 3) and out.dtype == np.float32
    np.testing.assert_array_equal(out[2, 3], p(batch[2, 3]))


@pytest.mark.parametrize(
    "path, match",
    [
        ("no_dots", "not importable"),
        ("custom_perturbations.missing", "not importable"),
        ("no_such_module_xyz.fn", "not importable"),
        ("custom_perturbations.NOT_CALLABLE", "not callable"),
    ],
)
def test_custom_rejects_bad_function_paths(path, match):
    """A bad perturbation.fn is a one-line ConfigError naming the key."""
    with pytest.raises(ConfigError, match=match) as info:
        Custom(path)
    assert "perturbation.fn" in str(info.value) and "\n" not in str(info.value)


def test_custom_reports_a_crashing_function():
    """An exception inside the user's function becomes a ConfigError naming it."""
    with pytest.raises(ConfigError, match="raised RuntimeError: sensor offline"):
        make_env(ENV, Custom("custom_perturbations.raises"))


def test_wrapper_rejects_a_shape_change_between_calls():
    """An encoding whose length changes mid-episode is caught at the step it happens."""
    env = make_env(ENV, Custom("custom_perturbations.changing_shape"), full_state_init=True)
    with pytest.raises(ConfigError, match="shape must not change"):
        obs, _ = env.reset(seed=0)
        for _ in range(500):
            _, _, terminated, truncated, _ = env.step(env.action_space.sample())
            if terminated or truncated:
                env.reset()


def test_wrapper_rejects_non_box_spaces():
    """Perturbations are defined on vector observations only."""
    with pytest.raises(ConfigError, match="Box"):
        PerturbationWrapper(gym.make("FrozenLake-v1"), Identity())


# --- a user function returning the wrong thing (referenced as test_perturbations.<name>) ---


def returns_text(obs):
    return "position"


def returns_none(obs):
    return None


def returns_nan(obs):
    return np.array([np.nan, obs[0]])


def returns_inf(obs):
    return [np.inf, 1.0]


def returns_matrix(obs):
    return np.zeros((2, 2))


@pytest.mark.parametrize(
    "name, match",
    [
        ("returns_text", "returned str; expected np.ndarray"),
        ("returns_none", "returned NoneType; expected np.ndarray"),
        ("returns_nan", "non-finite"),
        ("returns_inf", "non-finite"),
        ("returns_matrix", r"shape \(2, 2\); expected a 1-D array"),
    ],
)
def test_custom_rejects_a_function_returning_the_wrong_thing(name, match):
    """Wrong type, non-finite values or a non-1-D array: one ConfigError line naming perturbation.fn."""
    with pytest.raises(ConfigError, match=match) as info:
        make_env(ENV, Custom(f"test_perturbations.{name}"))
    message = str(info.value)
    assert message.startswith(f"perturbation.fn='test_perturbations.{name}'") and "\n" not in message


def test_shape_change_error_names_the_function():
    """The mid-run shape error names perturbation.fn, so launch.py's one line points at the key."""
    env = make_env(ENV, Custom("custom_perturbations.changing_shape"))
    with pytest.raises(ConfigError) as info:
        env.observation(np.array([-0.5, -0.01], np.float32))
    assert str(info.value).startswith("perturbation.fn='custom_perturbations.changing_shape'")


# --- property tests ---

LOW, HIGH = np.array([-1.2, -0.07]), np.array([0.6, 0.07])  # MountainCar's observation box
PROPERTY = settings(max_examples=50, deadline=None)


@st.composite
def well_conditioned_linear(draw):
    """A Linear perturbation R^2 -> R^rows whose matrix has condition number < 100."""
    rows = draw(st.integers(1, 4))
    entries = st.floats(-10, 10, allow_nan=False, allow_infinity=False)
    matrix = draw(hnp.arrays(np.float64, (rows, 2), elements=entries))
    singular = np.linalg.svd(matrix, compute_uv=False)
    assume(singular[-1] > 1e-2 and singular[0] / singular[-1] < 100)
    offset = draw(hnp.arrays(np.float64, (rows,), elements=entries))
    return Linear(matrix.tolist(), offset.tolist())


unit_points = hnp.arrays(np.float64, (2,), elements=st.floats(0, 1))


def _inside(space: gym.spaces.Box, obs: np.ndarray, tol: float = 1e-5) -> bool:
    """Inside the Box up to float32 rounding (relative to the bound's magnitude)."""
    low, high = space.low.astype(np.float64), space.high.astype(np.float64)
    return bool(
        np.all(obs >= low - tol * (1 + np.abs(low))) and np.all(obs <= high + tol * (1 + np.abs(high)))
    )


@PROPERTY
@given(perturbation=well_conditioned_linear(), unit=unit_points)
def test_linear_wrapper_output_is_float32_of_the_right_shape_inside_its_space(perturbation, unit):
    """For any well-conditioned M, c and any old observation in the box, o⁺ lies in the new space."""
    env = make_env(ENV, perturbation)
    space = env.observation_space
    rows = perturbation.matrix.shape[0]
    assert space.dtype == np.float32 and space.shape == (rows,)
    obs = (LOW + unit * (HIGH - LOW)).astype(np.float32)
    out = env.observation(obs)
    assert out.dtype == np.float32 and out.shape == (rows,)
    assert _inside(space, out), (out, space)
    expected = perturbation.matrix @ obs.astype(np.float64) + perturbation.offset
    np.testing.assert_allclose(out, expected, rtol=1e-5, atol=1e-5)


@PROPERTY
@given(
    perturbation=well_conditioned_linear(), units=hnp.arrays(np.float64, (3, 4, 2), elements=st.floats(0, 1))
)
def test_linear_on_a_batch_equals_row_by_row(perturbation, units):
    """Batched calls (evaluation grids) keep the leading dims and agree with single calls."""
    batch = LOW + units * (HIGH - LOW)
    out = perturbation(batch)
    assert out.dtype == np.float32 and out.shape == (3, 4, perturbation.matrix.shape[0])
    np.testing.assert_array_equal(out[1, 2], perturbation(batch[1, 2]))


@PROPERTY
@given(
    perturbation=well_conditioned_linear(),
    seed=st.integers(0, 2**31 - 1),
    full_state_init=st.booleans(),
)
def test_seeded_perturbed_env_is_reproducible(perturbation, seed, full_state_init):
    """Two perturbed envs reset with the same seed and fed the same seeded actions emit identical o⁺."""

    def rollout() -> np.ndarray:
        env = make_env(ENV, perturbation, full_state_init=full_state_init)
        env.action_space.seed(seed)
        obs, _ = env.reset(seed=seed)
        trace = [obs]
        for _ in range(20):
            obs, *_ = env.step(env.action_space.sample())
            trace.append(obs)
        env.close()
        return np.stack(trace)

    first, second = rollout(), rollout()
    np.testing.assert_array_equal(first, second)
    assert first.dtype == np.float32


@PROPERTY
@given(seed=st.integers(0, 2**31 - 1))
def test_full_state_init_draws_states_inside_the_box_reproducibly(seed):
    """The full-state reset is seeded by reset(seed=) and stays inside MountainCar's state box."""
    first = make_env(ENV, Identity(), full_state_init=True).reset(seed=seed)[0]
    second = make_env(ENV, Identity(), full_state_init=True).reset(seed=seed)[0]
    np.testing.assert_array_equal(first, second)
    assert np.all(first >= LOW.astype(np.float32)) and np.all(first <= HIGH.astype(np.float32))


def test_check_fits_names_the_families_that_fit_another_env():
    """A matrix drawn for MountainCar on CartPole: one line naming the key and what fits any env."""
    from gsrl.perturbations import ANY_ENV_FAMILIES, check_fits
    from gsrl.specs import env_spec

    with pytest.raises(ConfigError) as info:
        check_fits(Linear([[0.0, 2.0], [0.5, 0.0]]), env_spec("CartPole-v1"))
    message = str(info.value)
    assert message.startswith("perturbation.matrix has 2 columns but the observation has 4 entries")
    assert all(family in message for family in ANY_ENV_FAMILIES) and "\n" not in message
    check_fits(Linear(np.eye(4)[::-1].tolist()), env_spec("CartPole-v1"))  # a 4-column matrix fits


def test_check_fits_rejects_non_finite_outputs_over_the_state_box():
    """A map that overflows on part of the state box is rejected before any training."""
    from gsrl.perturbations import check_fits
    from gsrl.specs import env_spec

    blows_up = Linear([[1e39, 0.0], [0.0, 1.0]])  # float32 overflow at any nonzero position
    with pytest.raises(ConfigError, match="non-finite values on env.id='MountainCar-v0'"):
        check_fits(blows_up, env_spec("MountainCar-v0"))


def test_custom_bounds_probe_a_finite_point_of_an_unbounded_box():
    """CartPole's velocities are unbounded: the output size is learnt at a finite point, not at NaN."""
    import custom_perturbations

    fn = Custom("custom_perturbations.mix_all")
    low = np.array([-4.8, -np.inf, -0.42, -np.inf])
    new_low, new_high = fn.bounds(low, -low)
    assert new_low.shape == (4,) and np.all(np.isinf(new_low)) and np.all(np.isinf(new_high))
    assert custom_perturbations.mix_all(np.zeros(4)).shape == (4,)
