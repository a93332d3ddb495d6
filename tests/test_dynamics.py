"""Forward models: MountainCar oracle vs gymnasium, rollouts, data splits, the learned MLP."""

from __future__ import annotations

import copy
import itertools
import json
import logging
import types

import gymnasium as gym
import numpy as np
import pytest
import torch

from gsrl.dynamics import (
    EAGER_KERNELS,
    FIT_RECIPE,
    LearnedForwardModel,
    MountainCarOracle,
    Transitions,
    collect_transitions,
    delta_mse,
    fit,
    forward_model_errors,
    inference_dtype,
    learned,
    lookahead_windows,
    oracle,
    packed_bf16,
    rollout,
    rollout_kernels,
    rollout_prefix,
    scripted_kernels,
    split_by_episode,
    stepwise_rollout,
    train_forward_model,
)
from gsrl.errors import ConfigError
from gsrl.fastpaths import fast_paths, forget
from gsrl.inverse_dynamics import train_inverse_model
from gsrl.policies import MountainCarHeuristic

ENV = "MountainCar-v0"
LOW, HIGH = np.array([-1.2, -0.07]), np.array([0.6, 0.07])
HALF_RANGE = np.array([0.9, 0.07])


def _random_env_transitions(n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(state, action, next state) from gymnasium itself, from uniformly random float64 states.

    A quarter of the states are pressed against the left wall with negative velocity, so the
    clamp-and-stop branch of the dynamics is exercised as often as the free motion.
    """
    rng = np.random.default_rng(seed)
    env = gym.make(ENV).unwrapped
    env.reset(seed=seed)
    states = rng.uniform(LOW, HIGH, size=(n, 2))
    wall = rng.random(n) < 0.25
    states[wall, 0] = rng.uniform(-1.2, -1.15, wall.sum())
    states[wall, 1] = rng.uniform(-0.07, 0.0, wall.sum())
    actions = rng.integers(0, 3, n)
    nxt = np.empty_like(states)
    for i in range(n):
        env.state = states[i].copy()
        env.step(int(actions[i]))
        nxt[i] = np.asarray(env.state, dtype=np.float64)
    return states, actions, nxt


def test_oracle_matches_gymnasium_step_by_step():
    """One oracle call per state reproduces gymnasium's internal float64 state to 1e-9."""
    states, actions, nxt = _random_env_transitions(3000, seed=0)
    f = MountainCarOracle()
    for i in range(0, 3000, 7):
        pred = f(torch.tensor(states[i], dtype=torch.float64), torch.tensor(actions[i]))
        np.testing.assert_allclose(pred.numpy(), nxt[i], rtol=0, atol=1e-9, err_msg=str(states[i]))


def test_oracle_matches_gymnasium_batched():
    """A single batched oracle call on thousands of states equals gymnasium's step for each."""
    states, actions, nxt = _random_env_transitions(5000, seed=1)
    pred = MountainCarOracle()(torch.tensor(states), torch.tensor(actions)).numpy()
    assert pred.dtype == np.float64 and pred.shape == (5000, 2)
    np.testing.assert_allclose(pred, nxt, rtol=0, atol=1e-9)
    stopped = (nxt[:, 0] == -1.2) & (nxt[:, 1] == 0)
    assert stopped.sum() > 100  # the wall branch really was tested


def test_oracle_rollout_matches_gymnasium_trajectories():
    """rollout(oracle) through λ actions follows gymnasium's own multi-step trajectory."""
    rng = np.random.default_rng(2)
    env = gym.make(ENV).unwrapped
    env.reset(seed=2)
    batch, lam = 200, 25
    starts = rng.uniform(LOW, HIGH, size=(batch, 2))
    actions = rng.integers(0, 3, size=(batch, lam))
    truth = np.empty((batch, lam, 2))
    for b in range(batch):
        env.state = starts[b].copy()
        for k in range(lam):
            env.step(int(actions[b, k]))
            truth[b, k] = env.state
    pred = rollout(MountainCarOracle(), torch.tensor(starts), torch.tensor(actions))
    assert pred.shape == (batch, lam, 2)
    np.testing.assert_allclose(pred.numpy(), truth, rtol=0, atol=1e-9)


def test_oracle_factory_rejects_envs_without_true_dynamics():
    """forward_model=oracle on an env without an oracle is a one-line config error."""
    with pytest.raises(ConfigError, match="env.id='LunarLander-v3'"):
        oracle("LunarLander-v3")
    assert isinstance(oracle(ENV), MountainCarOracle)


def test_collect_transitions_are_consecutive_within_episodes():
    """Each transition's next_obs is the following transition's obs, except across resets."""
    data = collect_transitions(ENV, MountainCarHeuristic(), 1500, 0.3, 0, True)
    assert data.obs.shape == (1500, 2) and data.next_obs.shape == (1500, 2)
    same = data.episode[1:] == data.episode[:-1]
    np.testing.assert_array_equal(data.next_obs[:-1][same], data.obs[1:][same])
    assert np.all(np.diff(data.episode) >= 0) and data.episode.max() >= 2
    # and the recorded transitions obey the true dynamics
    pred = MountainCarOracle()(
        torch.tensor(data.obs, dtype=torch.float64), torch.tensor(data.actions)
    ).numpy()
    np.testing.assert_allclose(pred, data.next_obs, atol=1e-6)


def _toy(episode_lengths: list[int]) -> Transitions:
    episode = np.repeat(np.arange(len(episode_lengths)), episode_lengths)
    n = len(episode)
    obs = np.arange(2 * n, dtype=np.float32).reshape(n, 2)
    return Transitions(obs, np.arange(n) % 3, obs + 1, episode)


def test_lookahead_windows_never_cross_episodes():
    """Validation windows are exactly the λ-runs that fit inside one episode."""
    data = _toy([5, 2, 4])
    start, actions, future = lookahead_windows(data, 3)
    # episode 0 has 3 windows, episode 1 none, episode 2 two
    np.testing.assert_array_equal(start, data.obs[[0, 1, 2, 7, 8]])
    np.testing.assert_array_equal(actions[-1], data.actions[[8, 9, 10]])
    np.testing.assert_array_equal(future[0], data.next_obs[[0, 1, 2]])


def test_split_by_episode_is_disjoint_and_complete():
    """Train and holdout partition the data by whole episodes, holdout last."""
    data = _toy([7] * 20)
    train, hold = split_by_episode(data, 0.25)
    assert len(train.obs) + len(hold.obs) == len(data.obs)
    assert set(train.episode) & set(hold.episode) == set()
    assert train.episode.max() < hold.episode.min()


@pytest.mark.parametrize("episodes, holdout, expected_held", [(10, 0.1, 1), (2, 0.1, 1), (4, 0.5, 2)])
def test_split_by_episode_holds_out_the_requested_fraction(episodes, holdout, expected_held):
    """holdout is the fraction of *episodes* held out, and the training split is never empty."""
    data = _toy([6] * episodes)
    train, hold = split_by_episode(data, holdout)
    assert len(np.unique(hold.episode)) == expected_held
    assert len(np.unique(train.episode)) == episodes - expected_held


@pytest.mark.parametrize("train", [train_forward_model, train_inverse_model], ids=["forward", "inverse"])
def test_pre_change_training_is_a_function_of_its_seed(train):
    """dynamics.fit, both pre-change models' loop, seeds all it draws (initial weights, minibatches): the
    same seed gives the same weights bit for bit whatever the global RNG was, another seed others."""
    data = _toy([30] * 6)
    torch.manual_seed(123)
    first = train(data, 3, 16, 2, 1e-2, 2, 32, 0).state_dict()
    torch.manual_seed(456)
    again = train(data, 3, 16, 2, 1e-2, 2, 32, 0).state_dict()
    other = train(data, 3, 16, 2, 1e-2, 2, 32, 1).state_dict()
    assert all(torch.equal(first[k], again[k]) for k in first)
    assert not torch.equal(first["net.0.weight"], other["net.0.weight"])


def test_pre_change_training_decays_its_rate_to_zero():
    """dynamics.fit's Adam steps shrink on a cosine: the last minibatch moves the weights by a tiny
    fraction of what the first one did (at a constant rate Adam's steps stay near the rate)."""
    data = _toy([30] * 6)
    snapshots = []

    def recording_loss(model, *batch):
        snapshots.append(model.net[0].weight.detach().clone())
        return delta_mse(model, *batch)

    obs = torch.as_tensor(data.obs, dtype=torch.float32)
    delta = torch.as_tensor(data.next_obs, dtype=torch.float32) - obs

    def build():
        return LearnedForwardModel(2, 3, hidden=16, layers=2).set_normalisation(obs, delta)

    fit(build, (obs, torch.as_tensor(data.actions), delta), recording_loss, 1e-2, 4, 32, 0, "test")
    moves = [float((b - a).norm()) for a, b in itertools.pairwise(snapshots)]
    assert len(moves) == 4 * 6 - 1  # 180 rows in minibatches of 32: 6 per epoch
    assert moves[-1] < 0.05 * moves[0]
    assert min(moves[:3]) > 0


def test_learned_forward_model_beats_no_change_baseline():
    """The paper's MLP, on 5000 steps, predicts held-out steps far better than 'no change'."""
    torch.set_num_threads(1)
    data = collect_transitions(ENV, MountainCarHeuristic(), 5000, 0.3, 0, True)
    train, hold = split_by_episode(data, 0.2)
    model = train_forward_model(train, 3, hidden=256, layers=3, lr=1e-3, epochs=30, batch_size=256, seed=0)
    errors = forward_model_errors(model, hold, 5, HALF_RANGE)
    start, _, future = lookahead_windows(hold, 1)
    baseline = float(np.sqrt((((future[:, 0] - start) / HALF_RANGE) ** 2).mean()))
    # measured: one-step 0.024 vs baseline 0.062 (wall collisions dominate the residual)
    assert errors["forward_model/one_step_rmse"] < 0.03
    assert errors["forward_model/one_step_rmse"] < 0.5 * baseline
    assert errors["forward_model/lookahead_rmse"] >= errors["forward_model/one_step_rmse"] * 0.5
    assert not model.training and not any(p.requires_grad for p in model.parameters())
    fast = copy.deepcopy(model)
    fast.net.to(torch.bfloat16)  # forward_model.dtype=bfloat16: only the run-time precision changes
    fast.fold()  # as learned() runs it
    fast_errors = forward_model_errors(fast, hold, 5, HALF_RANGE)
    # measured on the DQN π's cached model, folded, on a run's validation data: λ = 10 RMSE 0.0276 -> 0.0278
    assert fast_errors["forward_model/lookahead_rmse"] < 1.05 * errors["forward_model/lookahead_rmse"]
    assert fast_errors["forward_model/lookahead_rmse"] != errors["forward_model/lookahead_rmse"]


@pytest.mark.parametrize("n_actions, action_dim", [(3, 0), (0, 2)], ids=["one-hot", "continuous"])
def test_folded_forward_model_is_the_same_function(n_actions, action_dim):
    """fold() moves the normalisations and the action code into the weights: the same predictions and
    the same gradient w.r.t. the observation (gradient=full backpropagates through it)."""
    torch.manual_seed(0)
    model = LearnedForwardModel(3, n_actions, hidden=16, layers=2, action_dim=action_dim)
    model.set_normalisation(torch.randn(100, 3) * 2 + 1, torch.randn(100, 3) * 0.1)
    model.eval().requires_grad_(False)
    obs = torch.randn(50, 3, requires_grad=True)
    action = torch.randint(0, 3, (50,)) if n_actions else torch.randn(50, 2)
    plain = model(obs, action)
    (plain_grad,) = torch.autograd.grad(plain.pow(2).sum(), obs)
    model.fold()
    folded = model(obs, action)
    (folded_grad,) = torch.autograd.grad(folded.pow(2).sum(), obs)
    torch.testing.assert_close(folded, plain, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(folded_grad, plain_grad, rtol=1e-5, atol=1e-6)


def _frozen_model(n_actions: int, action_dim: int, dtype: torch.dtype, layers: int) -> LearnedForwardModel:
    """A small random forward model, unfolded, its hidden layers in ``dtype``."""
    torch.manual_seed(0)
    model = LearnedForwardModel(3, n_actions, hidden=32, layers=layers, action_dim=action_dim)
    model.set_normalisation(torch.randn(100, 3) * 2 + 1, torch.randn(100, 3) * 0.1)
    model.net.to(dtype)
    return model.eval().requires_grad_(False)


@pytest.mark.parametrize("layers", [1, 3])
@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16])
@pytest.mark.parametrize("n_actions, action_dim", [(3, 0), (0, 2)], ids=["one-hot", "continuous"])
def test_folded_rollout_matches_autograd_through_its_steps(n_actions, action_dim, dtype, layers):
    """The folded rollout (TorchScript loops, a hand-written backward and, in bfloat16, oneDNN's packed
    layers) gives the predictions and the ∂/∂start of autograd through λ steps of the unfolded model."""
    model = _frozen_model(n_actions, action_dim, dtype, layers)
    unfolded = copy.deepcopy(model)
    model.fold()
    assert model.folded.packed == (dtype == torch.bfloat16 and layers > 1 and packed_bf16())
    start = torch.randn(40, 3, requires_grad=True)
    actions = torch.randint(0, 3, (40, 6)) if n_actions else torch.randn(40, 6, 2)
    weights = torch.randn(40, 6, 3)
    expected = stepwise_rollout(unfolded, start, actions)
    (expected_grad,) = torch.autograd.grad((expected * weights).sum(), start)
    fused = model.rollout(start, actions)
    (fused_grad,) = torch.autograd.grad((fused * weights).sum(), start)
    tol = dict(rtol=1e-5, atol=1e-5) if dtype == torch.float32 else dict(rtol=1e-2, atol=1e-2)
    torch.testing.assert_close(fused, expected, **tol)
    torch.testing.assert_close(fused_grad, expected_grad, **tol)
    assert fused_grad.abs().max() > 0.1  # the weighted sum really depends on the start
    with torch.no_grad():  # evaluation and stored targets: no graph, the same predictions
        torch.testing.assert_close(model.rollout(start, actions), fused)
        copied = copy.deepcopy(model)  # packed weights are opaque tensors: the copy folds again
        assert copied.folded is not None
        torch.testing.assert_close(copied.rollout(start, actions), fused, rtol=0, atol=0)


def _rollout_and_gradient(model: LearnedForwardModel) -> tuple[torch.Tensor, torch.Tensor]:
    """A folded λ = 6 rollout of 40 one-hot rows and its ∂/∂start of a weighted sum."""
    gen = torch.Generator().manual_seed(1)
    start = torch.randn(40, 3, generator=gen).requires_grad_()
    actions = torch.randint(0, 3, (40, 6), generator=gen)
    preds = model.rollout(start, actions)
    (grad,) = torch.autograd.grad((preds * torch.randn(40, 6, 3, generator=gen)).sum(), start)
    return preds.detach(), grad


@pytest.fixture
def redecide():
    """Fast-path decisions (and TorchScript's kernels) made afresh for this test's torch, and again for
    the next test's."""
    forget()
    scripted_kernels.cache_clear()
    yield
    forget()
    scripted_kernels.cache_clear()


def test_rollouts_run_the_fast_paths_where_torch_has_their_ops():
    """With today's torch the probes pass: TorchScript kernels, aten's threshold_backward in the backward
    and, where this torch and CPU support bfloat16, oneDNN's packed layers."""
    paths = fast_paths()
    assert paths["torchscript"] and paths["threshold_backward"]
    assert paths["mkldnn_packed_bf16"] == torch.ops.mkldnn._is_mkldnn_bf16_supported()
    assert rollout_kernels() == scripted_kernels() and rollout_kernels()[0] is not EAGER_KERNELS[0]
    model = _frozen_model(3, 0, torch.float32, layers=2).fold()
    assert model.folded.backward_args(torch.zeros(1), [])[4]  # the kernels' native_mask


def _raises(*args, **kwargs):
    raise RuntimeError("simulated: this op's schema changed")


LINEAR_POINTWISE = getattr(torch.ops.mkldnn, "_linear_pointwise", None)  # today's, before any test patches it


def _drops_the_relu(x, w, b, attr, scalars, algorithm):
    """A _linear_pointwise that changed meaning: it ignores the fused activation."""
    return LINEAR_POINTWISE(x, w, b, "none", scalars, algorithm)


PACKED, MASK, SCRIPT = "mkldnn_packed_bf16", "threshold_backward", "torchscript"
MKLDNN, BF16, F32 = torch.ops.mkldnn, torch.bfloat16, torch.float32
# a simulated torch -> the fast path that must fall back, its model's dtype, and what the torch lacks
# (replaced by None: gone) or has changed
SIMULATED = {
    "mkldnn ops gone": (PACKED, BF16, torch.ops, "mkldnn", types.SimpleNamespace()),
    "_linear_pointwise raises": (PACKED, BF16, MKLDNN, "_linear_pointwise", _raises),
    "_linear_pointwise changed": (PACKED, BF16, MKLDNN, "_linear_pointwise", _drops_the_relu),
    "threshold_backward raises": (MASK, F32, torch.ops.aten, "threshold_backward", _raises),
    "torch.jit.script gone": (SCRIPT, F32, torch.jit, "script", None),
}


@pytest.mark.parametrize("simulated", SIMULATED)
def test_rollouts_fall_back_to_public_torch_where_a_private_op_is_gone_or_changed(
    simulated, monkeypatch, redecide, caplog
):
    """Each fast path's fallback gives the fast path's rollout and gradient: bit for bit where the same
    arithmetic runs (eager loops for TorchScript's, masked_fill for threshold_backward), to bfloat16's
    rounding where packed oneDNN layers become addmm; the path is reported off, with a warning."""
    path, dtype, owner, name, replacement = SIMULATED[simulated]
    if dtype == torch.bfloat16 and not packed_bf16():
        pytest.skip("this torch or CPU has no packed bfloat16 path to fall back from")
    model = _frozen_model(3, 0, dtype, layers=3)
    fast = _rollout_and_gradient(copy.deepcopy(model).fold())
    forget()
    scripted_kernels.cache_clear()
    if replacement is None:
        monkeypatch.delattr(owner, name)
    else:
        monkeypatch.setattr(owner, name, replacement)
    with caplog.at_level(logging.WARNING, logger="gsrl.fastpaths"):
        public = _rollout_and_gradient(copy.deepcopy(model).fold())
        assert not fast_paths()[path]
    assert f"fast path {path} is off" in caplog.text
    for got, want in zip(public, fast, strict=True):
        if dtype == torch.float32:
            assert torch.equal(got, want)
        else:
            torch.testing.assert_close(got, want, rtol=1e-2, atol=1e-2)


def test_learned_forward_model_is_cached(tmp_path, monkeypatch):
    """learned() trains once per configuration (and training recipe) and reloads the same weights
    from the cache."""
    policy = MountainCarHeuristic()
    kwargs = dict(
        policy_key={"_target_": "heuristic"},
        cache_dir=str(tmp_path),
        transitions=400,
        hidden=16,
        layers=1,
        epochs=1,
    )
    first = learned(ENV, policy, **kwargs)
    entries = list((tmp_path / "forward_model").glob("*/model.pt"))
    assert len(entries) == 1
    assert json.loads((entries[0].parent / "key.json").read_text())["recipe"] == FIT_RECIPE
    mtime = entries[0].stat().st_mtime_ns
    second = learned(ENV, policy, **kwargs)
    assert entries[0].stat().st_mtime_ns == mtime
    for key, value in first.state_dict().items():
        torch.testing.assert_close(second.state_dict()[key], value)
    obs = torch.tensor([[-0.5, 0.01]])
    assert torch.isfinite(second(obs, torch.tensor([2]))).all() and second.folded is not None
    fast = learned(ENV, policy, **kwargs, dtype="bfloat16")  # the same cache entry, run in bf16
    assert fast.net[0].weight.dtype == torch.bfloat16 and fast(obs, torch.tensor([2])).dtype == torch.float32
    assert len(list((tmp_path / "forward_model").glob("*/model.pt"))) == 1
    learned(ENV, policy, **{**kwargs, "epochs": 2})
    assert len(list((tmp_path / "forward_model").glob("*/model.pt"))) == 2
    assert learned(ENV, policy, **kwargs, dtype="auto").net[0].weight.dtype == inference_dtype("auto")
    assert len(list((tmp_path / "forward_model").glob("*/model.pt"))) == 2  # auto: same entries
    monkeypatch.setattr("gsrl.dynamics.FIT_RECIPE", "adam")  # a model trained another way
    learned(ENV, policy, **kwargs)
    assert len(list((tmp_path / "forward_model").glob("*/model.pt"))) == 3  # is not served as today's
    allowed = r"^forward_model.dtype='float16' is invalid: allowed: \['auto', 'bfloat16', 'float32'\]$"
    with pytest.raises(ConfigError, match=allowed):
        learned(ENV, policy, **kwargs, dtype="float16")


class _Unfused:
    """The oracle's dynamics without its fused rollout: exercises the shrinking-batch path."""

    def __init__(self):
        self.oracle = MountainCarOracle()

    def __call__(self, obs, action):
        return self.oracle(obs, action)


@pytest.mark.parametrize("model", [MountainCarOracle(), _Unfused()], ids=["fused", "step-by-step"])
def test_rollout_prefix_stops_each_row_at_its_own_horizon(model):
    """rollout_prefix(start, actions, steps)[i, :steps[i]] is the full rollout's first steps[i] steps."""
    gen = torch.Generator().manual_seed(0)
    low, high = torch.tensor([-1.2, -0.07]), torch.tensor([0.6, 0.07])
    start = (low + (high - low) * torch.rand(64, 2, generator=gen)).double()
    actions = torch.randint(0, 3, (64, 8), generator=gen)
    steps = torch.randint(1, 8, (64,), generator=gen)  # every row stops before the 8 actions run out
    full = rollout(MountainCarOracle(), start, actions)
    preds = rollout_prefix(model, start, actions, steps)
    assert preds.shape == (64, int(steps.max()), 2)
    for i in range(64):
        torch.testing.assert_close(preds[i, : steps[i]], full[i, : steps[i]])


@pytest.mark.parametrize("tamper", ["obs_dim", "weights"])
def test_a_cached_forward_model_that_does_not_fit_the_env_is_a_one_line_error(tmp_path, tamper):
    """A cache entry of another env (or with other weights' shapes) is rejected, naming cache_dir."""
    policy = MountainCarHeuristic()
    kwargs = dict(policy_key={"_target_": "heuristic"}, cache_dir=str(tmp_path), transitions=400)
    kwargs |= dict(hidden=16, layers=1, epochs=1)
    learned(ENV, policy, **kwargs)
    (entry,) = (tmp_path / "forward_model").glob("*/model.pt")
    blob = torch.load(entry, weights_only=True)
    if tamper == "obs_dim":
        blob["obs_dim"] = 4
    else:
        blob["state_dict"] = LearnedForwardModel(2, 3, hidden=8, layers=1).state_dict()
    torch.save(blob, entry)
    with pytest.raises(ConfigError) as err:
        learned(ENV, policy, **kwargs)
    message = str(err.value)
    assert "\n" not in message and "cache_dir=" in message and str(entry.parent) in message


@pytest.mark.parametrize(
    ("capabilities", "want"),
    [
        ({"amx_bf16": True, "avx512_bf16": True}, torch.bfloat16),  # e.g. Sapphire Rapids
        ({"amx_bf16": False, "avx512_bf16": True}, torch.bfloat16),
        ({"amx_bf16": False, "avx512_bf16": False, "avx512_f": True}, torch.float32),  # emulated bf16
        ({}, torch.float32),
    ],
)
def test_auto_dtype_is_bfloat16_only_on_cpus_with_bfloat16_instructions(monkeypatch, capabilities, want):
    """forward_model.dtype=auto reads the CPU's features (here as another CPU would report them)."""
    monkeypatch.setattr(torch.cpu, "get_capabilities", lambda: capabilities)
    assert inference_dtype("auto") == want
    assert inference_dtype("float32") == torch.float32 and inference_dtype("bfloat16") == torch.bfloat16
