"""Source policies: a bad ``policy.path`` / ``policy.algo`` is one ConfigError line naming the key."""

from __future__ import annotations

import pickle
import zipfile

import gymnasium as gym
import numpy as np
import pytest
import torch

from gsrl.errors import ConfigError
from gsrl.policies import (
    MountainCarHeuristic,
    SB3Policy,
    action_changed,
    policy_actions,
    same_actions,
    sb3_algorithm,
)

ENV = "MountainCar-v0"


@pytest.fixture(scope="module")
def zips(tmp_path_factory):
    """Untrained SB3 models (fast to make): DQN and PPO for MountainCar, DQN for CartPole, and junk."""
    from stable_baselines3 import DQN, PPO

    root = tmp_path_factory.mktemp("zips")
    DQN("MlpPolicy", gym.make(ENV), device="cpu").save(root / "dqn.zip")
    DQN("MlpPolicy", gym.make(ENV), device="cpu", seed=7).save(root / "seeded_dqn.zip")
    PPO("MlpPolicy", gym.make(ENV), device="cpu", n_steps=64, batch_size=64).save(root / "ppo.zip")
    DQN("MlpPolicy", gym.make("CartPole-v1"), device="cpu").save(root / "cartpole_dqn.zip")
    (root / "text.zip").write_text("not a zip at all")
    with zipfile.ZipFile(root / "other.zip", "w") as archive:
        archive.writestr("readme.txt", "a zip, but not an SB3 model")
    return root


def _one_line(info) -> str:
    message = str(info.value)
    assert "\n" not in message, message
    return message


def test_a_saved_dqn_loads_and_acts_greedily(zips):
    """The good case: a DQN for the env's spaces loads and maps a batch to int64 actions."""
    policy = SB3Policy(zips / "dqn.zip", "DQN", env_id=ENV)
    assert policy.n_actions == 3
    actions = policy.act(torch.zeros(5, 2))
    assert actions.shape == (5,) and actions.dtype == torch.int64
    assert policy_actions(policy, torch.zeros(2, 2).numpy()).tolist() == actions[:2].tolist()


def test_loading_a_policy_leaves_the_run_seed_alone(zips):
    """SB3's load re-seeds the global RNGs with the policy's training seed; before the guard every
    run seed started its translators from the same weights."""
    import random

    def draws_after_seeding(load: bool) -> tuple[float, float, float]:
        random.seed(123), np.random.seed(123), torch.manual_seed(123)
        if load:
            SB3Policy(zips / "seeded_dqn.zip", "DQN", env_id=ENV)
        return random.random(), float(np.random.rand()), float(torch.rand(()))

    assert draws_after_seeding(load=True) == draws_after_seeding(load=False)


def test_missing_path(zips):
    with pytest.raises(ConfigError) as info:
        SB3Policy(zips / "nope.zip", "DQN", env_id=ENV)
    assert _one_line(info).startswith("policy.path=") and "does not exist" in str(info.value)


@pytest.mark.parametrize("name", ["text.zip", "other.zip"])
def test_not_an_sb3_zip(zips, name):
    """A file that is not a zip, or a zip without SB3 data, is rejected naming policy.path."""
    with pytest.raises(ConfigError) as info:
        SB3Policy(zips / name, "DQN", env_id=ENV)
    message = _one_line(info)
    assert message.startswith(f"policy.path='{zips / name}'")
    assert "not an SB3 zip" in message or "cannot be loaded as policy.algo='DQN'" in message


@pytest.mark.parametrize("name, algo", [("ppo.zip", "DQN"), ("dqn.zip", "PPO"), ("dqn.zip", "A2C")])
def test_zip_of_another_algorithm(zips, name, algo):
    """A PPO zip loaded as DQN (or the reverse) names both keys instead of an SB3 traceback."""
    with pytest.raises(ConfigError) as info:
        SB3Policy(zips / name, algo, env_id=ENV)
    message = _one_line(info)
    assert message.startswith("policy.path=") and f"policy.algo={algo!r}" in message


def test_unknown_algorithm_lists_the_allowed_ones(zips):
    with pytest.raises(ConfigError) as info:
        SB3Policy(zips / "dqn.zip", "DQNN", env_id=ENV)
    message = _one_line(info)
    assert message.startswith("policy.algo='DQNN'") and "'DQN'" in message and "'PPO'" in message
    with pytest.raises(ConfigError, match="allowed"):
        sb3_algorithm("nope")


def test_spaces_of_another_env(zips):
    """A DQN trained on CartPole-v1 does not fit MountainCar's spaces: both are named."""
    with pytest.raises(ConfigError) as info:
        SB3Policy(zips / "cartpole_dqn.zip", "DQN", env_id=ENV)
    message = _one_line(info)
    assert message.startswith("policy.path=") and "env.id='MountainCar-v0'" in message
    assert "Discrete(2)" in message and "Discrete(3)" in message


def test_heuristic_pushes_with_the_velocity():
    obs = torch.tensor([[-0.5, 0.01], [-0.5, -0.01], [0.2, 0.0]])
    assert MountainCarHeuristic().act(obs).tolist() == [2, 0, 2]


def test_a_saved_sac_acts_with_continuous_actions_in_the_env_box(tmp_path):
    """SB3Policy on a SAC model returns (N, 1) torques equal to SB3's own predict (rescaled to ±2)."""
    from stable_baselines3 import SAC

    model = SAC("MlpPolicy", gym.make("Pendulum-v1"), device="cpu", seed=0)
    model.save(tmp_path / "sac.zip")
    policy = SB3Policy(tmp_path / "sac.zip", "SAC", env_id="Pendulum-v1")
    obs = np.random.default_rng(0).uniform([-1, -1, -8], [1, 1, 8], (16, 3)).astype(np.float32)
    actions = policy.act(torch.as_tensor(obs))
    assert policy.n_actions == 0 and actions.shape == (16, 1) and actions.dtype == torch.float32
    expected, _ = policy.model.predict(obs, deterministic=True)
    np.testing.assert_allclose(actions.numpy(), expected, rtol=1e-5, atol=1e-5)
    assert np.abs(actions.numpy()).max() <= 2


@pytest.fixture(scope="module")
def vecnormalize(tmp_path_factory):
    """VecNormalize statistics as rl-baselines3-zoo saves them beside a model (``normalize: true``)."""
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    root = tmp_path_factory.mktemp("vecnormalize")
    for env_id, name in ((ENV, "mountain_car.pkl"), ("CartPole-v1", "cartpole.pkl")):
        venv = VecNormalize(make_vec_env(env_id, n_envs=2, seed=0), clip_obs=2.0)
        venv.reset()
        for _ in range(300):  # random steps move the running mean and variance off (0, 1)
            venv.step(np.array([venv.action_space.sample() for _ in range(2)]))
        venv.save(root / name)
    VecNormalize(make_vec_env(ENV, n_envs=2), norm_obs=False).save(root / "rewards_only.pkl")
    (root / "not_vecnormalize.pkl").write_bytes(pickle.dumps({"mean": 0.0}))
    return root


def test_a_policy_trained_behind_vecnormalize_reads_what_it_was_trained_on(zips, vecnormalize):
    """π's inputs are SB3's own ``normalize_obs`` of the observation, clip included, so its actions
    are those of ``predict`` on them; the statistics are far from the identity, so this can fail."""
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    policy = SB3Policy(zips / "ppo.zip", "PPO", env_id=ENV, vecnormalize=vecnormalize / "mountain_car.pkl")
    stats = VecNormalize.load(vecnormalize / "mountain_car.pkl", make_vec_env(ENV, n_envs=2))
    obs = np.random.default_rng(0).uniform([-1.2, -0.07], [0.6, 0.07], (64, 2)).astype(np.float32)
    expected = stats.normalize_obs(obs)
    assert np.abs(expected - obs).max() > 0.5 and np.abs(expected).max() == pytest.approx(2.0)
    np.testing.assert_allclose(policy.normalize(torch.as_tensor(obs)).numpy(), expected, rtol=1e-5, atol=1e-5)
    actions, _ = policy.model.predict(expected, deterministic=True)
    assert policy.act(torch.as_tensor(obs)).tolist() == actions.tolist()


@pytest.mark.parametrize(
    "name, expected",
    [
        ("missing.pkl", "does not exist"),
        ("not_vecnormalize.pkl", "is not a VecNormalize"),
        ("cartpole.pkl", "shape (4,)"),
    ],
)
def test_a_bad_vecnormalize_is_one_line_naming_the_key(zips, vecnormalize, name, expected):
    with pytest.raises(ConfigError) as info:
        SB3Policy(zips / "ppo.zip", "PPO", env_id=ENV, vecnormalize=vecnormalize / name)
    message = _one_line(info)
    assert message.startswith("policy.vecnormalize=") and expected in message


def test_the_statistics_are_part_of_the_policys_cache_key(vecnormalize, zips):
    """Artifacts trained on π's transitions (f) must not be reused across π's normalisations."""
    from omegaconf import OmegaConf

    from gsrl.source import policy_key

    def key(stats: str) -> dict:
        cfg = {"path": str(zips / "ppo.zip"), "algo": "PPO", "vecnormalize": str(vecnormalize / stats)}
        return policy_key(OmegaConf.create(cfg))

    assert key("mountain_car.pkl")["vecnormalize_sha256"] != key("cartpole.pkl")["vecnormalize_sha256"]


def test_statistics_that_normalise_only_rewards_leave_the_observations_alone(zips, vecnormalize):
    """``norm_obs=False`` (the zoo's reward-only setting): π was trained on raw observations."""
    policy = SB3Policy(zips / "ppo.zip", "PPO", env_id=ENV, vecnormalize=vecnormalize / "rewards_only.pkl")
    obs = torch.tensor([[-1.1, 0.06], [0.5, -0.06]])
    assert torch.equal(policy.normalize(obs), obs)


def test_actions_are_alike_where_evaluation_says_they_agree():
    """Continuous actions count as the same within ``tolerance`` (as the agreement does), so two
    torques 0.01 apart on either side of a multiple of it are not two actions; indices must be equal."""
    a, b = np.array([[0.295], [1.0], [-2.0]]), np.array([[0.305], [1.25], [-2.0]])
    assert same_actions(a, b, discrete=False, tolerance=0.2).tolist() == [True, False, True]
    assert same_actions(np.array([[1], [2]]), np.array([[1], [0]]), True, 0.2).tolist() == [True, False]


def test_a_windows_actions_changed_from_the_first_step_they_differ_from_its_first():
    """Per step j, whether one of a window's actions 0 … j differs from its first: indices exactly,
    torques beyond the tolerance (a change the flow of one action cannot explain)."""
    actions = np.array([[1, 1, 1], [1, 0, 0], [2, 2, 2], [0, 0, 1]])
    changed = action_changed(actions, discrete=True, tolerance=0.2)
    assert changed.tolist() == [[False] * 3, [False, True, True], [False] * 3, [False, False, True]]
    torques = np.array([[[0.5], [0.6], [1.5]]])
    assert action_changed(torques, discrete=False, tolerance=0.2).tolist() == [[False, False, True]]
