"""The population: selection by running score with hysteresis, restarts, the acting average."""

from __future__ import annotations

import numpy as np
import torch
from test_adaptation import make_agent

from gsrl.policies import MountainCarHeuristic


def test_selection_picks_lowest_running_loss():
    """select keeps an EMA of each member's score and acts with the argmin (no hysteresis)."""
    agent = make_agent(population=3, selection_ema=0.5, learning_starts=10_000, selection_margin=0.0)
    pop = agent.population
    pop.select(torch.tensor([3.0, 1.0, 2.0]))
    torch.testing.assert_close(pop.running_loss, torch.tensor([3.0, 1.0, 2.0]))
    assert pop.selected == 1
    pop.select(torch.tensor([0.0, 5.0, 2.0]))  # EMA: [1.5, 3.0, 2.0]
    torch.testing.assert_close(pop.running_loss, torch.tensor([1.5, 3.0, 2.0]))
    assert pop.selected == 0
    pop.select(torch.tensor([4.0, 0.0, 2.0]))  # EMA: [2.75, 1.5, 2.0]
    assert pop.selected == 1


def test_selection_switches_only_for_a_clear_improvement():
    """With selection_margin, the acting member changes only when another is that much better."""
    agent = make_agent(population=2, selection_ema=1.0, selection_margin=0.1, learning_starts=10_000)
    pop = agent.population
    pop.select(torch.tensor([1.0, 1.0]))
    assert pop.selected == 0
    pop.select(torch.tensor([1.0, 0.95]))  # 5 % better: keep acting with member 0
    assert pop.selected == 0
    pop.select(torch.tensor([1.0, 0.85]))  # 15 % better: switch
    assert pop.selected == 1
    pop.select(torch.tensor([0.8, 0.85]))  # 6 % better: keep member 1
    assert pop.selected == 1


def test_restart_reinitialises_only_stuck_members():
    """Members far above the best score (and old enough) restart; the acting member never does; the
    stored targets' copy μ̄ takes their fresh weights, and their Adam moments are zeroed."""
    agent = make_agent(
        population=4,
        targets="stored",
        selection_ema=1.0,
        selection_margin=0.0,
        reinit_ratio=2.0,
        reinit_patience=1,
        learning_starts=20,
    )
    for _ in range(40):  # some updates: Adam has moments to zero
        agent.step()
    pop, mu = agent.population, agent.translator.mu
    before = {name: p.detach().clone() for name, p in mu.named_parameters()}
    pop.running_loss = torch.full((4,), float("inf"))
    pop.selected, restarts = 0, pop.restarts
    pop.select(torch.tensor([1.0, 5.0, 1.5, 3.0]))  # members 1 and 3 are > 2 × the best
    for name, new in mu.named_parameters():
        for m in (0, 2):
            assert torch.equal(before[name][m], new[m])
        if name in ("w1", "w2"):  # fresh Xavier draws
            assert not torch.equal(before[name][1], new[1]) and not torch.equal(before[name][3], new[3])
    assert pop.selected == 0 and pop.restarts == restarts + 2
    assert torch.isinf(pop.running_loss[[1, 3]]).all() and torch.isfinite(pop.running_loss[[0, 2]]).all()
    for target, online in zip(agent.target_mu.parameters(), mu.parameters(), strict=True):
        torch.testing.assert_close(target[[1, 3]], online[[1, 3]])
    moments = agent.optimiser.state[mu.w1]
    assert (moments["exp_avg"][[1, 3]] == 0).all() and (moments["exp_avg"][[0, 2]] != 0).any()


def test_restart_gives_the_acting_copy_the_fresh_weights():
    """A restarted member's acting average starts from its fresh weights; the others' keep theirs."""
    agent = make_agent(
        population=3, acting_average=0.1, selection_ema=1.0, reinit_ratio=2.0, reinit_patience=1
    )
    pop = agent.population
    with torch.no_grad():
        for p in pop.acting_mu.parameters():
            p.add_(1.0)
    before = [p.detach().clone() for p in pop.acting_mu.parameters()]
    pop.select(torch.tensor([1.0, 1.0, 9.0]))  # member 2 is > 2 × the best
    for shadow, online, old in zip(pop.acting_mu.parameters(), agent.translator.mu.parameters(), before):
        torch.testing.assert_close(shadow[2], online[2])
        torch.testing.assert_close(shadow[:2], old[:2])


def test_acting_average_follows_the_online_weights_and_is_what_pi_reads():
    """With ``acting_average`` τ, each update moves the acting copy τ of the way to the new online
    weights, and π acts through that copy; at 0 the copy is μ itself."""
    plain = make_agent()
    assert plain.population.acting_mu is plain.translator.mu
    agent = make_agent("swap_scale", population=2, acting_average=0.25, epsilon=0.0, learning_starts=40)
    for _ in range(60):
        agent.step()
    pop = agent.population
    before = [p.detach().clone() for p in pop.acting_mu.parameters()]
    agent.update()
    for shadow, online, old in zip(pop.acting_mu.parameters(), agent.translator.mu.parameters(), before):
        torch.testing.assert_close(shadow, old + 0.25 * (online - old))
        assert not torch.equal(shadow, online)
    obs = np.random.default_rng(0).uniform([-0.14, -0.6], [0.14, 0.3], (50, 2)).astype(np.float32)
    averaged = agent.translator.translate(torch.from_numpy(obs), 1, pop.acting_mu)
    pop.selected = 1
    want = MountainCarHeuristic().act(averaged)
    np.testing.assert_array_equal([agent.act(o) for o in obs], want.numpy())
