"""Translator μ / decoder μ⁻¹: a population of independent MLPs with built-in normalisation."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from gsrl.translator import PopulationMLP, QuantileFeatures, RunningNorm, Translator, reconstruction_weights

LOW = torch.tensor([-1.2, -0.07])
HIGH = torch.tensor([0.6, 0.07])


def test_population_members_start_different():
    """Each member gets its own Xavier draw (zero biases), so the population is diverse."""
    torch.manual_seed(0)
    net = PopulationMLP(members=4, d_in=2, hidden=16, d_out=3)
    for p in range(1, 4):
        assert not torch.equal(net.w1[0], net.w1[p])
        assert not torch.equal(net.w2[0], net.w2[p])
    assert torch.count_nonzero(net.b1) == 0 and torch.count_nonzero(net.b2) == 0
    bound = (6 / (2 + 16)) ** 0.5  # xavier_uniform bound for a 2 x 16 matrix
    assert net.w1.abs().max() <= bound


def test_population_members_are_evaluated_independently():
    """Member p of the batched forward equals a plain MLP with member p's weights."""
    torch.manual_seed(1)
    net = PopulationMLP(members=3, d_in=2, hidden=8, d_out=2)
    x = torch.randn(3, 5, 2)
    out = net(x)
    assert out.shape == (3, 5, 2)
    for p in range(3):
        ref = torch.tanh(x[p] @ net.w1[p] + net.b1[p]) @ net.w2[p] + net.b2[p]
        torch.testing.assert_close(out[p], ref)


@pytest.mark.parametrize("circles", [None, torch.tensor([[1], [2]])])
@pytest.mark.parametrize("shared", [True, False])
def test_column_forward_and_written_out_backward_equal_autograd(shared, circles):
    """forward_columns is forward on transposed batches, and backward_columns sets the weights'
    gradients (and returns the input's) that autograd gives, for shared and per-member inputs, with
    and without a (cos, sin) pair projected onto the unit circle."""
    torch.manual_seed(3)
    net = PopulationMLP(members=3, d_in=2, hidden=8, d_out=3, circles=circles)
    with torch.no_grad():
        for p in net.parameters():
            p.add_(0.3 * torch.randn_like(p))  # non-zero biases, so that their gradients are exercised
    x = (torch.randn(5, 2) if shared else torch.randn(3, 5, 2)).requires_grad_()
    weights = torch.randn(3, 5, 3)
    (net(x) * weights).sum().backward()
    want = [p.grad.clone() for p in net.parameters()]
    with torch.no_grad():
        y, hidden = net.forward_columns(x.transpose(-1, -2))
        torch.testing.assert_close(y, net(x).transpose(1, 2))
        grad_x = net.backward_columns(x.transpose(-1, -2), hidden, weights.transpose(1, 2), input_grad=True)
    for p, g in zip(net.parameters(), want, strict=True):
        torch.testing.assert_close(p.grad, g)
    grad_x = grad_x.sum(0) if shared else grad_x
    torch.testing.assert_close(grad_x.transpose(-1, -2), x.grad)


def test_circle_outputs_sit_on_the_unit_circle_and_leave_other_channels_alone():
    """With circle_pairs, μ's (cos, sin) outputs have norm 1 on every path; other channels are the
    raw output layer's."""
    torch.manual_seed(5)
    low, high = torch.tensor([-1.0, -1.0, -8.0]), torch.tensor([1.0, 1.0, 8.0])
    tr = Translator(new_dim=4, old_low=low, old_high=high, hidden=16, members=3, circle_pairs=((0, 1),))
    plain = Translator(new_dim=4, old_low=low, old_high=high, hidden=16, members=3)
    plain.load_state_dict(tr.state_dict())
    obs = 3 * torch.randn(50, 4)
    out, raw = tr(obs), plain(obs)
    torch.testing.assert_close(out[..., :2].norm(dim=-1), torch.ones(3, 50))
    torch.testing.assert_close(out[..., :2], raw[..., :2] / raw[..., :2].norm(dim=-1, keepdim=True))
    torch.testing.assert_close(out[..., 2], raw[..., 2])
    torch.testing.assert_close(tr.translate(obs, 1), out[1])


def test_circle_pairs_need_old_bounds_of_one():
    """A (cos, sin) pair whose old bounds are not [-1, 1] cannot be on the unit circle in
    normalised units: refused when μ is built."""
    with pytest.raises(ValueError, match="circle_pairs"):
        Translator(new_dim=2, old_low=LOW, old_high=HIGH, circle_pairs=((0, 1),))


def test_gradient_of_one_member_touches_no_other():
    """Members share data but not weights: one member's loss only moves that member."""
    torch.manual_seed(2)
    net = PopulationMLP(members=3, d_in=2, hidden=8, d_out=2)
    out = net(torch.randn(5, 2).expand(3, 5, 2))
    out[1].pow(2).sum().backward()
    for param in net.parameters():
        assert param.grad[1].abs().sum() > 0
        assert torch.count_nonzero(param.grad[0]) == 0
        assert torch.count_nonzero(param.grad[2]) == 0


def test_reset_members_only_reinitialises_the_selected():
    """Re-starting a member leaves the others' weights untouched."""
    torch.manual_seed(3)
    net = PopulationMLP(members=3, d_in=2, hidden=8, d_out=2)
    with torch.no_grad():
        for param in net.parameters():
            param.add_(1.0)
    before = [param.detach().clone() for param in net.parameters()]
    net.reset_members(torch.tensor([False, True, False]))
    for old, new in zip(before, net.parameters(), strict=True):
        torch.testing.assert_close(new[0], old[0])
        torch.testing.assert_close(new[2], old[2])
        assert not torch.equal(new[1], old[1])
    assert torch.count_nonzero(net.b1[1]) == 0


def test_running_norm_matches_batch_statistics():
    """Chan's parallel update over uneven chunks equals the mean/variance of all data at once."""
    rng = np.random.default_rng(0)
    data = rng.normal([3.0, -1.0, 0.0], [2.0, 0.1, 5.0], size=(1000, 3)).astype(np.float32)
    norm = RunningNorm(3)
    for chunk in np.split(data, [1, 7, 300, 301, 650]):
        norm.update(torch.from_numpy(chunk))
    assert float(norm.count) == 1000
    torch.testing.assert_close(norm.mean, torch.from_numpy(data.mean(0)), rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(norm.var, torch.from_numpy(data.var(0)), rtol=1e-4, atol=1e-5)
    z = norm(torch.from_numpy(data))
    torch.testing.assert_close(z.mean(0), torch.zeros(3), rtol=0, atol=1e-3)
    torch.testing.assert_close(z.std(0, unbiased=False), torch.ones(3), rtol=1e-3, atol=1e-3)


@pytest.mark.parametrize(("normalise_input", "rank_input"), [(True, True), (True, False), (False, False)])
def test_translate_equals_forward_member(normalise_input, rank_input):
    """translate(obs, m) (the acting path) equals forward(obs)[m] (the training path)."""
    torch.manual_seed(4)
    tr = Translator(
        new_dim=3,
        old_low=LOW,
        old_high=HIGH,
        hidden=32,
        members=5,
        normalise_input=normalise_input,
        rank_input=rank_input,
    )
    seen = torch.randn(200, 3) * torch.tensor([5.0, 0.1, 1.0]) + 2.0
    tr.observe(seen, seen)
    obs = torch.randn(17, 3)
    full = tr(obs)
    assert full.shape == (5, 17, 2)
    for m in range(5):
        torch.testing.assert_close(tr.translate(obs, m), full[m], rtol=1e-5, atol=1e-6)


def test_old_unit_normalisation_round_trips():
    """Outputs live in normalised old units: centre maps to 0, the box edges to ±1."""
    tr = Translator(new_dim=2, old_low=LOW, old_high=HIGH)
    torch.testing.assert_close(
        tr.to_normalised(torch.stack([LOW, HIGH])), torch.tensor([[-1.0, -1.0], [1.0, 1.0]])
    )
    y = torch.randn(10, 2)
    torch.testing.assert_close(tr.to_normalised(tr.to_old(y)), y)
    # a fresh translator (zero biases) starts at the centre of the old box for a centred input
    torch.testing.assert_close(tr(torch.zeros(1, 2))[0, 0], (LOW + HIGH) / 2)


def test_decoder_maps_old_units_back_to_new_dim():
    """μ⁻¹ has one output per new sensor, for every member."""
    tr = Translator(new_dim=3, old_low=LOW, old_high=HIGH, members=2)
    y = tr.encode(torch.randn(6, 3))
    assert y.shape == (2, 6, 2)
    assert tr.decode(y).shape == (2, 6, 3)


def test_quantile_features_are_blind_to_a_monotone_warp():
    """Fit on o⁺ and on a monotone warp of it (a saturating channel, an exponential one), the
    features agree to within one knot interval (exactly at the knots): μ sees the same input
    whatever the warp."""
    x = torch.randn(4000, 2, dtype=torch.float64) * torch.tensor([1.0, 0.01], dtype=torch.float64)
    warped = torch.stack([torch.tanh(3 * x[:, 0]), torch.exp(50 * x[:, 1])], 1)
    plain, bent = QuantileFeatures(2), QuantileFeatures(2)
    plain.maybe_fit(x.float())
    bent.maybe_fit(warped.float())
    probe = torch.randn(500, 2, dtype=torch.float64) * torch.tensor([1.0, 0.01], dtype=torch.float64)
    probe_warped = torch.stack([torch.tanh(3 * probe[:, 0]), torch.exp(50 * probe[:, 1])], 1)
    u, v = plain(probe.float()), bent(probe_warped.float())
    torch.testing.assert_close(u, v, rtol=0, atol=2 / 63)  # 64 knots: 63 intervals over [-1, 1]
    assert (u - v).abs().mean() < 0.005
    assert u.abs().max() <= 1
    torch.testing.assert_close(u.std(0), torch.full((2,), 1 / 3), rtol=0.1, atol=0)  # N(0, 1) / tail


def test_quantile_features_keep_slope_in_the_tails():
    """The rarest 1 % of a channel spans a tenth of the features' range (evenly in rank, 2 %):
    μ can still tell apart the rare states a saturating sensor squeezes together."""
    x = torch.randn(8000, 1)
    q = QuantileFeatures(1)
    q.maybe_fit(x)
    u = q(x)[:, 0]
    low = u[x[:, 0] <= x[:, 0].quantile(0.01)]
    assert low.max() - low.min() > 0.1 * 2 and low.min() == -1


def test_quantile_features_fit_on_doublings_then_stay_fixed():
    """Zero before the first fit; refit each time the rows kept double, up to last_fit rows."""
    q = QuantileFeatures(1, knots=8, first_fit=10, last_fit=40)
    data = torch.linspace(0.0, 1.0, 200)[:, None]
    assert torch.equal(q(data[:5]), torch.zeros(5, 1))
    fits = []
    for rows in range(1, 201):
        before = q.knots.clone()
        q.maybe_fit(data[:rows])
        if not torch.equal(before, q.knots):
            fits.append(rows)
    assert fits == [10, 20, 40]
    torch.testing.assert_close(q.knots[0, [0, -1]], torch.tensor([0.0, data[39, 0]]))


def test_odd_members_reconstruct_the_standardised_view_alone():
    """With rank_input, μ⁻¹'s target weights: even members over both views (the CDF part at its
    share), odd members over the standardised one as without the CDF; without it, the plain mean."""
    w = reconstruction_weights(4, 3, rank_input=True)[..., 0]
    assert torch.equal(w[0], torch.full((6,), 1 / 6)) and torch.equal(w[1, 3:], torch.zeros(3))
    torch.testing.assert_close(w[1, :3], torch.full((3,), 1 / 3))
    faded = reconstruction_weights(4, 3, rank_input=True, rank_share=0.25)[..., 0]
    torch.testing.assert_close(faded[:, :3], w[:, :3])
    torch.testing.assert_close(faded[0, 3:], torch.full((3,), 0.25 / 6))
    assert torch.equal(reconstruction_weights(2, 3, rank_input=False)[..., 0], torch.full((2, 3), 1 / 3))
    assert torch.equal(reconstruction_weights(1, 2, rank_input=True)[0, :, 0], torch.full((4,), 0.25))
