"""The GSRL loop: λ-step windows, target generation, member selection, input statistics."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

from gsrl.adaptation import (
    GSRL,
    LEARNED_F_ACTING_AVERAGE,
    AdaptationSettings,
    Diverged,
    scale_free_score,
)
from gsrl.dynamics import MountainCarOracle, rollout, rollout_prefix
from gsrl.envs import make_env
from gsrl.perturbations import Identity, Linear
from gsrl.policies import MountainCarHeuristic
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


def make_agent(perturbation="identity", lookahead=5, max_steps=30, seed=0, record=False, **settings) -> GSRL:
    env = make_env(ENV, PERTURBATIONS[perturbation](), True, max_steps)
    if record:
        env = Recorder(env)
    old = make_env(ENV).observation_space
    s = AdaptationSettings(**{"population": 2, "learning_starts": 50, "buffer_size": 10_000, **settings})
    torch.manual_seed(seed)
    translator = Translator(
        env.observation_space.shape[0],
        torch.as_tensor(old.low),
        torch.as_tensor(old.high),
        hidden=s.hidden,
        members=s.population,
        normalise_input=s.normalise_input,
    )
    return GSRL(
        env,
        MountainCarHeuristic(),
        MountainCarOracle(),
        translator,
        s,
        lookahead,
        beta=1.0,
        seed=seed,
    )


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


def test_targets_are_forward_model_rollouts_from_translated_starts():
    """ô = f^k(μ(o⁺_s)) in normalised old units, for every member (target network off)."""
    agent = make_agent("swap_scale", lookahead=4, target_network="off", population=3)
    for _ in range(120):
        agent.step()
    tr = agent.translator
    start = torch.from_numpy(agent.buffer.start[:32])
    actions = torch.from_numpy(agent.buffer.actions[:32])
    targets = agent.targets(start, actions)
    assert targets.shape == (3, 32, 4, 2)
    for m in range(3):
        expected = tr.to_normalised(rollout(agent.forward_model, tr.translate(start, m), actions))
        torch.testing.assert_close(targets[m], expected, rtol=1e-5, atol=1e-5)


def test_targets_use_the_polyak_target_translator():
    """With target_network=polyak, targets come from the slowly moving copy μ̄, not from μ."""
    agent = make_agent("swap_scale", lookahead=3, target_network="polyak", tau=0.05)
    for _ in range(150):
        agent.step()
    assert agent.updates > 50
    tr = agent.translator
    for p_mu, p_target in zip(tr.mu.parameters(), agent.target_mu.parameters(), strict=True):
        assert not torch.equal(p_mu, p_target) and not p_target.requires_grad
    start = torch.from_numpy(agent.buffer.start[:16])
    actions = torch.from_numpy(agent.buffer.actions[:16])
    x0 = tr.to_old(agent.target_mu(tr.standardise(start).expand(tr.members, -1, -1)))
    expected = tr.to_normalised(rollout(agent.forward_model, x0[1], actions))
    torch.testing.assert_close(agent.targets(start, actions)[1], expected)


def test_pair_targets_are_differentiable_in_the_start_translations():
    """The targets from start translations x0 are the same with and without grad, and with grad
    they carry the rollout's graph back to x0 (what the full gradient differentiates through)."""
    agent = make_agent("swap_scale", lookahead=4, target_network="off", gradient="full")
    for _ in range(120):
        agent.step()
    buf = agent.buffer
    idx, k = buf.sample(np.random.default_rng(1), 32, per_window=4)
    x0 = agent.start_translations(buf.start[idx]).requires_grad_()
    full = agent.pair_targets(x0, buf.actions[idx], k)
    with torch.no_grad():
        semi = agent.pair_targets(x0, buf.actions[idx], k)
    assert full.requires_grad and not semi.requires_grad
    torch.testing.assert_close(full.detach(), semi)
    full.square().sum().backward()
    assert x0.grad.abs().sum() > 0


def test_stored_targets_are_computed_at_insertion():
    """The paper's mode stores each window's targets, equal to recomputing them unchanged."""
    agent = make_agent(
        lookahead=4,
        targets="stored",
        target_network="hard",
        normalise_input=False,
        learning_starts=10_000,
    )
    for _ in range(100):
        agent.step()
    buf = agent.buffer
    assert buf.targets is not None and buf.targets.shape[1:] == (2, 4, 2)
    n = buf.size
    recomputed = agent.targets(torch.from_numpy(buf.start[:n]), torch.from_numpy(buf.actions[:n]))
    torch.testing.assert_close(torch.from_numpy(buf.targets[:n]), recomputed.transpose(0, 1))


def test_selection_picks_lowest_running_loss():
    """_select keeps an EMA of each member's loss and acts with the argmin (no hysteresis)."""
    agent = make_agent(population=3, selection_ema=0.5, learning_starts=10_000, selection_margin=0.0)
    agent._select(torch.tensor([3.0, 1.0, 2.0]))
    torch.testing.assert_close(agent.running_loss, torch.tensor([3.0, 1.0, 2.0]))
    assert agent.selected == 1
    agent._select(torch.tensor([0.0, 5.0, 2.0]))  # EMA: [1.5, 3.0, 2.0]
    torch.testing.assert_close(agent.running_loss, torch.tensor([1.5, 3.0, 2.0]))
    assert agent.selected == 0
    agent._select(torch.tensor([4.0, 0.0, 2.0]))  # EMA: [2.75, 1.5, 2.0]
    assert agent.selected == 1


def test_selection_switches_only_for_a_clear_improvement():
    """With selection_margin, the acting member changes only when another is that much better."""
    agent = make_agent(population=2, selection_ema=1.0, selection_margin=0.1, learning_starts=10_000)
    agent._select(torch.tensor([1.0, 1.0]))
    assert agent.selected == 0
    agent._select(torch.tensor([1.0, 0.95]))  # 5 % better: keep acting with member 0
    assert agent.selected == 0
    agent._select(torch.tensor([1.0, 0.85]))  # 15 % better: switch
    assert agent.selected == 1
    agent._select(torch.tensor([0.8, 0.85]))  # 6 % better: keep member 1
    assert agent.selected == 1


def test_updates_keep_the_selected_member_near_the_lowest_running_loss():
    """During training the acting member's running loss is within the margin of the best."""
    agent = make_agent(population=4)
    margin = agent.s.selection_margin
    for _ in range(150):
        agent.step()
        if agent.updates:
            loss = agent.running_loss
            assert float(loss.min()) >= (1 - margin) * float(loss[agent.selected]) - 1e-12
    assert agent.updates > 0 and torch.isfinite(agent.running_loss).all()
    assert {"loss/translation", "loss/reconstruction"} <= set(agent.last_losses)


def test_restart_reinitialises_only_stuck_members():
    """Members far above the best loss (and old enough) restart; the acting member never does."""
    agent = make_agent(
        population=4,
        selection_ema=1.0,
        selection_margin=0.0,
        reinit_ratio=2.0,
        reinit_patience=1,
        learning_starts=10_000,
    )
    mu = agent.translator.mu
    before = {name: p.detach().clone() for name, p in mu.named_parameters()}
    agent._select(torch.tensor([1.0, 5.0, 1.5, 3.0]))  # members 1 and 3 are > 2 × the best
    for name, new in mu.named_parameters():
        for m in (0, 2):
            assert torch.equal(before[name][m], new[m])
        if name in ("w1", "w2"):  # fresh Xavier draws (biases are zero before and after)
            assert not torch.equal(before[name][1], new[1])
            assert not torch.equal(before[name][3], new[3])
    assert agent.selected == 0
    assert torch.isinf(agent.running_loss[[1, 3]]).all()
    assert torch.isfinite(agent.running_loss[[0, 2]]).all()
    for target, online in zip(agent.target_mu.parameters(), mu.parameters(), strict=True):
        torch.testing.assert_close(target[[1, 3]], online[[1, 3]])


def test_restart_gives_the_acting_copy_the_fresh_weights():
    """A restarted member's acting average starts from its fresh weights; the others' keep theirs."""
    agent = make_agent(
        population=3, acting_average=0.1, selection_ema=1.0, reinit_ratio=2.0, reinit_patience=1
    )
    with torch.no_grad():
        for p in agent.acting_mu.parameters():
            p.add_(1.0)
    before = [p.detach().clone() for p in agent.acting_mu.parameters()]
    agent._select(torch.tensor([1.0, 1.0, 9.0]))  # member 2 is > 2 × the best
    for shadow, online, old in zip(agent.acting_mu.parameters(), agent.translator.mu.parameters(), before):
        torch.testing.assert_close(shadow[2], online[2])
        torch.testing.assert_close(shadow[:2], old[:2])


def test_acting_average_follows_the_online_weights_and_is_what_pi_reads():
    """With ``acting_average`` τ, each update moves the acting copy τ of the way to the new online
    weights, and π acts through that copy; at 0 the copy is μ itself."""
    plain = make_agent()
    assert plain.acting_mu is plain.translator.mu
    agent = make_agent("swap_scale", population=2, acting_average=0.25, epsilon=0.0, learning_starts=40)
    for _ in range(60):
        agent.step()
    before = [p.detach().clone() for p in agent.acting_mu.parameters()]
    agent.update()
    for shadow, online, old in zip(agent.acting_mu.parameters(), agent.translator.mu.parameters(), before):
        torch.testing.assert_close(shadow, old + 0.25 * (online - old))
        assert not torch.equal(shadow, online)
    obs = np.random.default_rng(0).uniform([-0.14, -0.6], [0.14, 0.3], (50, 2)).astype(np.float32)
    averaged = agent.translator.translate(torch.from_numpy(obs), 1, agent.acting_mu)
    agent.selected = 1
    want = MountainCarHeuristic().act(averaged)
    np.testing.assert_array_equal([agent.act(o) for o in obs], want.numpy())


def test_acting_uses_the_selected_member():
    """a_t = π(μ_selected(o⁺_t)) when ε = 0."""
    agent = make_agent("swap_scale", population=3, epsilon=0.0, learning_starts=10_000)
    obs = np.random.default_rng(0).uniform([-0.14, -0.6], [0.14, 0.3], (50, 2)).astype(np.float32)
    for member in range(3):
        agent.selected = member
        want = MountainCarHeuristic().act(agent.translator.translate(torch.from_numpy(obs), member))
        got = [agent.act(o) for o in obs]
        np.testing.assert_array_equal(got, want.numpy())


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


def test_non_finite_loss_raises_diverged():
    """A NaN in the translator stops the run with Diverged instead of training on garbage."""
    agent = make_agent(learning_starts=10_000)
    for _ in range(40):
        agent.step()
    with torch.no_grad():
        agent.translator.mu.w2.fill_(float("nan"))
    with pytest.raises(Diverged, match="non-finite loss"):
        agent.update()


@pytest.mark.parametrize(
    "setting, model, scale_free, average",
    [
        ("auto", "oracle", True, 0.0),
        ("auto", "learned", False, LEARNED_F_ACTING_AVERAGE),
        (True, "learned", True, 0.3),
        (False, "oracle", False, 0.3),
    ],
)
def test_auto_settings_follow_whether_the_forward_model_is_exact(setting, model, scale_free, average):
    """``auto``: the scale-free loss with the oracles (``exact``) only, the acting average with a
    learned f only; explicit values hold whatever the forward model."""
    acting = "auto" if setting == "auto" else 0.3
    agent = make_agent("swap_scale", scale_free_loss=setting, acting_average=acting)
    if model == "learned":  # any forward model that does not declare itself exact
        agent = GSRL(agent.env, agent.policy, lambda o, a: o, agent.translator, agent.s, 5, beta=1.0, seed=0)
    assert agent.scale_free_loss is scale_free
    assert agent.acting_rate == average
    assert (agent.acting_mu is agent.translator.mu) == (average == 0.0)


def test_scale_free_score_ignores_shrinking_toward_a_point():
    """Shrinking translations by c (quadratic loss shrinks by c²) leaves the selection score unchanged."""
    torch.manual_seed(0)
    y = torch.randn(3, 64, 2)
    per_dim = torch.rand(3, 2) * 1e-2
    rec = torch.rand(3)
    base = scale_free_score(per_dim, y, rec, beta=1.0)
    shrunk = scale_free_score(per_dim * 0.1**2, y * 0.1, rec, beta=1.0)
    torch.testing.assert_close(base, shrunk)
    raw_shrunk = per_dim.mean(1) * 0.1**2 + rec
    assert (raw_shrunk < per_dim.mean(1) + rec).all()  # the raw loss would prefer the shrunk map


@pytest.mark.parametrize("per_window", [1, 4])
def test_pair_targets_are_the_full_rollout_at_each_pairs_horizon(per_window):
    """Targets for sampled (window, k) pairs equal the λ-step targets picked at k, also when several
    pairs share a window (and its rollout)."""
    agent = make_agent(population=3, lookahead=6, learning_starts=10_000)
    for _ in range(200):
        agent.step()
    agent.flush()
    buf = agent.buffer
    idx, k = buf.sample(np.random.default_rng(1), 40, per_window=per_window)
    assert idx.shape == (40 // per_window,) and k.shape == (40 // per_window, per_window)
    full = agent.targets(torch.from_numpy(buf.start[idx]), torch.from_numpy(buf.actions[idx]))
    want = full[:, torch.arange(len(idx)).repeat_interleave(per_window), torch.from_numpy(k).reshape(-1)]
    x0 = agent.start_translations(buf.start[idx])
    torch.testing.assert_close(agent.pair_targets(x0, buf.actions[idx], k), want)


@pytest.mark.parametrize("targets", ["recompute", "stored"])
def test_pairs_per_window_trains_on_batch_size_pairs_from_fewer_windows(targets):
    """pairs_per_window m: ⌈B / m⌉ windows, m pairs inside each, and the update runs on all B pairs."""
    agent = make_agent(lookahead=6, targets=targets, pairs_per_window=4, batch_size=30)
    for _ in range(120):
        agent.step()
    assert agent.updates > 0 and torch.isfinite(agent.running_loss).all()
    buf = agent.buffer
    idx, k = buf.sample(np.random.default_rng(0), 30, per_window=4)
    assert idx.shape == (8,) and k.shape == (8, 4)  # 32 pairs: the batch rounded up to whole windows
    assert ((k >= 0) & (k < buf.length[idx, None])).all()


def test_exploratory_actions_are_held_for_explore_hold_steps():
    """With ε = 1 every action is random; explore_hold=4 repeats each draw for 4 steps."""
    agent = make_agent("swap_scale", epsilon=1.0, explore_hold=4, learning_starts=10_000)
    obs = np.zeros(2, np.float32)
    actions = np.array([agent.act(obs) for _ in range(400)]).reshape(100, 4)
    assert (actions == actions[:, :1]).all()
    assert len(np.unique(actions[:, 0])) == 3  # still uniform over the actions, not one repeated


@pytest.mark.parametrize("power", [0.0, 1.0, 3.0])
def test_horizon_power_shapes_the_distribution_of_k(power):
    """k ~ density ∝ k^p inside each window; p = 0 is uniform (the paper), never beyond a window."""
    agent = make_agent(lookahead=10, max_steps=30)
    for _ in range(200):
        agent.step()
    buf = agent.buffer
    idx, k = buf.sample(np.random.default_rng(0), 200_000, power)
    k = k[:, 0]
    assert (k < buf.length[idx]).all() and (k >= 0).all()
    full = buf.length[idx] == 10
    freq = np.bincount(k[full], minlength=10) / full.sum()
    edges = np.arange(11) / 10
    want = edges[1:] ** (1 + power) - edges[:-1] ** (1 + power)  # P(k) for density ∝ x^p on [0, 1)
    np.testing.assert_allclose(freq, want, atol=0.005)


def autograd_loss(agent: GSRL, idx: np.ndarray, k: np.ndarray) -> torch.Tensor:
    """Equation 9 of every member (P,), written with autograd from its definition: the reference for
    the written-out gradient of ``GSRL.loss_and_gradients``."""
    buf, tr, s = agent.buffer, agent.translator, agent.s
    pair_idx, pair_k = idx.repeat(k.shape[1]), k.reshape(-1)
    obs_plus = torch.from_numpy(buf.future[pair_idx, pair_k])
    if buf.targets is not None:
        target = torch.from_numpy(buf.targets[pair_idx, :, pair_k]).transpose(0, 1)
    else:
        with torch.set_grad_enabled(s.gradient == "full"):
            x0 = tr.to_old(agent.target_mu(tr.standardise(torch.from_numpy(buf.start[idx]))))
            members, windows = x0.shape[:2]
            kt = torch.from_numpy(k)
            preds = rollout_prefix(
                agent.forward_model,
                x0.reshape(members * windows, -1),
                torch.from_numpy(buf.actions[idx]).repeat(members, 1),
                (kt.max(1).values + 1).repeat(members),
            ).reshape(members, windows, -1, 2)
            target = tr.to_normalised(preds[:, torch.arange(windows).repeat_interleave(k.shape[1]), pair_k])
    y = tr.encode(obs_plus)
    huber = torch.nn.functional.huber_loss
    per_dim = huber(y, target, delta=s.huber_delta, reduction="none").mean(1)
    trans = (per_dim / y.var(1).clamp_min(1e-6) if agent.scale_free_loss else per_dim).mean(1)
    recon = tr.decode(y)
    target_recon = tr.standardise(obs_plus).expand_as(recon)
    rec = huber(recon, target_recon, delta=s.huber_delta, reduction="none").mean((1, 2))
    return trans + agent.beta * rec


@pytest.mark.parametrize(
    "settings",
    [
        {"gradient": "full", "target_network": "off"},
        {"gradient": "full", "target_network": "polyak"},
        {"gradient": "semi", "target_network": "polyak"},
        {"gradient": "semi", "target_network": "off", "huber_delta": 0.05},
        {"targets": "stored", "target_network": "hard"},
        {"gradient": "full", "target_network": "off", "scale_free_loss": True},
        {"gradient": "semi", "target_network": "polyak", "scale_free_loss": True, "huber_delta": 0.05},
    ],
)
def test_written_out_gradient_equals_autograd_of_equation_9(settings):
    """The update's hand-written gradient (translator, decoder, and with the full gradient through the
    rollout into μ(o⁺_s)) equals autograd's of the loss as defined, for every member."""
    agent = make_agent("swap_scale", lookahead=6, population=3, learning_starts=10_000, **settings)
    for _ in range(150):
        agent.step()
    agent.flush()
    if agent.target_mu is not agent.translator.mu:  # move the target translator: using the wrong one shows
        with torch.no_grad():
            for p in agent.target_mu.parameters():
                p.add_(0.05 * torch.randn_like(p))
    idx, k = agent.buffer.sample(np.random.default_rng(2), 32, per_window=4)
    params = list(agent.translator.parameters())
    losses = autograd_loss(agent, idx, k)
    losses.sum().backward()
    want = [p.grad.clone() for p in params]
    for p in params:
        p.grad = None
    per_dim, rec, y = agent.loss_and_gradients(idx, k)
    if agent.scale_free_loss:
        per_dim = per_dim / y.var(2).clamp_min(1e-6)
    torch.testing.assert_close(per_dim.mean(1) + agent.beta * rec, losses.detach())
    for p, g in zip(params, want, strict=True):
        torch.testing.assert_close(p.grad, g, rtol=1e-4, atol=1e-6)


def test_an_update_moves_the_weights_as_autograd_and_adam_would():
    """One ``update`` (written-out gradient, fused Adam) gives the weights that autograd's gradient of
    equation 9 and a plain Adam step give: the gradients' layout is one the fused kernel reads right."""
    settings = {"target_network": "off", "gradient": "full", "learning_starts": 10_000}
    agent = make_agent("swap_scale", lookahead=6, population=3, **settings)
    for _ in range(150):
        agent.step()
    agent.flush()
    rng_state = agent.rng.bit_generator.state
    s = agent.s
    idx, k = agent.buffer.sample(agent.rng, s.batch_size, s.horizon_power, s.pairs_per_window)
    params = list(agent.translator.parameters())
    autograd_loss(agent, idx, k).sum().backward()
    want = [p.detach().clone().requires_grad_() for p in params]
    for w, p in zip(want, params, strict=True):
        w.grad, p.grad = p.grad, None
    torch.optim.Adam(want, lr=s.lr, foreach=False).step()
    agent.rng.bit_generator.state = rng_state  # the update draws the same pairs
    agent.update()
    for p, w in zip(params, want, strict=True):
        torch.testing.assert_close(p, w, rtol=1e-5, atol=1e-6)
