"""Forward models f(o_t, a_t) -> o_{t+1} in the *old* encoding: a learned MLP or the true dynamics.

Both work on batches of torch tensors, so λ-step targets for many starts are one batched rollout.
"""

from __future__ import annotations

import functools
import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, TypeVar

import numpy as np
import torch
from torch import nn
from tqdm.auto import tqdm

from gsrl.cache import cached_artifact
from gsrl.envs import make_env
from gsrl.errors import ConfigError
from gsrl.fastpaths import fast_path, require_equal
from gsrl.oracles import ORACLES, MountainCarOracle  # noqa: F401  (re-exported)
from gsrl.policies import Policy, env_action, random_action

Model = TypeVar("Model", bound=nn.Module)


class ForwardModel(Protocol):
    """Batched one-step prediction in old-encoding units."""

    def __call__(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor: ...


def oracle(
    env_id: str,
    policy: Policy | None = None,
    policy_key: dict | None = None,
    cache_dir: str | None = None,
) -> ForwardModel:
    """The true-dynamics forward model of ``env_id`` (needs no data, so ignores the policy)."""
    if env_id not in ORACLES:
        raise ConfigError(
            f"forward_model=oracle has no true dynamics for env.id={env_id!r}; allowed: {sorted(ORACLES)}"
        )
    return ORACLES[env_id]()


class TransitionMLP(nn.Module):
    """A ReLU MLP over (o, Δo)-like inputs with o and Δo statistics fitted on the training split
    (the learned forward model and the inverse dynamics model share it)."""

    def __init__(self, obs_dim: int, d_in: int, d_out: int, hidden: int, layers: int):
        super().__init__()
        sizes = [d_in] + [hidden] * layers
        blocks: list[nn.Module] = []
        for a, b in zip(sizes[:-1], sizes[1:]):
            blocks += [nn.Linear(a, b), nn.ReLU()]
        self.net = nn.Sequential(*blocks, nn.Linear(sizes[-1], d_out))
        for name in ("obs_mean", "obs_std", "delta_mean", "delta_std"):
            self.register_buffer(name, torch.zeros(obs_dim) if "mean" in name else torch.ones(obs_dim))

    def set_normalisation(self: Model, obs: torch.Tensor, delta: torch.Tensor) -> Model:
        """Fit shifts and scales of o and Δo on the training split (a step's Δo is tiny next to o)."""
        self.obs_mean.copy_(obs.mean(0))
        self.obs_std.copy_(obs.std(0).clamp_min(1e-6))
        self.delta_mean.copy_(delta.mean(0))
        self.delta_std.copy_(delta.std(0).clamp_min(1e-8))
        return self


def folded_steps(
    start: torch.Tensor,
    actions: torch.Tensor,
    discrete: bool,
    obs_w: torch.Tensor,
    act_w: torch.Tensor,
    bias: torch.Tensor,
    hidden_w: list[torch.Tensor],
    hidden_b: list[torch.Tensor],
    packed: bool,
    out_w: torch.Tensor,
    out_b: torch.Tensor,
    keep: bool,
) -> tuple[torch.Tensor, list[torch.Tensor]]:
    """λ folded steps without autograd: predictions (λ, B, d) and, if ``keep``, every step's ReLU
    outputs (the backward's masks). Packed bfloat16 layers run oneDNN's kernel with the ReLU fused.
    Each layer is ``b + mm``, not ``addmm``: TorchScript rewrites addmm so, and on AVX2-only CPUs the
    fused addmm rounds differently, so written out the eager loop has the scripted one's bits."""
    steps, batch = actions.shape[1], start.shape[0]
    out = torch.empty([steps, batch, start.shape[1]], dtype=start.dtype)
    obs = start
    saved: list[torch.Tensor] = []
    for k in range(steps):
        if discrete:  # a lookup of bias + the action's column: no one-hot code
            pre = torch.embedding(act_w, actions[:, k])
        else:
            pre = bias + torch.mm(actions[:, k].reshape(batch, -1).to(start.dtype), act_w)
        h = torch.relu(pre + torch.mm(obs, obs_w))
        if keep:
            saved.append(h)
        for i in range(len(hidden_w)):
            h = hidden_relu(h.to(hidden_b[i].dtype), hidden_w[i], hidden_b[i], packed)
            if keep:
                saved.append(h)
        obs = (obs + out_b) + torch.mm(h.to(start.dtype), out_w)
        out[k] = obs
    return out, saved


def folded_steps_backward(
    grad_out: torch.Tensor,
    saved: list[torch.Tensor],
    hidden_wt: list[torch.Tensor],
    packed: bool,
    native_mask: bool,
    obs_w_t: torch.Tensor,
    out_w_t: torch.Tensor,
) -> torch.Tensor:
    """∂/∂start of λ folded steps for ``grad_out`` (λ, B, d): the transposed weights in reverse,
    masked where the kept ReLU outputs are zero (f is frozen, so no weight gradients)."""
    steps, n = grad_out.shape[0], len(hidden_wt) + 1
    g = torch.zeros_like(grad_out[0])  # gradient w.r.t. the state after step k: (B, d)
    for back in range(steps):
        k = steps - 1 - back
        g = g + grad_out[k]
        top = saved[k * n + n - 1]
        gh = relu_backward(torch.mm(g, out_w_t).to(top.dtype), top, native_mask)
        for down in range(n - 1):
            i = n - 2 - down
            below = saved[k * n + i]
            gh = hidden_transposed(gh, hidden_wt[i], packed)
            gh = relu_backward(gh.to(below.dtype), below, native_mask)
        g = g + torch.mm(gh, obs_w_t)
    return g


def hidden_relu(h: torch.Tensor, w: torch.Tensor, b: torch.Tensor, packed: bool) -> torch.Tensor:
    """relu(h Wᵀ + b) of a hidden layer whose W is in kernel form (:func:`kernel_weight`); packed, one
    oneDNN call with the ReLU fused (a private op: see :func:`packed_bf16`)."""
    if packed:
        return torch.ops.mkldnn._linear_pointwise(h, w, b, "relu", [], "")
    return torch.relu(b + torch.mm(h, w))


def hidden_transposed(g: torch.Tensor, wt: torch.Tensor, packed: bool) -> torch.Tensor:
    """g W of a hidden layer for the backward, ``wt`` being Wᵀ in kernel form."""
    if packed:
        return torch.ops.mkldnn._linear_pointwise(g, wt, None, "none", [], "")
    return torch.mm(g, wt)


def relu_backward(grad: torch.Tensor, out: torch.Tensor, native: bool) -> torch.Tensor:
    """``grad`` where the ReLU output ``out`` is positive, else 0: aten's one-kernel threshold_backward
    (an internal op: see :func:`native_relu_backward`) if ``native``, else masked_fill, the same bits."""
    if native:
        return torch.ops.aten.threshold_backward(grad, out, 0.0)
    return grad.masked_fill(out <= 0, 0.0)


def kernel_weight(weight: torch.Tensor, packed: bool) -> torch.Tensor:
    """A linear ``weight`` (out, in) as the kernels multiply by its transpose: a contiguous (in, out)
    copy, or packed, oneDNN's blocked copy. Reordering on every call is most of a small matmul's cost in
    bfloat16 (1.3-1.5x at 64-128 rows on AMX); float32's plain mm is faster unpacked. 128 (the
    robust defaults' rollout rows) is only a hint: any batch size works."""
    if packed:
        return torch.ops.mkldnn._reorder_linear_weight(weight.contiguous(), 128)
    return weight.T.clone(memory_format=torch.contiguous_format)


EAGER_KERNELS = (folded_steps, folded_steps_backward)


@functools.cache
def scripted_kernels() -> tuple[Callable, Callable]:
    """The two loops above compiled by TorchScript, whose interpreter dispatches the ~10 small ops of
    each step with less overhead than Python: a λ = 10 rollout of 128 rows with its backward took
    2.6 ms against 3.5 eager, with the same bits (2026-12-15; each layer as ``b + mm``: see
    :func:`folded_steps`). Compiled once per process."""
    with warnings.catch_warnings():
        # deprecated for torch.compile: a DeprecationWarning, in torch 2.14 a FutureWarning
        warnings.filterwarnings("ignore", message="`torch.jit.script` is deprecated")
        return torch.jit.script(folded_steps), torch.jit.script(folded_steps_backward)


def rollout_kernels() -> tuple[Callable, Callable]:
    """The kernels rollouts run: TorchScript's where :func:`torchscript` passed, else the eager ones."""
    return scripted_kernels() if torchscript() else EAGER_KERNELS


@fast_path("mkldnn_packed_bf16")
def packed_bf16() -> bool:
    """oneDNN's packed bfloat16 layers (private mkldnn ops), where this torch and CPU support bfloat16:
    both kernel uses give the unpacked path's result on a tiny integer-valued layer (exact in any order
    of summation)."""
    if not torch.ops.mkldnn._is_mkldnn_bf16_supported():
        return False
    gen = torch.Generator().manual_seed(0)
    w, x, b = (torch.randint(-2, 3, size, generator=gen).bfloat16() for size in ((8, 8), (4, 8), (8,)))
    fast, public = (hidden_relu(x, kernel_weight(w, p), b, p) for p in (True, False))
    require_equal(fast, public, "mkldnn._linear_pointwise with ReLU")
    fast, public = (hidden_transposed(x, kernel_weight(w.T, p), p) for p in (True, False))
    require_equal(fast, public, "mkldnn._linear_pointwise")
    return True


@fast_path("threshold_backward")
def native_relu_backward() -> bool:
    """aten's threshold_backward masks as masked_fill does, at 0, -0 and NaN ReLU outputs too."""
    grad = torch.tensor([1.0, -2.0, 3.0, 4.0, -5.0])
    out = torch.tensor([0.0, 1.0, -1.0, float("nan"), -0.0])
    require_equal(relu_backward(grad, out, True), relu_backward(grad, out, False), "aten.threshold_backward")
    return True


@fast_path("torchscript")
def torchscript() -> bool:
    """TorchScript (deprecated by torch) still compiles the two kernels, and they compute what the eager
    functions do on a tiny integer-valued model (exact in any order of operations)."""
    gen = torch.Generator().manual_seed(0)
    model = LearnedForwardModel(2, 3, hidden=4, layers=2)
    with torch.no_grad():
        for p in model.parameters():
            p.copy_(torch.randint(-1, 2, p.shape, generator=gen))
    layers = model.fold().folded
    start = torch.randint(-1, 2, (3, 2), generator=gen).float()
    actions = torch.randint(0, 3, (3, 2), generator=gen)
    grad_out = torch.randint(-1, 2, (2, 3, 2), generator=gen).float()
    fast_run, public_run = (
        kernel_outputs(k, layers, start, actions, grad_out) for k in (scripted_kernels(), EAGER_KERNELS)
    )
    for fast, public in zip(fast_run, public_run, strict=True):
        require_equal(fast, public, "a TorchScript rollout kernel")
    return True


def kernel_outputs(
    kernels: tuple[Callable, Callable],
    layers: FoldedLayers,
    start: torch.Tensor,
    actions: torch.Tensor,
    grad_out: torch.Tensor,
) -> list[torch.Tensor]:
    """Everything ``kernels`` compute for ``layers``: the predictions, the kept ReLU outputs and
    ∂/∂start of ``grad_out`` (what :func:`torchscript` compares)."""
    out, saved = kernels[0](*layers.step_args(start, actions, True))
    return [out, *saved, kernels[1](*layers.backward_args(grad_out, saved))]


@dataclass(frozen=True)
class FoldedLayers:
    """A LearnedForwardModel's rollout form (see :meth:`LearnedForwardModel.fold`): normalisations and
    the action code inside the first and last layers, hidden weights ready for the kernels above."""

    discrete: bool  # act_w is indexed by action (one-hot code) or multiplied (continuous actions)
    obs_w: torch.Tensor  # (d, H) float32: the first layer's observation columns, over obs_std
    act_w: torch.Tensor  # (n_actions, H): bias + each action's column; continuous: (A, H) columns
    bias: torch.Tensor  # (H,) the first layer's bias after folding obs_mean
    hidden_w: list[torch.Tensor]  # (H, H) as (in, out), or oneDNN-packed (bfloat16)
    hidden_b: list[torch.Tensor]  # (H,) in the net dtype
    hidden_wt: list[torch.Tensor]  # the transposes, for the backward (packed alike)
    packed: bool
    out_w: torch.Tensor  # (H, d) float32, scaled by delta_std
    out_b: torch.Tensor  # (d,) float32, with delta_mean
    obs_w_t: torch.Tensor  # obs_w and out_w transposed, for the backward
    out_w_t: torch.Tensor

    def step_args(self, start: torch.Tensor, actions: torch.Tensor, keep: bool) -> tuple:
        """:func:`folded_steps`'s arguments for these layers."""
        actions = actions.long() if self.discrete else actions
        weights = (self.obs_w, self.act_w, self.bias, self.hidden_w, self.hidden_b, self.packed)
        return (start, actions, self.discrete, *weights, self.out_w, self.out_b, keep)

    def backward_args(self, grad_out: torch.Tensor, saved: list[torch.Tensor]) -> tuple:
        """:func:`folded_steps_backward`'s arguments for these layers."""
        mask = native_relu_backward()
        return (grad_out, saved, self.hidden_wt, self.packed, mask, self.obs_w_t, self.out_w_t)

    def steps(self, start: torch.Tensor, actions: torch.Tensor, keep: bool) -> tuple[torch.Tensor, list]:
        """:func:`folded_steps` of these layers (TorchScript's where it runs)."""
        return rollout_kernels()[0](*self.step_args(start, actions, keep))

    def steps_backward(self, grad_out: torch.Tensor, saved: list[torch.Tensor]) -> torch.Tensor:
        """:func:`folded_steps_backward` of these layers (TorchScript's where it runs)."""
        return rollout_kernels()[1](*self.backward_args(grad_out, saved))


class LearnedForwardModel(TransitionMLP):
    """The paper's MLP: [o, one-hot a] -> normalised Δo, 3 hidden layers of 256 ReLU units.

    With continuous actions (``n_actions == 0``) the action vector of ``action_dim`` entries is
    fed as it is instead of the one-hot code.
    """

    def __init__(self, obs_dim: int, n_actions: int, hidden: int = 256, layers: int = 3, action_dim: int = 0):
        super().__init__(obs_dim, obs_dim + (n_actions or action_dim), obs_dim, hidden, layers)
        self.n_actions = n_actions
        self.folded: FoldedLayers | None = None  # the rollout form, see fold()

    def __getstate__(self) -> dict[str, Any]:
        """Copies and pickles carry the weights, not the folded form: oneDNN's packed tensors are
        opaque (no storage to copy), so a copy folds again."""
        state = dict(super().__getstate__())
        state["folded"], state["refold"] = None, self.folded is not None
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        refold = state.pop("refold", False)
        super().__setstate__(state)
        if refold:
            self.fold()

    def normalised_delta(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """The net's Δo code, computed in the net's own dtype (see :func:`learned`'s ``dtype``)."""
        x = (obs - self.obs_mean) / self.obs_std
        if self.n_actions:
            code = nn.functional.one_hot(action.long(), self.n_actions).to(obs.dtype)
        else:
            code = action.reshape(len(obs), -1).to(obs.dtype)
        net_dtype = self.net[0].weight.dtype
        return self.net(torch.cat([x, code], dim=-1).to(net_dtype)).to(obs.dtype)

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        if self.folded is None:
            return obs + self.normalised_delta(obs, action) * self.delta_std + self.delta_mean
        return self.rollout(obs, action.reshape(len(obs), 1, *action.shape[1:]))[:, 0]

    def rollout(self, start: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """λ steps from ``start`` (B, d) through ``actions`` (B, λ[, A]): (B, λ, d). Folded, they run as
        one autograd node with a hand-written backward for ∂/∂start (adaptation.gradient=full): 2.6
        against 4.9-5.5 ms with autograd through the steps, for λ = 10 and 128 rows. Unfolded
        (while training), step by step."""
        if self.folded is None:
            return stepwise_rollout(self, start, actions)
        if torch.is_grad_enabled() and start.requires_grad:
            return _FoldedRollout.apply(start, actions, self.folded)
        return self.folded.steps(start, actions, keep=False)[0].transpose(0, 1)

    @torch.no_grad()
    def fold(self) -> LearnedForwardModel:
        """Fold the o and Δo normalisation and the one-hot code into the first and last layers: a
        rollout step becomes its matmuls and ReLUs, and at rollout batch sizes each op's overhead
        is a large part of its cost. The folded layers stay in float32 (raw o and Δo's offset
        would lose digits in bfloat16); the hidden ones run in the net's dtype. The folded copy
        does not follow later weight changes: fold once they are final, as :func:`learned` does."""
        linears = [m for m in self.net if isinstance(m, nn.Linear)]
        if len(linears) < 2:
            return self
        d = self.obs_mean.shape[0]
        w, b = linears[0].weight.float(), linears[0].bias.float()
        obs_w = w[:, :d] / self.obs_std
        bias = b - obs_w @ self.obs_mean
        act_w = (bias + w[:, d:].T) if self.n_actions else w[:, d:].T
        last_w = linears[-1].weight.float() * self.delta_std[:, None]
        last_b = linears[-1].bias.float() * self.delta_std + self.delta_mean
        hidden = linears[1:-1]
        bf16 = bool(hidden) and hidden[0].weight.dtype == torch.bfloat16
        packed = bf16 and packed_bf16()  # oneDNN's blocked copies (see kernel_weight)
        self.folded = FoldedLayers(
            discrete=bool(self.n_actions),
            obs_w=obs_w.T.contiguous(),
            act_w=act_w.contiguous(),
            bias=bias,
            hidden_w=[kernel_weight(m.weight, packed) for m in hidden],
            hidden_b=[m.bias.clone() for m in hidden],
            hidden_wt=[kernel_weight(m.weight.T, packed) for m in hidden],
            packed=packed,
            out_w=last_w.T.contiguous(),
            out_b=last_b,
            obs_w_t=obs_w.contiguous(),
            out_w_t=last_w.contiguous(),
        )
        return self


class _FoldedRollout(torch.autograd.Function):
    """A folded model's λ steps as one autograd node, with :func:`folded_steps_backward`."""

    @staticmethod
    def forward(ctx: Any, start: torch.Tensor, actions: torch.Tensor, f: FoldedLayers) -> torch.Tensor:
        out, ctx.saved = f.steps(start.detach(), actions, keep=True)
        ctx.f = f
        return out.transpose(0, 1)

    @staticmethod
    def backward(ctx: Any, grad_out: torch.Tensor) -> tuple[torch.Tensor, None, None]:
        return ctx.f.steps_backward(grad_out.transpose(0, 1).contiguous(), ctx.saved), None, None


@dataclass
class Transitions:
    """Old-encoding experience gathered before the change, grouped by episode for λ-step checks."""

    obs: np.ndarray  # (N, d)
    actions: np.ndarray  # (N,) indices, or (N, A) continuous actions
    next_obs: np.ndarray  # (N, d)
    episode: np.ndarray  # (N,) episode index


def collect_transitions(
    env_id: str, policy: Policy, steps: int, epsilon: float, seed: int, full_state_init: bool
) -> Transitions:
    """Run the source policy (ε-greedy) on the *unperturbed* env, as during original operation."""
    env = make_env(env_id, full_state_init=full_state_init)
    rng = np.random.default_rng(seed)
    env.action_space.seed(seed)
    obs, _ = env.reset(seed=seed)
    rows: list[tuple[np.ndarray, int | np.ndarray, np.ndarray, int]] = []
    episode = 0
    for _ in tqdm(range(steps), desc="forward-model data", unit="step", mininterval=1.0, leave=False):
        if rng.random() < epsilon:
            action = random_action(env.action_space, rng)
        else:
            action = env_action(policy.act(torch.as_tensor(obs[None]))[0])
        next_obs, _, terminated, truncated, _ = env.step(action)
        rows.append((obs, action, next_obs, episode))
        obs = next_obs
        if terminated or truncated:
            obs, _ = env.reset()
            episode += 1
    env.close()
    o, a, n, e = zip(*rows)
    return Transitions(np.array(o), np.array(a), np.array(n), np.array(e))


def split_by_episode(data: Transitions, holdout: float) -> tuple[Transitions, Transitions]:
    """Hold out the last episodes, so λ-step validation windows are unseen trajectories."""
    episodes = int(data.episode.max()) + 1
    if episodes < 2:
        raise ConfigError(
            f"forward_model.transitions={len(data.obs)} gives {episodes} episode; need >= 2 to "
            "hold out validation episodes"
        )
    held = min(episodes - 1, max(1, round(episodes * holdout)))
    train = data.episode < episodes - held
    pick = lambda mask: Transitions(*(x[mask] for x in vars(data).values()))  # noqa: E731
    return pick(train), pick(~train)


# How :func:`fit` trains, in every pre-change model's cache key: a model cached by another recipe
# (before 2026-12-23: a constant rate) is rebuilt, not served under today's settings.
FIT_RECIPE = "adam+cosine"


def fit(
    build: Callable[[], Model],
    tensors: tuple[torch.Tensor, ...],
    loss_fn: Callable[..., torch.Tensor],
    lr: float,
    epochs: int,
    batch_size: int,
    seed: int,
    desc: str,
) -> Model:
    """The pre-change models' one training loop (:data:`FIT_RECIPE`): the model ``build`` makes from
    seed ``seed`` (its initial weights), trained with Adam on ``loss_fn(model, *batch)`` over
    ``epochs`` of seeded random minibatches of ``tensors`` (rows), its rate decayed to 0 on a cosine,
    then frozen. Why the decay: at a constant rate Adam stops on a noisy iterate, and the loop's
    translation inherits that f's bias (the affine map DQN 13's f prefers over the truth: 0.019 at a
    constant rate, 0.007 decayed; benchmarks/README.md, "Session 33")."""
    torch.manual_seed(seed)
    model = build()
    optimiser = torch.optim.Adam(model.parameters(), lr=lr)
    minibatches = epochs * math.ceil(len(tensors[0]) / batch_size)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimiser, max(1, minibatches))
    generator = torch.Generator().manual_seed(seed)
    for _ in tqdm(range(epochs), desc=desc, unit="epoch", leave=False):
        for idx in torch.randperm(len(tensors[0]), generator=generator).split(batch_size):
            loss = loss_fn(model, *(t[idx] for t in tensors))
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
            schedule.step()
    return model.eval().requires_grad_(False)


def train_forward_model(
    data: Transitions,
    n_actions: int,
    hidden: int,
    layers: int,
    lr: float,
    epochs: int,
    batch_size: int,
    seed: int,
) -> LearnedForwardModel:
    """Fit Δo with MSE and Adam on normalised inputs and outputs."""
    obs = torch.as_tensor(data.obs, dtype=torch.float32)
    delta = torch.as_tensor(data.next_obs, dtype=torch.float32) - obs
    d, action_dim = obs.shape[1], 0 if n_actions else int(np.prod(data.actions.shape[1:]))

    def build() -> LearnedForwardModel:
        return LearnedForwardModel(d, n_actions, hidden, layers, action_dim).set_normalisation(obs, delta)

    tensors = (obs, torch.as_tensor(data.actions), delta)
    return fit(build, tensors, delta_mse, lr, epochs, batch_size, seed, "forward model")


def delta_mse(
    model: LearnedForwardModel, obs: torch.Tensor, act: torch.Tensor, delta: torch.Tensor
) -> torch.Tensor:
    """The forward model's loss: MSE of the net's Δo code against the true Δo in the same units."""
    return nn.functional.mse_loss(
        model.normalised_delta(obs, act), (delta - model.delta_mean) / model.delta_std
    )


def lookahead_windows(data: Transitions, lookahead: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """All (start obs, λ actions, λ true next obs) windows that stay inside one episode."""
    n = len(data.obs) - lookahead + 1
    if n <= 0:
        return np.empty((0, data.obs.shape[1])), np.empty((0, lookahead)), np.empty((0,))
    idx = np.arange(n)[:, None] + np.arange(lookahead)[None]
    same = (data.episode[idx] == data.episode[idx[:, :1]]).all(1)
    idx = idx[same]
    return data.obs[idx[:, 0]], data.actions[idx], data.next_obs[idx]


@torch.no_grad()
def rollout(model: ForwardModel, start: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
    """Roll f from ``start`` (B, d) through ``actions`` (B, λ): predictions (B, λ, d)."""
    if hasattr(model, "rollout"):
        return model.rollout(start, actions)
    return stepwise_rollout(model, start, actions)


def stepwise_rollout(model: ForwardModel, start: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
    """λ calls of f, in the caller's grad mode, for models without a fused rollout."""
    preds = []
    obs = start
    for k in range(actions.shape[1]):
        obs = model(obs, actions[:, k])
        preds.append(obs)
    return torch.stack(preds, dim=1)


def rollout_prefix(
    model: ForwardModel, start: torch.Tensor, actions: torch.Tensor, steps: torch.Tensor
) -> torch.Tensor:
    """Each row's first ``steps`` (1..λ) predictions: (B, max steps, d); entries past a row's own
    steps are not to be read (zeros from a step-by-step model, further predictions from a fused one).

    A fused rollout (the oracles', the learned f's) runs every row to the longest horizon; a model
    without one is called step by step on a batch that shrinks as rows finish. Gradients reach
    ``start`` in the caller's grad mode (the fused rollouts have their own backward).
    """
    horizon = int(steps.max())
    if hasattr(model, "rollout"):
        return model.rollout(start, actions[:, :horizon])
    order = torch.argsort(steps, descending=True)
    # rows still rolling before step j (rows are sorted by steps, so they are a prefix): slices, no gathers
    active = (steps[order][None, :] > torch.arange(horizon)[:, None]).sum(1).tolist()
    obs, acts = start[order], actions[order]
    sorted_preds = start.new_zeros(len(start), horizon, start.shape[-1])
    for j in range(horizon):
        obs = sorted_preds[: active[j], j] = model(obs[: active[j]], acts[: active[j], j])
    preds = torch.empty_like(sorted_preds)
    preds[order] = sorted_preds
    return preds


def forward_model_errors(
    model: ForwardModel, data: Transitions, lookahead: int, scale: np.ndarray
) -> dict[str, float]:
    """One-step and λ-step RMSE on held-out data, in normalised old units (divided by ``scale``)."""
    scale_t = torch.as_tensor(scale, dtype=torch.float32)
    start, actions, future = lookahead_windows(data, lookahead)
    if len(start) == 0:
        return {}
    pred = rollout(model, torch.as_tensor(start, dtype=torch.float32), torch.as_tensor(actions))
    err = (pred - torch.as_tensor(future, dtype=torch.float32)) / scale_t
    return {
        "forward_model/one_step_rmse": float(err[:, 0].pow(2).mean().sqrt()),
        "forward_model/lookahead_rmse": float(err[:, -1].pow(2).mean().sqrt()),
    }


INFERENCE_DTYPES = {"float32": torch.float32, "bfloat16": torch.bfloat16}
BF16_UNITS = ("amx_bf16", "avx512_bf16")  # CPU features with bfloat16 matmul instructions


def cpu_capabilities() -> dict[str, Any]:
    """This CPU's features and name as torch reports them."""
    return torch.cpu.get_capabilities()


def bf16_units() -> list[str]:
    """This CPU's bfloat16 matmul features: where ``forward_model.dtype=auto`` picks bfloat16."""
    capabilities = cpu_capabilities()
    return [unit for unit in BF16_UNITS if capabilities.get(unit)]


def inference_dtype(dtype: str) -> torch.dtype:
    """``forward_model.dtype`` as a torch dtype. ``auto`` is bfloat16 only on a CPU with bfloat16
    instructions (AMX or AVX512-BF16): without them oneDNN emulates it, and a 128×256 by 256×256
    matmul took 1.08 ms against 0.18 ms in float32 on an AVX-512 Xeon that has neither."""
    if dtype == "auto":
        return torch.bfloat16 if bf16_units() else torch.float32
    if dtype not in INFERENCE_DTYPES:
        allowed = ["auto", *sorted(INFERENCE_DTYPES)]
        raise ConfigError(f"forward_model.dtype={dtype!r} is invalid: allowed: {allowed}")
    return INFERENCE_DTYPES[dtype]


def learned(
    env_id: str,
    policy: Policy,
    policy_key: dict,
    cache_dir: str,
    transitions: int = 50_000,
    epsilon: float = 0.3,
    full_state_init: bool = True,
    holdout: float = 0.1,
    hidden: int = 256,
    layers: int = 3,
    lr: float = 1e-3,
    epochs: int = 30,
    batch_size: int = 256,
    seed: int = 0,
    dtype: str = "float32",
) -> LearnedForwardModel:
    """The cached learned forward model for this exact configuration, trained on first use (in
    float32) and folded for rollouts; ``dtype`` is the precision its hidden layers then run in
    (bfloat16 on a CPU with AMX: the robust loop 1.5x faster, the DQN π's model's λ = 10 error
    0.0276 -> 0.0278 on a run's validation transitions; ``auto``: see :func:`inference_dtype`)."""
    settings = {k: v for k, v in locals().items() if k not in ("policy", "policy_key", "cache_dir", "dtype")}
    net_dtype = inference_dtype(dtype)  # before training: a bad value fails at once

    def train(split: Transitions, _: Transitions) -> tuple[nn.Module, dict[str, Any]]:
        model = train_forward_model(split, policy.n_actions, hidden, layers, lr, epochs, batch_size, seed)
        return model, {"action_dim": 0 if policy.n_actions else int(np.prod(split.actions.shape[1:]))}

    blob, path = pretrained("forward_model", settings, policy, policy_key, cache_dir, train)
    env = make_env(env_id)
    want = (env.observation_space.shape[0], 0 if policy.n_actions else int(np.prod(env.action_space.shape)))
    found = (blob["obs_dim"], blob.get("action_dim", 0))
    model = LearnedForwardModel(want[0], policy.n_actions, hidden, layers, want[1])
    load_cached_weights(model, blob["state_dict"], found, want, path, cache_dir, env_id)
    model.net.to(net_dtype)
    return model.eval().requires_grad_(False).fold()


def pretrained(
    kind: str,
    settings: dict[str, Any],
    policy: Policy,
    policy_key: dict,
    cache_dir: str,
    train: Callable[[Transitions, Transitions], tuple[nn.Module, dict[str, Any]]],
) -> tuple[dict[str, Any], Path]:
    """The cached blob of a pre-change model for these exact ``settings`` (the arguments of
    :func:`learned` or ``learned_inverse_model``) and its path, built on first use: ``train`` of the
    training and held-out episodes of ε-greedy source-policy transitions gives the model and extras."""
    s = settings

    def build(path: Path) -> None:
        data = collect_transitions(
            s["env_id"], policy, s["transitions"], s["epsilon"], s["seed"], s["full_state_init"]
        )
        model, extras = train(*split_by_episode(data, s["holdout"]))
        torch.save({"state_dict": model.state_dict(), "obs_dim": data.obs.shape[1], **extras}, path)

    key = {**settings, "policy": policy_key, "recipe": FIT_RECIPE}
    path = cached_artifact(cache_dir, kind, key, "model.pt", build)
    return torch.load(path, weights_only=True), path


def load_cached_weights(
    model: nn.Module, state_dict: dict, found: tuple, want: tuple, path: Path, cache_dir: str, env_id: str
) -> None:
    """Load a cached model's weights, or say in one line that the cache entry does not fit the env."""
    try:
        if found != want:
            raise RuntimeError(f"dims {found}, the env has {want}")
        model.load_state_dict(state_dict)
    except RuntimeError as exc:
        raise ConfigError(
            f"cache_dir={cache_dir!r} holds a {path.parent.parent.name} that does not fit env.id={env_id!r} "
            f"({str(exc).splitlines()[0]}): delete {path.parent} to rebuild it"
        ) from None
