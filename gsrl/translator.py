"""Translator μ: o⁺ -> o and decoder μ⁻¹: o -> o⁺, as a population of P members in one batched model.

Each member is the paper's network (one hidden layer of 128 tanh units, linear output, Xavier
weights, zero biases). Members share data but not weights; all P are evaluated with one ``baddbmm``
per layer. Inputs are standardised with running statistics of o⁺ (seen data only), and with
``rank_input`` each channel's empirical CDF rides beside it (:class:`QuantileFeatures`); outputs live
in *normalised old units* ``(o - centre) / half_range`` of the old observation bounds, which the agent
knew before the change.
"""

from __future__ import annotations

import torch
from torch import nn

from gsrl.specs import EnvSpec


def circle_scale(raw: torch.Tensor, circles: torch.Tensor, dim: int) -> torch.Tensor:
    """Each output's factor onto the unit circle: 1/‖(c, s)‖ on the (cos, sin) pairs ``circles``
    (2, K) along ``dim``, 1 elsewhere (differentiable, for autograd's callers)."""
    c, s = raw.index_select(dim, circles[0]), raw.index_select(dim, circles[1])
    inv_r = (c * c + s * s).clamp_min(1e-12).rsqrt()
    return torch.ones_like(raw).index_copy(dim, circles[0], inv_r).index_copy(dim, circles[1], inv_r)


class PopulationMLP(nn.Module):
    """P independent one-hidden-layer tanh MLPs evaluated together: (P, N, d_in) -> (P, N, d_out).

    With ``circles`` (2, K), the output pairs (cos, sin) it names are projected onto the unit circle:
    an old observation that encodes an angle so cannot be inflated or shrunk by μ (on Acrobot μ
    inflated them: 0/4; with the circle and the learned f, `affine` 5/6; benchmarks/README.md)."""

    def __init__(self, members: int, d_in: int, hidden: int, d_out: int, circles: torch.Tensor | None = None):
        super().__init__()
        self.w1 = nn.Parameter(torch.empty(members, d_in, hidden))
        self.b1 = nn.Parameter(torch.zeros(members, 1, hidden))
        self.w2 = nn.Parameter(torch.empty(members, hidden, d_out))
        self.b2 = nn.Parameter(torch.zeros(members, 1, d_out))
        self.circles = circles if circles is not None and circles.numel() else None
        self.reset_members(torch.ones(members, dtype=torch.bool))

    def on_circles(self, raw: torch.Tensor, dim: int) -> torch.Tensor:
        """The raw outputs with their (cos, sin) pairs projected onto the unit circle."""
        return raw if self.circles is None else raw * circle_scale(raw, self.circles, dim)

    @torch.no_grad()
    def reset_members(self, which: torch.Tensor) -> None:
        """Xavier weights and zero biases for the selected members (initialisation or re-start)."""
        for p in range(self.w1.shape[0]):
            if which[p]:
                nn.init.xavier_uniform_(self.w1[p])
                nn.init.xavier_uniform_(self.w2[p])
                self.b1[p].zero_()
                self.b2[p].zero_()

    def per_member(self, x: torch.Tensor) -> torch.Tensor:
        """A batch shared by all members (2-D) as one batch per member (3-D), without a copy."""
        return x.expand(self.w1.shape[0], *x.shape) if x.dim() == 2 else x

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x: (N, d_in) shared by all members, or (P, N, d_in) one batch per member."""
        x = self.per_member(x)
        h = torch.tanh(torch.baddbmm(self.b1, x, self.w1))
        return self.on_circles(torch.baddbmm(self.b2, h, self.w2), -1)

    def forward_columns(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The same function on column batches, x: (d_in, N) shared or (P, d_in, N), for training:
        the output (P, d_out, N) and the hidden layer (P, H, N) that :meth:`backward_columns` needs.

        With rows as columns, the matmuls of a 2-wide output layer and of its weight gradient run
        ~3x faster than in (P, N, d) (benchmarks/README.md, Throughput)."""
        h = torch.tanh(torch.baddbmm(self.b1.transpose(1, 2), self.w1.transpose(1, 2), self.per_member(x)))
        return self.on_circles(self.raw_columns(h), 1), h

    def raw_columns(self, h: torch.Tensor) -> torch.Tensor:
        """The output layer before any projection onto circles, on columns (P, d_out, N)."""
        return torch.baddbmm(self.b2.transpose(1, 2), self.w2.transpose(1, 2), h)

    def through_circles(self, h: torch.Tensor, grad_out: torch.Tensor) -> torch.Tensor:
        """∂loss/∂(raw output) from ∂loss/∂output on columns: on a pair, (g − u (u·g)) / ‖raw‖ with
        u the projected pair (the raw outputs are recomputed from ``h``: 2-6 rows, cheap)."""
        if self.circles is None:
            return grad_out
        raw = self.raw_columns(h)
        scale = circle_scale(raw, self.circles, 1)
        u, (cos, sin) = raw * scale, self.circles
        ug = u * grad_out
        along = ug.index_select(1, cos) + ug.index_select(1, sin)
        dot = torch.zeros_like(raw).index_copy(1, cos, along).index_copy(1, sin, along)
        return (grad_out - u * dot) * scale

    def backward_columns(
        self, x: torch.Tensor, h: torch.Tensor, grad_out: torch.Tensor, input_grad: bool = False
    ) -> torch.Tensor | None:
        """Set every weight's ``.grad`` from ∂loss/∂output (P, d_out, N) of :meth:`forward_columns`
        (written out: autograd's graph of these ~10 ops cost more than their arithmetic), and return
        ∂loss/∂x (P, d_in, N) if asked."""
        grad_out = self.through_circles(h, grad_out)
        # contiguous: the fused Adam kernel misreads a transposed gradient (tested in test_adaptation)
        self.w2.grad = torch.bmm(grad_out, h.transpose(1, 2)).transpose(1, 2).contiguous()
        self.b2.grad = grad_out.sum(2).unsqueeze(1)
        grad_h = torch.ops.aten.tanh_backward(torch.bmm(self.w2.detach(), grad_out), h)
        self.w1.grad = torch.bmm(self.per_member(x), grad_h.transpose(1, 2))
        self.b1.grad = grad_h.sum(2).unsqueeze(1)
        return torch.bmm(self.w1.detach(), grad_h) if input_grad else None


class RunningNorm(nn.Module):
    """Running mean/variance of o⁺ (Chan's parallel update), to standardise the translator input."""

    def __init__(self, dim: int):
        super().__init__()
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("var", torch.ones(dim))
        self.register_buffer("count", torch.zeros(()))

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        x = x.reshape(-1, x.shape[-1])
        n, total = x.shape[0], self.count + x.shape[0]
        delta = x.mean(0) - self.mean
        batch_var = x.var(0, unbiased=False)
        self.var.copy_((self.var * self.count + batch_var * n + delta**2 * self.count * n / total) / total)
        self.mean.add_(delta * n / total)
        self.count.copy_(total)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.mean) / self.var.clamp_min(1e-12).sqrt()


# The normal score of the outermost knots inside the data's extremes (probabilities 0.13 % and
# 99.87 %); 2.5 resolved the tails less in the supervised diagnosis (benchmarks/README.md, session 22)
NORMAL_SCORE_TAIL = 3.0


class QuantileFeatures(nn.Module):
    """Each o⁺ channel's empirical CDF as a normal score Φ⁻¹(rank) / NORMAL_SCORE_TAIL in [-1, 1],
    piecewise linear between quantile knots: a monotone re-encoding of a channel (a saturating
    sensor) leaves it unchanged, so μ need not learn to undo one.

    The knots sit evenly in normal score, out to ±NORMAL_SCORE_TAIL and then the data's extremes, so a
    channel's rare tails, where a saturating sensor squeezes states together, keep knots and slope
    (evenly in rank, the last 1.6 % of the data shared one linear piece, 1/63 of the range). The
    knots are refit from every o⁺ kept each time the rows seen double, from ``first_fit`` through
    ``last_fit`` rows, then stay fixed so that μ's late, fine fit is not disturbed; before the first
    fit the features are 0."""

    def __init__(self, dim: int, knots: int = 64, first_fit: int = 64, last_fit: int = 8192):
        super().__init__()
        scores = torch.linspace(-NORMAL_SCORE_TAIL, NORMAL_SCORE_TAIL, knots, dtype=torch.float64)
        self.register_buffer("levels", (scores / NORMAL_SCORE_TAIL).float())
        self.probabilities = torch.distributions.Normal(0.0, 1.0).cdf(scores)
        self.probabilities[[0, -1]] = torch.tensor([0.0, 1.0], dtype=torch.float64)  # the extremes
        self.register_buffer("knots", torch.zeros(dim, knots))
        self.register_buffer("next_fit", torch.tensor(first_fit))
        self.first_fit, self.last_fit = first_fit, last_fit

    @property
    def fitted(self) -> bool:
        """Whether the knots were fit yet (a fit moves ``next_fit`` past ``first_fit``)."""
        return int(self.next_fit) > self.first_fit

    @torch.no_grad()
    def maybe_fit(self, kept: torch.Tensor) -> None:
        """Refit the knots from ``kept`` (every o⁺ the loop keeps) when the schedule says so."""
        rows = kept.shape[0]
        if rows < int(self.next_fit) or int(self.next_fit) > self.last_fit:
            return
        self.knots.copy_(torch.quantile(kept.double(), self.probabilities, dim=0).T)
        self.next_fit.fill_(2 * rows)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.fitted:
            return torch.zeros_like(x)
        flat = x.reshape(-1, x.shape[-1]).T.contiguous()  # (d, N)
        upper = torch.searchsorted(self.knots, flat).clamp(1, self.knots.shape[1] - 1)
        low, high = self.knots.gather(1, upper - 1), self.knots.gather(1, upper)
        t = ((flat - low) / (high - low).clamp_min(1e-12)).clamp(0.0, 1.0)
        u = self.levels[upper - 1] + t * (self.levels[upper] - self.levels[upper - 1])
        return u.T.reshape(x.shape)


def reconstruction_weights(
    members: int, new_dim: int, rank_input: bool, rank_share: float = 1.0
) -> torch.Tensor:
    """Each member's weight on each entry of μ⁻¹'s target (P, view, 1).

    With ``rank_input`` the even members reconstruct the CDF features too, at ``rank_share`` of the
    standardised entries' weight, which keeps apart the states a saturating sensor squeezes together;
    the odd members reconstruct the standardised view alone. A target μ⁻¹ cannot fit exactly biases
    μ, which costs precision on a linear change (benchmarks/README.md), so the loop fades the share
    out over the run. The selection picks per run; a lone member reconstructs both."""
    weights = torch.full((members, new_dim, 1), 1.0 / (2 * new_dim if rank_input else new_dim))
    if not rank_input:
        return weights
    rank = weights * rank_share
    rank[1::2] = 0
    weights[1::2] *= 2  # the odd members' standardised entries weigh what they do without the CDF
    return torch.cat([weights, rank], 1)


class Translator(nn.Module):
    """μ and μ⁻¹ for P members, with old-unit normalisation built in."""

    def __init__(
        self,
        new_dim: int,
        old_low: torch.Tensor,
        old_high: torch.Tensor,
        hidden: int = 128,
        members: int = 1,
        normalise_input: bool = True,
        rank_input: bool = False,
        circle_pairs: tuple[tuple[int, int], ...] = (),
    ):
        super().__init__()
        old_dim = old_low.shape[0]
        self.members = members
        self.normalise_input = normalise_input
        self.input_norm = RunningNorm(new_dim)
        self.quantiles = QuantileFeatures(new_dim) if rank_input else None
        self.register_buffer("centre", (old_high + old_low) / 2)
        self.register_buffer("half_range", (old_high - old_low) / 2)
        view = 2 * new_dim if rank_input else new_dim
        on_circle = [i for pair in circle_pairs for i in pair]
        if not torch.equal(old_low[on_circle], -old_high[on_circle]) or (old_high[on_circle] != 1).any():
            raise ValueError(f"circle_pairs={circle_pairs}: their old bounds must be [-1, 1]")
        circles = torch.tensor(circle_pairs, dtype=torch.long).reshape(-1, 2).T
        self.mu = PopulationMLP(members, view, hidden, old_dim, circles)
        self.mu_inv = PopulationMLP(members, old_dim, hidden, view)
        self.register_buffer("recon_weights", reconstruction_weights(members, new_dim, rank_input))
        self.new_dim = new_dim

    def observe(self, batch: torch.Tensor, kept: torch.Tensor) -> None:
        """Update the input statistics with o⁺ just seen (``batch``), and the quantile knots from
        every o⁺ kept so far (``kept``, which may already include the batch) on their schedule."""
        self.input_norm.update(batch)
        if self.quantiles is not None:
            self.quantiles.maybe_fit(kept)

    @torch.no_grad()
    def fade_rank_reconstruction(self, share: float) -> None:
        """Weigh the even members' CDF reconstruction at ``share`` (1 at the start, 0 at the end)."""
        if self.quantiles is not None:
            self.recon_weights.copy_(reconstruction_weights(self.members, self.new_dim, True, share))

    def standardise(self, obs_plus: torch.Tensor) -> torch.Tensor:
        """The translator's (and decoder target's) view of o⁺: standardised, and with ``rank_input``
        each channel's empirical CDF beside it."""
        view = self.input_norm(obs_plus) if self.normalise_input else obs_plus
        if self.quantiles is None:
            return view
        return torch.cat([view, self.quantiles(obs_plus)], -1)

    def encode(self, obs_plus: torch.Tensor) -> torch.Tensor:
        """μ in normalised old units: (N, d⁺) or (P, N, d⁺) -> (P, N, d)."""
        return self.mu(self.standardise(obs_plus))

    def decode(self, y: torch.Tensor) -> torch.Tensor:
        """μ⁻¹ from normalised old units back to standardised o⁺."""
        return self.mu_inv(y)

    def to_old(self, y: torch.Tensor) -> torch.Tensor:
        return self.centre + self.half_range * y

    def to_normalised(self, obs: torch.Tensor) -> torch.Tensor:
        return (obs - self.centre) / self.half_range

    def forward(self, obs_plus: torch.Tensor) -> torch.Tensor:
        """μ(o⁺) in old observation units, every member: (P, N, d)."""
        return self.to_old(self.encode(obs_plus))

    @torch.no_grad()
    def translate(self, obs_plus: torch.Tensor, member: int, mu: PopulationMLP | None = None) -> torch.Tensor:
        """One member's translation (N, d) for acting and evaluation, without building all P; with
        ``mu``, through that copy of μ's weights (GSRL's acting average)."""
        x = self.standardise(obs_plus)
        mu = self.mu if mu is None else mu
        h = torch.tanh(torch.addmm(mu.b1[member], x, mu.w1[member]))
        return self.to_old(mu.on_circles(torch.addmm(mu.b2[member], h, mu.w2[member]), -1))


def translator_for(
    spec: EnvSpec,
    new_dim: int,
    hidden: int,
    members: int,
    normalise_input: bool,
    rank_input: bool,
    circle_outputs: bool = False,
) -> Translator:
    """μ and μ⁻¹ for the env's old observations, in the normalised units of its spec's old box
    (finite even where gymnasium's own Box is not); with ``circle_outputs``, μ's (cos, sin) pairs
    of the spec's ``circle_pairs`` on the unit circle."""
    return Translator(
        new_dim=new_dim,
        old_low=torch.as_tensor(spec.obs_low, dtype=torch.float32),
        old_high=torch.as_tensor(spec.obs_high, dtype=torch.float32),
        hidden=hidden,
        members=members,
        normalise_input=normalise_input,
        rank_input=rank_input,
        circle_pairs=spec.circle_pairs if circle_outputs else (),
    )
