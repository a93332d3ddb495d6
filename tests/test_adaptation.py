"""The GSRL loop as a whole: acting, flushing windows, the update's schedule, checkpoints' counters.

Its parts have their own tests: test_windows.py, test_consistency.py, test_population.py.
``make_agent`` builds a small real loop (MountainCar, the oracle, the heuristic π) for all of them.
"""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
import pytest
import torch

from gsrl import adaptation
from gsrl.adaptation import GSRL, Diverged
from gsrl.consistency import insertion_targets
from gsrl.dynamics import MountainCarOracle
from gsrl.envs import make_env
from gsrl.perturbations import Identity, Linear
from gsrl.policies import MountainCarHeuristic
from gsrl.settings import AdaptationSettings
from gsrl.specs import env_spec
from gsrl.translator import Translator

ENV = "MountainCar-v0"
SPEC = env_spec(ENV)
PERTURBATIONS = {"identity": Identity, "swap_scale": lambda: Linear([[0.0, 2.0], [0.5, 0.0]])}


class Recorder(gym.Wrapper):
    """Pass-through wrapper that keeps every episode's observations and actions."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.episodes: list[dict] = []

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.episodes.append({"obs": [obs.copy()], "actions": [], "ended": False})
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        episode = self.episodes[-1]
        episode["obs"].append(obs.copy())
        episode["actions"].append(int(action))
        episode["ended"] = terminated or truncated
        return obs, reward, terminated, truncated, info


def make_agent(
    perturbation="identity", lookahead=5, max_steps=30, seed=0, record=False, steps=10_000, **settings
) -> GSRL:
    """A small loop with the oracle: 2 members, learning after 50 windows, ``auto`` as the oracle's."""
    env = make_env(ENV, PERTURBATIONS[perturbation](), True, max_steps)
    if record:
        env = Recorder(env)
    old = make_env(ENV).observation_space
    s = AdaptationSettings(**{"population": 2, "learning_starts": 50, **settings})
    s = dataclasses.replace(
        s,
        scale_free_loss=True if s.scale_free_loss == "auto" else s.scale_free_loss,
        acting_average=0.0 if s.acting_average == "auto" else s.acting_average,
    )
    torch.manual_seed(seed)
    translator = Translator(
        env.observation_space.shape[0],
        torch.as_tensor(old.low),
        torch.as_tensor(old.high),
        hidden=s.hidden,
        members=s.population,
        normalise_input=s.normalise_input,
        rank_input=s.rank_input,
    )
    return GSRL(
        env,
        MountainCarHeuristic(),
        MountainCarOracle(),
        translator,
        s,
        lookahead,
        beta=1.0,
        steps=steps,
        seed=seed,
    )


def test_acting_uses_the_selected_member():
    """a_t = π(μ_selected(o⁺_t)) when ε = 0."""
    agent = make_agent("swap_scale", population=3, epsilon=0.0, learning_starts=10_000)
    obs = np.random.default_rng(0).uniform([-0.14, -0.6], [0.14, 0.3], (50, 2)).astype(np.float32)
    for member in range(3):
        agent.population.selected = member
        want = MountainCarHeuristic().act(agent.translator.translate(torch.from_numpy(obs), member))
        got = [agent.act(o) for o in obs]
        np.testing.assert_array_equal(got, want.numpy())


def test_acting_explores_with_probability_epsilon():
    """With ε = 1 every action is a uniform random one; with ε = 0 none is."""
    agent = make_agent("swap_scale", epsilon=1.0, learning_starts=10_000)
    obs = np.array([-0.1, 0.2], np.float32)  # π of any translation is one action here
    counts = np.bincount([agent.act(obs) for _ in range(3000)], minlength=3) / 3000
    np.testing.assert_allclose(counts, 1 / 3, atol=0.04)
    greedy = make_agent("swap_scale", epsilon=0.0, learning_starts=10_000)
    assert len({greedy.act(obs) for _ in range(200)}) == 1


def test_input_statistics_cover_all_stored_windows():
    """The running o⁺ statistics include every stored window's start, also before learning."""
    agent = make_agent("swap_scale", learning_starts=100, max_steps=30)
    for _ in range(150):
        agent.step()
    assert agent.updates > 0 and agent.episodes >= 4
    buf, norm = agent.buffer, agent.translator.input_norm
    assert float(norm.count) == buf.size
    starts = buf.start[: buf.size].astype(np.float64)
    np.testing.assert_allclose(norm.mean.numpy(), starts.mean(0), rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(norm.var.numpy(), starts.var(0), rtol=1e-3, atol=1e-8)


def test_the_quantile_knots_are_fitted_on_the_stored_starts():
    """With rank_input (the default) the CDF features come from the o⁺ the loop stored, nothing else."""
    agent = make_agent("swap_scale", learning_starts=50, max_steps=30)
    for _ in range(300):
        agent.step()
    q = agent.translator.quantiles
    assert agent.updates > 0 and bool(q.fitted)
    fitted_on = int(q.next_fit) // 2  # the rows kept at the last fit
    starts = torch.from_numpy(agent.buffer.start[:fitted_on])
    torch.testing.assert_close(
        q.knots[:, [0, -1]], torch.stack([starts.min(0).values, starts.max(0).values], 1)
    )


@pytest.mark.parametrize("train_freq, gradient_steps", [(1, 1), (3, 2)])
def test_updates_follow_train_freq_and_gradient_steps(train_freq, gradient_steps):
    """Windows are flushed every train_freq env steps, and then gradient_steps updates run once the
    buffer holds learning_starts windows (SB3's train_freq / gradient_steps)."""
    agent = make_agent(train_freq=train_freq, gradient_steps=gradient_steps, learning_starts=60)
    first = None
    for _ in range(120):
        agent.step()
        if first is None and agent.updates:
            first = agent.env_steps
        assert agent.collector.pending == [] or agent.env_steps % train_freq != 0
    assert first % train_freq == 0 and agent.buffer.size >= 60
    assert agent.updates == gradient_steps * (120 // train_freq - (first // train_freq) + 1)


def test_stored_targets_come_from_the_target_copy_refreshed_every_target_update_every():
    """targets=stored: μ̄ is a hard copy of μ taken every target_update_every env steps (before that
    step's update), and each window keeps the targets f rolled out from μ̄ when it entered the buffer."""
    agent = make_agent(
        lookahead=4, targets="stored", normalise_input=False, target_update_every=40, learning_starts=16
    )
    for _ in range(39):
        agent.step()
    before = agent.translator.mu.w1.detach().clone()
    assert agent.updates > 0 and not torch.equal(agent.target_mu.w1, before)  # μ moved, μ̄ not yet
    agent.step()  # env step 40: the copy, then the window of this step, then the update
    assert torch.equal(agent.target_mu.w1, before)
    buf = agent.buffer
    assert buf.targets is not None and buf.targets.shape[1:] == (2, 4, 2)
    n = buf.size
    now = insertion_targets(agent.translator, agent.target_mu, agent.forward_model, buf.start, buf.actions)
    np.testing.assert_allclose(buf.targets[n - 1], now[n - 1], rtol=1e-6, atol=1e-7)  # stored at step 40
    assert not np.allclose(buf.targets[n - 2], now[n - 2])  # stored at step 39 from the old μ̄: kept


def test_updates_keep_the_selected_member_near_the_lowest_running_loss():
    """During training the acting member's running loss is within the margin of the best."""
    agent = make_agent(population=4)
    margin = agent.s.selection_margin
    for _ in range(150):
        agent.step()
        if agent.updates:
            loss = agent.population.running_loss
            assert float(loss.min()) >= (1 - margin) * float(loss[agent.selected]) - 1e-12
    assert agent.updates > 0 and torch.isfinite(agent.population.running_loss).all()
    assert {"loss/translation", "loss/reconstruction", "loss/total"} <= set(agent.last_losses)


def test_learning_rate_decays_to_lr_final_over_the_budget():
    """lr goes linearly from lr to lr_final over the run's steps, then stays there."""
    agent = make_agent(lr=0.01, lr_final=0.001, learning_starts=20, steps=100)
    lrs = []
    for _ in range(150):
        agent.step()
        lrs.append(agent.optimiser.param_groups[0]["lr"])
    assert lrs[49] == pytest.approx(0.01 + (0.001 - 0.01) * 0.5)
    assert lrs[99] == pytest.approx(0.001) and lrs[-1] == pytest.approx(0.001)


def test_non_finite_loss_raises_diverged():
    """A NaN in the translator stops the run with Diverged instead of training on garbage."""
    agent = make_agent(learning_starts=10_000)
    for _ in range(40):
        agent.step()
    with torch.no_grad():
        agent.translator.mu.w2.fill_(float("nan"))
    with pytest.raises(Diverged, match="non-finite loss"):
        agent.update()


def test_the_spread_floor_is_a_share_of_each_members_spread_over_the_buffer():
    """measure_spread: SPREAD_FLOOR² × each member's variance of translations of buffered starts (a
    draw of them), from its own generator: the loop's draws stay those of a run without it."""
    agent = make_agent("swap_scale", population=3, learning_starts=10_000)
    for _ in range(100):
        agent.step()
    state = agent.rng.bit_generator.state
    agent.measure_spread()
    assert agent.rng.bit_generator.state == state
    starts = torch.from_numpy(agent.buffer.start[: agent.buffer.size])
    spread = agent.translator.encode(starts).var(1)  # (P, d) over every start
    torch.testing.assert_close(agent.least_var, adaptation.SPREAD_FLOOR**2 * spread, rtol=0.3, atol=0)
