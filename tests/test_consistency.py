"""The consistency loss: targets are f's rollouts from translated starts, and the written-out gradient
is autograd's gradient of equation 9 as defined, in both target modes."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from test_adaptation import make_agent

from gsrl.adaptation import GSRL
from gsrl.consistency import (
    MIN_VAR,
    Pairs,
    gather_targets,
    insertion_targets,
    scale_free_gradients,
    scale_free_score,
    termination_term,
    window_rollouts,
)
from gsrl.dynamics import rollout, rollout_prefix


def filled(targets: str = "attached", **settings) -> GSRL:
    """A loop with a few hundred windows and no updates yet (its translator is still the initial one)."""
    agent = make_agent(
        "swap_scale", lookahead=6, population=3, learning_starts=10_000, targets=targets, **settings
    )
    for _ in range(150):
        agent.step()
    agent.flush()
    return agent


def test_insertion_targets_are_rollouts_from_the_target_copy():
    """ô = f^k(μ̄(o⁺_s)) in normalised old units, for every member: the stored targets' definition."""
    agent = filled("stored")
    tr = agent.translator
    with torch.no_grad():  # move μ̄ away from μ: using the wrong one shows
        for p in agent.target_mu.parameters():
            p.add_(0.05 * torch.randn_like(p))
    start, actions = agent.buffer.start[:32], agent.buffer.actions[:32]
    targets = insertion_targets(tr, agent.target_mu, agent.forward_model, start, actions)
    assert targets.shape == (32, 3, 6, 2)
    x0 = tr.to_old(agent.target_mu(tr.standardise(torch.from_numpy(start))))
    for m in range(3):
        expected = tr.to_normalised(rollout(agent.forward_model, x0[m], torch.from_numpy(actions)))
        np.testing.assert_allclose(targets[:, m], expected.numpy(), rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("per_window", [1, 4])
def test_attached_targets_are_the_full_rollout_at_each_pairs_horizon(per_window):
    """The pairs' targets out of the windows' shared rollouts equal the λ-step rollout picked at k,
    also when several pairs share a window."""
    agent = filled()
    tr, buf = agent.translator, agent.buffer
    idx, k = buf.sample(np.random.default_rng(1), 40, per_window=per_window)
    x0 = tr(torch.from_numpy(buf.start[idx]))  # μ(o⁺_s) in old units, every member: (P, W, d)
    with torch.no_grad():
        got = gather_targets(tr, window_rollouts(agent.forward_model, x0, buf.actions[idx], k), k)
    full = torch.stack(
        [rollout(agent.forward_model, x0[m], torch.from_numpy(buf.actions[idx])) for m in range(3)]
    )
    want = tr.to_normalised(
        full[:, torch.arange(len(idx)).repeat_interleave(per_window), torch.from_numpy(k).reshape(-1)]
    )
    torch.testing.assert_close(got, want)


def test_window_rollouts_are_differentiable_in_the_start_translations():
    """With grad on, the rollouts carry the graph back to x0 (what the attached gradient flows through),
    and give the same numbers as without."""
    agent = filled()
    buf = agent.buffer
    idx, k = buf.sample(np.random.default_rng(1), 32, per_window=4)
    x0 = agent.translator(torch.from_numpy(buf.start[idx])).detach().requires_grad_()
    with torch.enable_grad():
        attached = window_rollouts(agent.forward_model, x0, buf.actions[idx], k)
    with torch.no_grad():
        constant = window_rollouts(agent.forward_model, x0, buf.actions[idx], k)
    assert attached.requires_grad and not constant.requires_grad
    torch.testing.assert_close(attached.detach(), constant)
    attached.square().sum().backward()
    assert x0.grad.abs().sum() > 0


def autograd_loss(agent: GSRL, pairs: Pairs) -> torch.Tensor:
    """Equation 9 of every member (P,), written with autograd from its definition: the reference for
    the written-out gradient of :mod:`gsrl.consistency`."""
    tr, s = agent.translator, agent.s
    obs_plus = torch.from_numpy(pairs.obs_plus)
    if pairs.stored is not None:
        target = torch.from_numpy(pairs.stored).transpose(0, 1)
    else:  # attached: from the online μ, with the gradient through the rollout
        x0 = tr(torch.from_numpy(pairs.start))
        members, windows = x0.shape[:2]
        kt = torch.from_numpy(pairs.k)
        preds = rollout_prefix(
            agent.forward_model,
            x0.reshape(members * windows, -1),
            torch.from_numpy(pairs.actions).repeat(members, 1),
            (kt.max(1).values + 1).repeat(members),
        ).reshape(members, windows, -1, 2)
        rows = torch.arange(windows).repeat_interleave(pairs.k.shape[1])
        target = tr.to_normalised(preds[:, rows, torch.from_numpy(pairs.k).reshape(-1)])
    y = tr.encode(obs_plus)
    huber = torch.nn.functional.huber_loss
    if s.scale_free_loss:  # Huber of the residual in units of each dimension's spread of y, floored
        u = (y - target) / y.var(1, keepdim=True).clamp_min(agent.least_var.unsqueeze(1)).sqrt()
        trans = huber(u, torch.zeros_like(u), delta=s.scale_free_delta, reduction="none").mean((1, 2))
    else:
        trans = huber(y, target, delta=s.huber_delta, reduction="none").mean((1, 2))
    recon = tr.decode(y)
    target_recon = tr.standardise(obs_plus).expand_as(recon)
    weights = tr.recon_weights.transpose(1, 2)  # (P, 1, view): each member's target entries
    rec = (huber(recon, target_recon, delta=s.huber_delta, reduction="none") * weights).sum(2).mean(1)
    return trans + agent.loss.beta * rec


@pytest.mark.parametrize(
    "settings",
    [
        {"targets": "attached", "scale_free_loss": False},
        {"targets": "attached", "scale_free_loss": True},
        {"targets": "attached", "scale_free_loss": True, "scale_free_delta": 10.0},
        {"targets": "attached", "scale_free_loss": False, "huber_delta": 0.05},
        {"targets": "stored", "scale_free_loss": False},
        {"targets": "stored", "scale_free_loss": True, "huber_delta": 0.05},
    ],
)
def test_written_out_gradient_equals_autograd_of_equation_9(settings):
    """The hand-written gradient (translator, decoder, and with attached targets through the rollout
    into μ(o⁺_s)) equals autograd's of the loss as defined, for every member (the scale-free loss
    with its Huber threshold both reached and not)."""
    agent = filled(**settings)
    pairs = agent.sample()
    params = list(agent.translator.parameters())
    losses = autograd_loss(agent, pairs)
    losses.sum().backward()
    want = [p.grad.clone() for p in params]
    for p in params:
        p.grad = None
    loss = agent.loss_and_gradients(pairs)
    if not agent.s.scale_free_loss:  # the scale-free objective is trained on; per_dim is the raw loss
        torch.testing.assert_close(
            loss.per_dim.mean(1) + agent.loss.beta * loss.reconstruction, losses.detach()
        )
    for p, g in zip(params, want, strict=True):
        torch.testing.assert_close(p.grad, g, rtol=1e-4, atol=1e-6)


def test_written_out_gradient_equals_autograd_where_the_spread_floor_binds():
    """Where a batch's spread is below the floor, σ is the floor and carries no gradient; elsewhere
    the batch's own: the written-out gradient is autograd's of that definition, entry by entry."""
    agent = filled(scale_free_loss=True)
    pairs = agent.sample()
    y = agent.translator.encode(torch.from_numpy(pairs.obs_plus))  # (P, B, d)
    agent.least_var = y.var(1).detach() * torch.tensor([[4.0, 0.25], [0.25, 4.0], [4.0, 4.0]])
    params = list(agent.translator.parameters())
    autograd_loss(agent, pairs).sum().backward()
    want = [p.grad.clone() for p in params]
    for p in params:
        p.grad = None
    agent.loss_and_gradients(pairs)
    for p, g in zip(params, want, strict=True):
        torch.testing.assert_close(p.grad, g, rtol=1e-4, atol=1e-6)


def test_channels_the_box_bounds_have_no_spread_part_in_the_gradient():
    """For channels the termination box bounds, σ is the batch's spread held constant (the box holds
    their scale); elsewhere σ carries its gradient: the written-out ∂/∂y is autograd's of that loss."""
    torch.manual_seed(0)
    members, dims, batch, delta = 3, 4, 32, 0.5
    y = torch.randn(members, dims, batch, dtype=torch.float64, requires_grad=True)
    target = y.detach() + 0.4 * torch.randn(members, dims, batch, dtype=torch.float64)
    boxed = torch.tensor([True, False, True, False])
    var = y.var(2, keepdim=True)
    u = (y - target) / torch.where(boxed[:, None], var.detach(), var).sqrt()
    loss = torch.nn.functional.huber_loss(u, torch.zeros_like(u), delta=delta, reduction="none")
    (want,) = torch.autograd.grad(loss.mean((1, 2)).sum(), y)
    psi, grad = scale_free_gradients(y.detach(), (y - target).detach(), delta, boxed=boxed)
    torch.testing.assert_close(grad, want)
    torch.testing.assert_close(grad[:, boxed], psi[:, boxed])  # the residual's part alone
    assert not torch.allclose(grad[:, ~boxed], psi[:, ~boxed])


def test_a_batch_at_one_state_pulls_no_harder_than_an_ordinary_one():
    """Divided by a batch's own spread, a batch whose pairs all sit at one state (a balanced pendulum)
    pulls μ tens of times harder than an ordinary batch; floored at a share of the spread over the
    buffer (``measure_spread``) it pulls about as hard (uniform draws: the first pair an ordinary one)."""
    agent = filled(scale_free_loss=True, switched_share=0.0)
    agent.measure_spread()
    floor = agent.least_var
    pairs = agent.sample()
    fields = (pairs.start, pairs.actions, pairs.k, pairs.obs_plus)
    one = Pairs(*(np.repeat(a[:1], len(a), 0) for a in fields), None)  # every pair the first one

    def pull(p: Pairs, least_var: torch.Tensor | float) -> float:
        agent.least_var = least_var
        for q in agent.translator.parameters():
            q.grad = None
        agent.loss_and_gradients(p)
        return float(sum(q.grad.square().sum() for q in agent.translator.mu.parameters()).sqrt())

    ordinary = pull(pairs, floor)
    assert pull(pairs, MIN_VAR) == ordinary  # an ordinary batch is above the floor
    assert pull(one, MIN_VAR) > 20 * ordinary
    assert pull(one, floor) < 5 * ordinary


def test_an_update_moves_the_weights_as_autograd_and_adam_would():
    """One ``update`` (written-out gradient, fused Adam) gives the weights that autograd's gradient of
    equation 9 and a plain Adam step give: the gradients' layout is one the fused kernel reads right."""
    agent = filled(scale_free_loss=False, lr_final=None)
    rng_state = agent.rng.bit_generator.state
    pairs = agent.sample()
    params = list(agent.translator.parameters())
    agent.translator.fade_rank_reconstruction(1.0 - agent.progress)  # as the update weighs μ⁻¹'s target
    autograd_loss(agent, pairs).sum().backward()
    want = [p.detach().clone().requires_grad_() for p in params]
    for w, p in zip(want, params, strict=True):
        w.grad, p.grad = p.grad, None
    torch.optim.Adam(want, lr=agent.s.lr, foreach=False).step()
    agent.rng.bit_generator.state = rng_state  # the update draws the same pairs
    agent.update()
    for p, w in zip(params, want, strict=True):
        torch.testing.assert_close(p, w, rtol=1e-5, atol=1e-6)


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


def test_termination_term_is_the_gradient_of_its_loss():
    """The written-out ∂/∂y of the termination term equals autograd's, with and without the spread
    as scale; translations that obey the rule (inside the box, or outside it when terminal) cost 0."""
    torch.manual_seed(0)
    members, dims, batch = 3, 4, 64
    inf = float("inf")
    box = torch.tensor([[-1.0, -inf, -0.9, -inf], [1.0, inf, 0.9, inf]], dtype=torch.float64)
    terminal = torch.rand(batch) < 0.3
    y = (torch.randn(members, dims, batch, dtype=torch.float64) * 0.8).requires_grad_()
    for scale in (torch.rand(members, dims, 1, dtype=torch.float64) + 0.5, 1.0):
        loss, grad = termination_term(y.detach(), terminal, box, scale)
        s = torch.as_tensor(scale, dtype=torch.float64).expand(members, dims, 1)
        beyond = torch.relu(y - box[1][:, None]) + torch.relu(box[0][:, None] - y)
        inside_cost = (beyond**2 / s * ~terminal).sum((1, 2))
        bounded = torch.isfinite(box[0])
        depth = torch.minimum(box[1][:, None] - y, y - box[0][:, None])[:, bounded]
        face = depth.argmin(1)
        gap = torch.relu(depth.min(1).values) * terminal
        terminal_cost = (gap**2 / s[:, bounded, 0].gather(1, face)).sum(1)
        expected = (inside_cost + terminal_cost) / (dims * batch)
        torch.testing.assert_close(loss, expected)
        (autograd,) = torch.autograd.grad(expected.sum(), y)
        torch.testing.assert_close(grad, autograd)
    obeying = y.detach().clamp(-0.5, 0.5)
    obeying[:, 0, terminal] = 1.5  # terminal translations outside x's bound
    loss, grad = termination_term(obeying, terminal, box, 1.0)
    assert torch.equal(loss, torch.zeros(members, dtype=torch.float64)) and not grad.any()
