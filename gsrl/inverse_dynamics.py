"""The paper's alternative (appendix B, ``method=inverse_dynamics``): learn μ through an inverse model.

An inverse dynamics model f⁻¹(o_t, o_{t+1}) ≈ a_t is trained on old-encoding transitions from before
the change. After the change the agent acts with a_t = π(μ(o⁺_t)) (ε-greedy) and μ is trained so that
f⁻¹(μ(o⁺_t), μ(o⁺_{t+1})) predicts the action it really took (cross-entropy), plus β × the decoder's
reconstruction of o⁺_t and o⁺_{t+1} (Huber, as in equation 9). Like GSRL, the loop never sees a
reward, a hidden state or an old observation. The paper reports it unstable: μ's early translations
are impossible transitions on which f⁻¹ is biased, and there is no lookahead to trade variance
for bias.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from omegaconf import DictConfig
from torch import nn

from gsrl.adaptation import Diverged
from gsrl.dynamics import TransitionMLP, Transitions, fit, load_cached_weights, pretrained
from gsrl.envs import make_env, training_env
from gsrl.errors import ConfigError
from gsrl.evaluation import Actor, Evaluator
from gsrl.policies import Policy, epsilon_greedy
from gsrl.runner import TranslatorRun, Undeclared
from gsrl.settings import AdaptationSettings, settings_from
from gsrl.source import policy_key
from gsrl.specs import EnvSpec
from gsrl.translator import Translator, translator_for


class InverseDynamicsModel(TransitionMLP):
    """f⁻¹: [o_t, o_{t+1} - o_t] (standardised) -> action logits, an MLP of ReLU layers."""

    def __init__(self, obs_dim: int, n_actions: int, hidden: int = 256, layers: int = 3):
        super().__init__(obs_dim, 2 * obs_dim, n_actions, hidden, layers)

    def forward(self, obs: torch.Tensor, next_obs: torch.Tensor) -> torch.Tensor:
        x = (obs - self.obs_mean) / self.obs_std
        dx = (next_obs - obs - self.delta_mean) / self.delta_std
        return self.net(torch.cat([x, dx], dim=-1))


def train_inverse_model(
    data: Transitions,
    n_actions: int,
    hidden: int,
    layers: int,
    lr: float,
    epochs: int,
    batch_size: int,
    seed: int,
) -> InverseDynamicsModel:
    """Fit the taken actions with cross-entropy and Adam."""
    obs = torch.as_tensor(data.obs, dtype=torch.float32)
    nxt = torch.as_tensor(data.next_obs, dtype=torch.float32)

    def build() -> InverseDynamicsModel:
        return InverseDynamicsModel(obs.shape[1], n_actions, hidden, layers).set_normalisation(obs, nxt - obs)

    tensors = (obs, nxt, torch.as_tensor(data.actions).long())
    return fit(build, tensors, action_cross_entropy, lr, epochs, batch_size, seed, "inverse model")


def action_cross_entropy(
    model: InverseDynamicsModel, obs: torch.Tensor, nxt: torch.Tensor, act: torch.Tensor
) -> torch.Tensor:
    """The inverse model's loss: cross-entropy of its logits for (o_t, o_{t+1}) on the taken action."""
    return nn.functional.cross_entropy(model(obs, nxt), act)


@torch.no_grad()
def inverse_model_accuracy(model: InverseDynamicsModel, data: Transitions) -> float:
    """Fraction of transitions whose taken action f⁻¹ recovers (held-out data)."""
    obs = torch.as_tensor(data.obs, dtype=torch.float32)
    nxt = torch.as_tensor(data.next_obs, dtype=torch.float32)
    return float((model(obs, nxt).argmax(-1).numpy() == data.actions).mean())


def learned_inverse_model(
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
) -> tuple[InverseDynamicsModel, float]:
    """The cached inverse model for this exact configuration (trained on first use) and its held-out
    accuracy; the data are the learned forward model's: ε-greedy source-policy transitions."""
    settings = {k: v for k, v in locals().items() if k not in ("policy", "policy_key", "cache_dir")}

    def train(split: Transitions, held: Transitions) -> tuple[nn.Module, dict[str, Any]]:
        model = train_inverse_model(split, policy.n_actions, hidden, layers, lr, epochs, batch_size, seed)
        return model, {"accuracy": inverse_model_accuracy(model, held)}

    blob, path = pretrained("inverse_model", settings, policy, policy_key, cache_dir, train)
    want = (make_env(env_id).observation_space.shape[0],)
    model = InverseDynamicsModel(want[0], policy.n_actions, hidden, layers)
    load_cached_weights(model, blob["state_dict"], (blob["obs_dim"],), want, path, cache_dir, env_id)
    return model.eval().requires_grad_(False), float(blob["accuracy"])


class TransitionBuffer:
    """Ring buffer of real transitions (o⁺_t, a_t, o⁺_{t+1}) in the new encoding."""

    def __init__(self, capacity: int, new_dim: int):
        self.capacity, self.size, self.pos = capacity, 0, 0
        self.obs = np.zeros((capacity, new_dim), np.float32)
        self.actions = np.zeros(capacity, np.int64)
        self.next_obs = np.zeros((capacity, new_dim), np.float32)

    def add(self, obs: np.ndarray, action: int, next_obs: np.ndarray) -> None:
        self.obs[self.pos], self.actions[self.pos], self.next_obs[self.pos] = obs, action, next_obs
        self.pos = (self.pos + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)


class InverseDynamicsAdaptation:
    """One adaptation run of appendix B: interaction, transition buffer, action-matching updates."""

    def __init__(
        self,
        env: gym.Env,
        policy: Policy,
        inverse_model: InverseDynamicsModel,
        translator: Translator,
        settings: AdaptationSettings,
        epsilon: float,
        beta: float,
        seed: int,
    ):
        self.env, self.policy, self.inverse_model, self.translator = env, policy, inverse_model, translator
        self.s, self.epsilon, self.beta = settings, epsilon, beta
        self.rng = np.random.default_rng(seed)
        env.action_space.seed(seed)
        self.optimiser = torch.optim.Adam(translator.parameters(), lr=settings.lr)
        self.buffer = TransitionBuffer(settings.buffer_size, env.observation_space.shape[0])
        self.env_steps = self.episodes = 0
        self.last_losses: dict[str, float] = {}
        self.obs, _ = env.reset(seed=seed)

    def act(self, obs: np.ndarray) -> int:
        """a_t = π(μ(o⁺_t)), ε-greedy: the actions are the labels, so they must vary."""
        translated = partial(self.translator.translate, torch.from_numpy(obs[None]), 0)
        return int(epsilon_greedy(self.env.action_space, self.rng, self.epsilon, self.policy, translated)[0])

    def step(self) -> None:
        """One real env step, stored, and one update once the buffer holds learning_starts steps."""
        # o⁺ statistics over every observation acted on (each episode's first too), as GSRL's windows
        kept = torch.from_numpy(self.buffer.obs[: self.buffer.size])
        self.translator.observe(torch.from_numpy(self.obs[None]), kept)
        action = self.act(self.obs)
        next_obs, _, terminated, truncated, _ = self.env.step(action)
        self.buffer.add(self.obs, action, next_obs)
        self.env_steps += 1
        self.obs = next_obs
        if terminated or truncated:
            self.episodes += 1
            self.obs, _ = self.env.reset()
        if self.buffer.size >= self.s.learning_starts:
            self.update()

    def update(self) -> None:
        """One gradient step: cross-entropy of f⁻¹(μ(o⁺_t), μ(o⁺_{t+1})) on a_t + β × reconstruction."""
        buf, tr = self.buffer, self.translator
        idx = self.rng.integers(0, buf.size, self.s.batch_size)
        pair = torch.from_numpy(np.concatenate([buf.obs[idx], buf.next_obs[idx]]))  # (2B, d⁺)
        y = tr.encode(pair)[0]  # (2B, d) normalised old units
        old = tr.to_old(y)
        logits = self.inverse_model(old[: len(idx)], old[len(idx) :])
        action_loss = nn.functional.cross_entropy(logits, torch.from_numpy(buf.actions[idx]))
        rec = nn.functional.huber_loss(tr.decode(y[None])[0], tr.standardise(pair), delta=self.s.huber_delta)
        loss = action_loss + self.beta * rec
        if not torch.isfinite(loss):
            raise Diverged(f"non-finite loss at env step {self.env_steps}: {float(loss)}")
        self.optimiser.zero_grad(set_to_none=True)
        loss.backward()
        self.optimiser.step()
        self.last_losses = {
            "loss/translation": action_loss.item(),
            "loss/reconstruction": rec.item(),
            "loss/total": loss.item(),
        }


class InverseDynamicsRun(Undeclared, TranslatorRun):
    """``method=inverse_dynamics`` as the pipeline drives it, with GSRL's metric and summary names."""

    label = "inverse dynamics"  # progress bar
    resumable = False  # no checkpoints of its loop

    def __init__(
        self,
        cfg: DictConfig,
        spec: EnvSpec,
        policy: Policy,
        perturbation: Any,
        model: Callable[..., tuple[InverseDynamicsModel, float]],
        epsilon: float,
        name: str = "inverse_dynamics",
    ):
        if not policy.n_actions:
            raise ConfigError(
                f"method=inverse_dynamics is invalid for env.id={spec.env_id!r}: allowed: envs with discrete "
                "actions (its inverse model classifies the taken action)"
            )
        self.name = name
        settings = settings_from(cfg.adaptation)
        self.inverse_model, self.accuracy = model(
            policy=policy, policy_key=policy_key(cfg.policy), cache_dir=cfg.cache_dir
        )
        env = training_env(cfg.env, perturbation)
        self.translator = translator_for(
            spec,
            env.observation_space.shape[0],
            settings.hidden,
            1,
            settings.normalise_input,
            settings.rank_input,
            settings.circle_outputs,
        )
        self.agent = InverseDynamicsAdaptation(
            env, policy, self.inverse_model, self.translator, settings, epsilon, cfg.beta, cfg.seed
        )

    def diagnostics(self) -> dict[str, Any]:
        """The inverse model's held-out accuracy on old-encoding transitions (cf. f's errors for GSRL)."""
        return {"inverse_model/accuracy": self.accuracy}

    def evaluate(self, evaluator: Evaluator) -> tuple[dict[str, Any], Actor]:
        """The translator's metrics (same names as GSRL's) and π∘μ as an actor."""
        translate = lambda o: self.translator.translate(o, 0)  # noqa: E731
        metrics = {**evaluator.evaluate(translate), **self.agent.last_losses, "population/selected": 0}
        return metrics, evaluator.translated_actor(translate)
