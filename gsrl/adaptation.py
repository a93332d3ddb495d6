"""The GSRL loop (section 4, appendix A): learn μ from forward-model targets, never from ground truth.

Every real step t: translate o⁺_t with the acting member, act a_t = π(μ(o⁺_t)) (ε-greedy), observe
o⁺_{t+1}. A *window* (o⁺_s, a_s..a_{s+λ-1}, o⁺_{s+1}..o⁺_{s+λ}) is stored once its λ steps are known
(or the episode ends, with the remaining steps masked: targets never cross an episode boundary).
Targets ô_{s+k} = f^k(μ̄(o⁺_s), a_s..a_{s+k-1}) come from one batched rollout of the forward model from
the target translator μ̄ (``gradient: semi``, the paper's), or from μ itself with the gradient flowing
back through the rollout (``gradient: full``, the robust default); μ is trained so that
μ(o⁺_{s+k}) ≈ ô_{s+k} (Huber), plus β × the decoder's reconstruction of o⁺_{s+k} (equation 9).
The loop only ever sees o⁺, its own actions and the forward model: no reward, no hidden state, no
old observation.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from gsrl.dynamics import ForwardModel, rollout, rollout_prefix
from gsrl.optim import FusedAdam
from gsrl.policies import Policy, action_layout, epsilon_greedy
from gsrl.translator import PopulationMLP, Translator


class Diverged(RuntimeError):
    """A loss or translation became non-finite; the run stops and its summary says so."""


@dataclass
class AdaptationSettings:
    """The loop's knobs; see ``conf/adaptation/*.yaml`` for the shipped presets and why."""

    population: int = 1
    hidden: int = 128
    lr: float = 1e-3
    lr_final: float | None = None  # if set, lr decays linearly to this value over lr_decay_steps
    lr_decay_steps: int = 10_000  # env steps (the robust preset ties it to the run's budget)
    batch_size: int = 64
    buffer_size: int = 10_000
    learning_starts: int = 200
    train_freq: int = 1  # env steps between flushes+updates (windows are batched per flush)
    gradient_steps: int = 1
    horizon_power: float = 0.0  # k of a sampled target pair has density ∝ k^p (0: uniform, the paper)
    pairs_per_window: int = 1  # target pairs drawn from each sampled window (they share one rollout)
    epsilon: float = 0.02
    explore_hold: int = 1  # env steps a random exploratory action is held (1: plain ε-greedy)
    targets: str = "recompute"  # recompute at sampling time | stored at insertion (paper)
    refresh_per_update: int = 0  # with stored targets: recompute this many sampled windows' targets
    target_network: str = "polyak"  # polyak | hard | off
    gradient: str = "semi"  # semi: targets are constants (paper) | full: also through f^k(μ(o⁺_s))
    tau: float = 0.01
    target_update_every: int = 500  # env steps between hard copies
    normalise_input: bool = True
    huber_delta: float = 1.0
    selection_ema: float = 0.02  # weight of the newest loss in each member's running loss
    scale_free_selection: bool = False  # score = translation loss / spread of the translations
    # Train on that score too, so that shrinking μ toward a point gains nothing: true | false | auto
    # (on with an exact forward model, the oracle; with a learned f it inflated μ: README).
    scale_free_loss: bool | str = False
    selection_margin: float = 0.1  # switch acting member only if the new one is this much better
    reinit_ratio: float = 0.0  # restart members whose running loss > ratio × the best (0: never)
    reinit_patience: int = 1000  # updates a member gets after a (re)start before it can be restarted
    # π acts through a Polyak average of μ at this rate per update (0: through μ itself) | auto:
    # LEARNED_F_ACTING_AVERAGE with a learned f, whose errors make μ's fit jitter; 0 with an exact one.
    acting_average: float | str = 0.0


LEARNED_F_ACTING_AVERAGE = 0.005  # acting_average=auto with a learned f (README, "Robust recovery")


class WindowBuffer:
    """Ring buffer of λ-step windows (with optional stored targets), preallocated numpy arrays."""

    def __init__(
        self,
        capacity: int,
        lookahead: int,
        new_dim: int,
        old_dim: int,
        members: int,
        store_targets: bool,
        action_shape: tuple[int, ...] = (),
        action_dtype: type = np.int64,
    ):
        self.capacity, self.size, self.pos = capacity, 0, 0
        self.start = np.zeros((capacity, new_dim), np.float32)
        self.actions = np.zeros((capacity, lookahead, *action_shape), action_dtype)
        self.future = np.zeros((capacity, lookahead, new_dim), np.float32)
        self.length = np.zeros(capacity, np.int64)  # real steps in the window (1..λ)
        self.targets = (
            np.zeros((capacity, members, lookahead, old_dim), np.float32) if store_targets else None
        )

    def add(
        self,
        start: np.ndarray,
        actions: np.ndarray,
        future: np.ndarray,
        length: np.ndarray,
        targets: np.ndarray | None,
    ) -> None:
        """Store a batch of windows; steps beyond each window's ``length`` are padding."""
        idx = (self.pos + np.arange(len(start))) % self.capacity
        self.start[idx], self.actions[idx], self.future[idx] = start, actions, future
        self.length[idx] = length
        if self.targets is not None:
            self.targets[idx] = targets
        self.pos = int((self.pos + len(start)) % self.capacity)
        self.size = min(self.size + len(start), self.capacity)

    def sample(
        self, rng: np.random.Generator, batch: int, horizon_power: float = 0.0, per_window: int = 1
    ) -> tuple[np.ndarray, np.ndarray]:
        """Windows (W,) and k (W, m) inside each: uniform k is the paper's replay of target pairs;
        ``horizon_power`` p > 0 draws k with density ∝ k^p, favouring the far targets. ``per_window``
        m > 1 draws m pairs from each of ⌈batch / m⌉ windows, whose targets share one rollout."""
        idx = rng.integers(0, self.size, -(-batch // per_window))
        u = rng.random((len(idx), per_window)) ** (1.0 / (1.0 + horizon_power))
        k = (u * self.length[idx, None]).astype(np.int64)
        return idx, k


def repeat_rows(actions: np.ndarray, members: int) -> torch.Tensor:
    """One copy of the action rows per member (discrete (B, λ) or continuous (B, λ, A))."""
    return torch.from_numpy(np.tile(actions, (members,) + (1,) * (actions.ndim - 1)))


def pair_columns(k: np.ndarray, horizon: int) -> torch.Tensor:
    """Each sampled pair's column in the windows' rollouts flattened to (P, W · horizon, d), for
    windows' k (W, m): pairs in window order, then in draw order."""
    return torch.from_numpy((np.arange(len(k))[:, None] * horizon + k).reshape(-1))


def scale_free_score(
    per_dim: torch.Tensor, translations: torch.Tensor, rec: torch.Tensor, beta: float
) -> torch.Tensor:
    """Members' selection score: translation loss per dimension over the spread of the member's own
    translations, plus β × reconstruction. A translator that shrinks its outputs toward a fixed point
    of f looks consistent under the raw loss; this score does not reward the shrinking."""
    spread = translations.var(1).clamp_min(1e-6)  # (P, d) over the batch
    return (per_dim / spread).mean(1) + beta * rec


class GSRL:
    """One adaptation run: env interaction, window bookkeeping, target generation, updates."""

    def __init__(
        self,
        env: gym.Env,
        policy: Policy,
        forward_model: ForwardModel,
        translator: Translator,
        settings: AdaptationSettings,
        lookahead: int,
        beta: float,
        seed: int,
    ):
        self.env, self.policy, self.forward_model = env, policy, forward_model
        self.translator, self.s = translator, settings
        self.lookahead, self.beta = lookahead, beta
        self.rng = np.random.default_rng(seed)
        exact = getattr(forward_model, "exact", False)  # the oracles' true dynamics say so
        self.scale_free_loss = exact if settings.scale_free_loss == "auto" else bool(settings.scale_free_loss)
        auto_average = 0.0 if exact else LEARNED_F_ACTING_AVERAGE
        self.acting_rate = (
            auto_average if settings.acting_average == "auto" else float(settings.acting_average)
        )
        env.action_space.seed(seed)
        members = translator.members
        self.target_mu: PopulationMLP = (
            translator.mu if settings.target_network == "off" else copy.deepcopy(translator.mu)
        )
        if settings.target_network != "off":
            self.target_mu.requires_grad_(False)
        self.acting_mu: PopulationMLP = translator.mu
        if self.acting_rate > 0:  # smooths the last updates' jitter out of what π reads
            self.acting_mu = copy.deepcopy(translator.mu).requires_grad_(False)
        # The fused CPU kernel: one call for all parameters, ~3x cheaper than the foreach default here.
        self.optimiser = FusedAdam(translator.parameters(), lr=settings.lr)
        old_dim = translator.centre.shape[0]
        new_dim = env.observation_space.shape[0]
        self.buffer = WindowBuffer(
            settings.buffer_size,
            lookahead,
            new_dim,
            old_dim,
            members,
            settings.targets == "stored",
            *action_layout(env.action_space),
        )
        self.pending: list[tuple[np.ndarray, np.ndarray, np.ndarray, int]] = []
        self.running_loss = torch.full((members,), float("inf"))
        self.member_age = torch.zeros(members, dtype=torch.long)
        self.restarts = 0
        self.explore_action, self.explore_left = 0, 0
        self.selected = 0
        self.env_steps = self.episodes = self.updates = 0
        self.last_losses: dict[str, float] = {}
        obs, _ = env.reset(seed=seed)
        self._new_episode(obs)

    # ---------------------------------------------------------------- interaction
    def _new_episode(self, obs: np.ndarray) -> None:
        self.traj_obs: list[np.ndarray] = [obs]
        self.traj_act: list[int | np.ndarray] = []

    def act(self, obs: np.ndarray) -> int | np.ndarray:
        """a_t = π(μ(o⁺_t)) with the acting member, ε-greedy; a random action may be held a while.

        Held actions push the state further off the closed loop's own flow, along which a μ shifted in
        time is nearly as consistent as the true one (on MountainCar it did not help:
        benchmarks/README.md)."""
        if self.explore_left > 0:
            self.explore_left -= 1
            return self.explore_action
        translated = partial(self.translate, torch.from_numpy(obs[None]), self.selected)
        action, explored = epsilon_greedy(
            self.env.action_space, self.rng, self.s.epsilon, self.policy, translated
        )
        if explored:
            self.explore_action, self.explore_left = action, self.s.explore_hold - 1
        return action

    def translate(self, obs_plus: torch.Tensor, member: int) -> torch.Tensor:
        """One member's μ(o⁺) as π reads it, in acting and evaluation: through μ's acting copy."""
        return self.translator.translate(obs_plus, member, self.acting_mu)

    def step(self) -> None:
        """One real env step, the windows it completes, and the scheduled updates."""
        action = self.act(self.traj_obs[-1])
        obs, _, terminated, truncated, _ = self.env.step(action)
        self.traj_obs.append(obs)
        self.traj_act.append(action)
        self.env_steps += 1
        t = len(self.traj_act)
        if t >= self.lookahead:
            self._complete_window(t - self.lookahead, t)
        if terminated or truncated:
            for s in range(max(0, t - self.lookahead + 1), t):
                self._complete_window(s, t)
            self.episodes += 1
            obs, _ = self.env.reset()
            self._new_episode(obs)
        if self.s.target_network == "hard" and self.env_steps % self.s.target_update_every == 0:
            self.target_mu.load_state_dict(self.translator.mu.state_dict())
        if self.env_steps % self.s.train_freq == 0:
            self.flush()
            if self.buffer.size >= self.s.learning_starts:
                for _ in range(self.s.gradient_steps):
                    self.update()

    def _complete_window(self, s: int, end: int) -> None:
        """Queue the window from start s whose real steps end at ``end`` (never past an episode)."""
        future = np.stack(self.traj_obs[s + 1 : end + 1])
        self.pending.append((self.traj_obs[s], np.asarray(self.traj_act[s:end]), future, end - s))

    def flush(self) -> None:
        """Move queued windows into the buffer: one norm update and one batched target rollout."""
        if not self.pending:
            return
        n, lam = len(self.pending), self.lookahead
        new_dim = self.pending[0][0].shape[0]
        start = np.stack([w[0] for w in self.pending])
        actions = np.zeros((n, *self.buffer.actions.shape[1:]), self.buffer.actions.dtype)
        future = np.zeros((n, lam, new_dim), np.float32)
        length = np.array([w[3] for w in self.pending])
        for i, (_, a, f, k) in enumerate(self.pending):
            actions[i, :k], future[i, :k] = a, f
        self.pending = []
        self.translator.input_norm.update(torch.from_numpy(start))
        targets = None
        if self.buffer.targets is not None:
            targets = self.targets(torch.from_numpy(start), torch.from_numpy(actions))
            targets = targets.transpose(0, 1).numpy()
        self.buffer.add(start, actions, future, length, targets)

    # ---------------------------------------------------------------- learning
    @torch.no_grad()
    def targets(self, start: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """ô for every member: f^k(μ̄(o⁺_s), a_s..), k = 1..λ, normalised old units (P, B, λ, d)."""
        tr = self.translator
        members, batch = tr.members, start.shape[0]
        x0 = tr.to_old(self.target_mu(tr.standardise(start)))
        rows = repeat_rows(actions.numpy(), members)
        future = rollout(self.forward_model, x0.reshape(members * batch, -1), rows)
        return tr.to_normalised(future).reshape(members, batch, actions.shape[1], -1)

    @torch.no_grad()
    def start_translations(self, start: np.ndarray) -> torch.Tensor:
        """μ̄(o⁺_s) of windows' starts in old units, (P, W, d): the targets' starts when they are constants."""
        tr = self.translator
        return tr.to_old(self.target_mu(tr.standardise(torch.from_numpy(start))))

    def rollouts(self, x0: torch.Tensor, actions: np.ndarray, k: np.ndarray) -> torch.Tensor:
        """f's predictions from the start translations x0 (P, W, d) in old units through the windows'
        actions (W, λ, ...), each window once, to the largest of its k (W, m): (P, W, max k + 1, d)
        in old units. Differentiable w.r.t. x0 in the caller's grad mode."""
        members, windows = x0.shape[:2]
        return rollout_prefix(
            self.forward_model,
            x0.reshape(members * windows, -1),
            repeat_rows(actions, members),
            torch.from_numpy(np.tile(k.max(1) + 1, members)),
        ).reshape(members, windows, -1, x0.shape[-1])

    def pair_targets(self, x0: torch.Tensor, actions: np.ndarray, k: np.ndarray) -> torch.Tensor:
        """ô_{s+k+1} for sampled pairs only, every member: (P, W·m, d) in normalised old units, from the
        start translations x0 (P, W, d) (see :meth:`rollouts`)."""
        return self.gather_targets(self.rollouts(x0, actions, k), k)

    def gather_targets(self, preds: torch.Tensor, k: np.ndarray) -> torch.Tensor:
        """The sampled pairs' predictions out of the windows' rollouts (P, W, horizon, d), in
        normalised old units: (P, W·m, d)."""
        flat = preds.flatten(1, 2)[:, pair_columns(k, preds.shape[2])]
        return self.translator.to_normalised(flat)

    def update(self) -> None:
        """One gradient step of equation 9 on sampled target pairs, all members at once."""
        buf, tr = self.buffer, self.translator
        idx, k = buf.sample(self.rng, self.s.batch_size, self.s.horizon_power, self.s.pairs_per_window)
        per_dim, rec, y = self.loss_and_gradients(idx, k)
        trans = per_dim.mean(1)
        total = trans + self.beta * rec  # (P,)
        if not torch.isfinite(total).all():
            raise Diverged(f"non-finite loss at env step {self.env_steps}: {total.tolist()}")
        if self.s.lr_final is not None:
            progress = min(1.0, self.env_steps / self.s.lr_decay_steps)
            self.optimiser.param_groups[0]["lr"] = self.s.lr + (self.s.lr_final - self.s.lr) * progress
        self.optimiser.step()
        self.updates += 1
        if self.s.target_network == "polyak":
            self._follow(self.target_mu, self.s.tau)
        if self.acting_mu is not tr.mu:
            self._follow(self.acting_mu, self.acting_rate)
        if self.s.scale_free_selection:
            total = scale_free_score(per_dim, y.transpose(1, 2), rec, self.beta)
        self._select(total)
        self.last_losses = {
            "loss/translation": float(trans[self.selected]),
            "loss/reconstruction": float(rec[self.selected]),
            "loss/total": float(total[self.selected]),
        }

    @torch.no_grad()
    def _follow(self, copy_mu: PopulationMLP, tau: float) -> None:
        """Move a copy of μ (target, acting) a fraction tau toward the online weights."""
        torch._foreach_lerp_(list(copy_mu.parameters()), list(self.translator.mu.parameters()), tau)

    @torch.no_grad()
    def loss_and_gradients(self, idx: np.ndarray, k: np.ndarray) -> tuple[torch.Tensor, ...]:
        """Equation 9 on the pairs (windows ``idx``, their ``k``) for every member, with its gradient
        set on the translator's ``.grad``: the translation loss per dimension (P, d), the
        reconstruction loss (P,) and the translations μ(o⁺_{s+k+1}) (P, d, B).

        The gradient is written out; autograd is used only through the forward model's rollout. With
        ``gradient: full`` and no target network, the starts o⁺_s go through μ's forward with the pairs,
        and the targets' gradient flows back through the rollout into μ(o⁺_s): the consistency
        residual is minimised from both ends instead of chasing a fixed target."""
        buf, tr, s = self.buffer, self.translator, self.s
        pair_idx, pair_k = idx.repeat(k.shape[1]), k.reshape(-1)  # one row per (window, k) pair
        obs_plus = torch.from_numpy(buf.future[pair_idx, pair_k])  # (B, d⁺): o⁺_{s+k+1}
        attached = buf.targets is None and s.gradient == "full" and s.target_network == "off"
        rows = torch.cat([torch.from_numpy(buf.start[idx]), obs_plus]) if attached else obs_plus
        columns = tr.standardise(rows).T.contiguous()  # (d⁺, [W +] B); contiguous: 1.7x faster backward
        y_all, hidden = tr.mu.forward_columns(columns)
        starts = len(idx) if attached else 0
        y, obs_columns = y_all[:, :, starts:].contiguous(), columns[:, starts:]  # y: the decoder's input
        if attached:  # autograd only through the rollout; its gather and normalisation are written out
            x0 = tr.to_old(y_all[:, :, :starts].transpose(1, 2)).requires_grad_()
            with torch.enable_grad():
                preds = self.rollouts(x0, buf.actions[idx], k)
            target = self.gather_targets(preds.detach(), k)
        elif buf.targets is None:
            target = self.pair_targets(self.start_translations(buf.start[idx]), buf.actions[idx], k)
        else:
            self._refresh(idx[: s.refresh_per_update])
            target = torch.from_numpy(buf.targets[pair_idx, :, pair_k]).transpose(0, 1)  # (P, B, d)
        target_columns = target.transpose(1, 2)  # (P, d, B)
        delta = s.huber_delta
        per_dim = nn.functional.huber_loss(y, target_columns, delta=delta, reduction="none").mean(2)
        grad_y = (y - target_columns).clamp(-delta, delta) / y[0].numel()
        grad_target_y = grad_y  # ∂loss/∂y through the residual alone: minus the target's gradient
        if self.scale_free_loss:
            grad_target_y, grad_y = self.scale_free_gradients(y, per_dim, grad_y)
        recon, hidden_decoder = tr.mu_inv.forward_columns(y)
        rec = nn.functional.huber_loss(recon, obs_columns.expand_as(recon), delta=delta, reduction="none")
        grad_recon = (recon - obs_columns).clamp(-delta, delta) * (self.beta / recon[0].numel())
        grad_mu = grad_y + tr.mu_inv.backward_columns(y, hidden_decoder, grad_recon, input_grad=True)
        if attached:
            grad_target = -grad_target_y.transpose(1, 2) / tr.half_range  # gather backward: sums repeats
            grad_preds = torch.zeros_like(preds).flatten(1, 2)
            grad_preds.index_add_(1, pair_columns(k, preds.shape[2]), grad_target)
            (grad_x0,) = torch.autograd.grad(preds, x0, grad_preds.view_as(preds))
            grad_mu = torch.cat([(grad_x0 * tr.half_range).transpose(1, 2), grad_mu], 2)
        tr.mu.backward_columns(columns, hidden, grad_mu)
        return per_dim, rec.mean((1, 2)), y

    @staticmethod
    def scale_free_gradients(
        y: torch.Tensor, per_dim: torch.Tensor, grad_y: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The translation loss divided per dimension by the spread of the member's own translations
        y (P, d, B) (:func:`scale_free_score`'s first term), differentiated: the residual's part
        (P, d, B), which the target's gradient mirrors, and the whole gradient w.r.t. y, which adds the
        spread's part. Near the valley floor MountainCar is nearly linear, so f(α·x) ≈ α·f(x) and the
        raw loss falls as μ shrinks toward the floor: the selected member's gain drifted from 0.93 to
        0.3 in 3,000 steps. Divided by the spread, the loss no longer pays for that shrinking."""
        var = y.var(2, keepdim=True)
        spread = var.clamp_min(1e-6)
        residual_part = grad_y / spread
        d, n = y.shape[1], y.shape[2]
        through_spread = (per_dim.unsqueeze(2) / spread.square() / d) * (var > 1e-6)
        grad = residual_part - through_spread * 2 * (y - y.mean(2, keepdim=True)) / (n - 1)
        return residual_part, grad

    def _refresh(self, idx: np.ndarray) -> None:
        """Recompute stored targets of these windows with the current target translator."""
        if len(idx):
            buf = self.buffer
            fresh = self.targets(torch.from_numpy(buf.start[idx]), torch.from_numpy(buf.actions[idx]))
            buf.targets[idx] = fresh.transpose(0, 1).numpy()

    def _select(self, total: torch.Tensor) -> None:
        """Act with the member whose running self-supervised loss is lowest (with hysteresis)."""
        a = self.s.selection_ema
        fresh = torch.isinf(self.running_loss)
        self.running_loss = torch.where(fresh, total, (1 - a) * self.running_loss + a * total)
        self.member_age += 1
        best = int(torch.argmin(self.running_loss))
        if self.running_loss[best] < (1 - self.s.selection_margin) * self.running_loss[self.selected]:
            self.selected = best
        if self.s.reinit_ratio > 0:
            self._restart_stuck()

    def _restart_stuck(self) -> None:
        """Give members stuck far above the best loss a fresh start (judged by own losses only)."""
        best = self.running_loss.min()
        stuck = (self.running_loss > self.s.reinit_ratio * best) & (self.member_age >= self.s.reinit_patience)
        stuck[self.selected] = False
        if not stuck.any():
            return
        tr = self.translator
        tr.mu.reset_members(stuck)
        tr.mu_inv.reset_members(stuck)
        with torch.no_grad():
            for copy_mu in [m for m in (self.target_mu, self.acting_mu) if m is not tr.mu]:  # copies only
                for shadow, online in zip(copy_mu.parameters(), tr.mu.parameters()):
                    shadow[stuck] = online[stuck]
        for p in tr.parameters():
            state = self.optimiser.state.get(p, {})
            for key in ("exp_avg", "exp_avg_sq"):
                if key in state:
                    state[key][stuck] = 0.0
        self.running_loss[stuck] = float("inf")
        self.member_age[stuck] = 0
        self.restarts += int(stuck.sum())

    # ---------------------------------------------------------------- checkpoints
    COUNTERS = (
        "restarts",
        "selected",
        "env_steps",
        "episodes",
        "updates",
        "last_losses",
        "explore_action",
        "explore_left",
    )

    def state_dict(self) -> dict[str, Any]:
        """A snapshot of everything the loop carries between env steps except the env (gsrl.checkpoint)."""
        return copy.deepcopy(
            {
                "translator": self.translator.state_dict(),
                "target_mu": self.target_mu.state_dict(),
                "acting_mu": self.acting_mu.state_dict(),
                "optimiser": self.optimiser.state_dict(),
                "buffer": vars(self.buffer),
                "pending": self.pending,
                "trajectory": (self.traj_obs, self.traj_act),
                "rng": self.rng.bit_generator.state,
                "running_loss": self.running_loss,
                "member_age": self.member_age,
                **{name: getattr(self, name) for name in self.COUNTERS},
            }
        )

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Continue from :meth:`state_dict` in a loop built from the same config."""
        state = copy.deepcopy(state)
        self.translator.load_state_dict(state["translator"])
        self.target_mu.load_state_dict(state["target_mu"])
        self.acting_mu.load_state_dict(state["acting_mu"])
        self.optimiser.load_state_dict(state["optimiser"])
        for key, value in state["buffer"].items():  # arrays in place: views of them stay valid
            if isinstance(getattr(self.buffer, key), np.ndarray):
                getattr(self.buffer, key)[...] = value
            else:
                setattr(self.buffer, key, value)
        self.pending = state["pending"]
        self.traj_obs, self.traj_act = state["trajectory"]
        self.rng.bit_generator.state = state["rng"]
        self.running_loss, self.member_age = state["running_loss"], state["member_age"]
        for name in self.COUNTERS:
            setattr(self, name, state[name])


class TranslatorRun:
    """What the pipeline drives of a method that trains a translator in a loop (``self.agent``)."""

    artifact = ("translator.pt", "translator")  # the saved model's file name and its W&B artifact name
    agent: GSRL
    translator: Translator

    @property
    def env_steps(self) -> int:
        return self.agent.env_steps

    @property
    def episodes(self) -> int:
        return self.agent.episodes

    def train(self, steps: int, after_step: Callable[[], None]) -> None:
        while self.agent.env_steps < steps:
            self.agent.step()
            after_step()

    def save(self, path: Path) -> None:
        torch.save(self.translator.state_dict(), path)
