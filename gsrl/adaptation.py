"""The GSRL loop (section 4, appendix A): learn μ from forward-model targets, never from ground truth.

Every real step t: translate o⁺_t with the acting member, act a_t = π(μ(o⁺_t)) (ε-greedy), observe
o⁺_{t+1} (:mod:`gsrl.windows` cuts the trajectory into λ-step windows). Every ``train_freq`` steps
the new windows enter the buffer and ``gradient_steps`` updates train all members on sampled target
pairs (:mod:`gsrl.consistency`); the population picks the member that acts (:mod:`gsrl.population`).
The loop only ever sees o⁺, its own actions and the forward model: no reward, no hidden state, no
old observation.
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from omegaconf import DictConfig

from gsrl.checkpoint import env_state, load_env_state
from gsrl.confidence import Confidence, fit_allowance, forward_model_floor
from gsrl.config import build
from gsrl.consistency import (
    MIN_VAR,
    SPREAD_FLOOR,
    Loss,
    LossSettings,
    Pairs,
    attached_loss,
    insertion_targets,
    scale_free_score,
    stored_loss,
)
from gsrl.dynamics import ForwardModel, collect_transitions, forward_model_errors
from gsrl.envs import training_env
from gsrl.evaluation import Actor, Evaluator
from gsrl.identifiability import flow_shifts, identifiability
from gsrl.optim import FusedAdam, clip_member_gradients
from gsrl.policies import Policy, action_layout, epsilon_greedy
from gsrl.population import Population
from gsrl.reflections import REFLECT_EVERY, reflect, sign_patterns
from gsrl.runner import TranslatorRun
from gsrl.settings import AdaptationSettings, Targets, resolve_auto
from gsrl.source import policy_key
from gsrl.specs import EnvSpec
from gsrl.translator import Translator, translator_for
from gsrl.windows import WindowBuffer, WindowCollector

FORWARD_MODEL_VALIDATION_STEPS = 2_000
SPREAD_EVERY = 250  # env steps between measurements of each member's spread over the buffer
SPREAD_WINDOWS = 512  # buffered starts each measurement translates


class Diverged(RuntimeError):
    """A loss or translation became non-finite; the run stops and its summary says so."""


class GSRL:
    """One adaptation run: collect a step through π∘μ, store its windows, train the population."""

    def __init__(
        self,
        env: gym.Env,
        policy: Policy,
        forward_model: ForwardModel,
        translator: Translator,
        settings: AdaptationSettings,
        lookahead: int,
        beta: float,
        steps: int,
        seed: int,
        termination_box: torch.Tensor | None = None,
        action_tolerance: float = 0.0,
    ):
        """``settings`` with every ``auto`` resolved (:func:`gsrl.settings.resolve_auto`); ``steps``,
        the run's budget, is what the learning rate decays over; ``termination_box``, the env's
        termination rule in normalised old units (2, d), if it has one (gsrl.consistency);
        ``action_tolerance``, within which continuous actions count as one (eval.action_tolerance)."""
        self.policy, self.forward_model, self.translator, self.s = policy, forward_model, translator, settings
        self.loss = LossSettings(
            settings.huber_delta,
            beta,
            bool(settings.scale_free_loss),
            settings.scale_free_delta,
            termination_box,
        )
        self.budget = steps
        self.rng = np.random.default_rng(seed)
        # the spread measurements' own draws: the loop's stay those of a run without them
        self.spread_rng = np.random.default_rng([seed, SPREAD_WINDOWS])
        self.least_var = torch.full((translator.members, translator.centre.shape[0]), MIN_VAR)  # (P, d)
        self.action_space = env.action_space
        env.action_space.seed(seed)
        self.target_mu = None  # μ̄ of the stored targets, hard-copied every target_update_every steps
        if settings.targets == Targets.stored:
            self.target_mu = copy.deepcopy(translator.mu).requires_grad_(False)
        self.optimiser = FusedAdam(translator.parameters(), lr=settings.lr)
        shadows = [self.target_mu] if self.target_mu is not None else []
        self.population = Population(translator, settings, self.optimiser, shadows)
        self.buffer = WindowBuffer(
            settings.buffer_size,
            lookahead,
            env.observation_space.shape[0],
            translator.centre.shape[0],
            translator.members,
            self.target_mu is not None,
            *action_layout(env.action_space),
            action_tolerance,
        )
        self.collector = WindowCollector(env, lookahead, seed)
        self.patterns = sign_patterns(translator.centre.shape[0])
        self.updates = 0
        self.last_losses: dict[str, float] = {}

    @property
    def env(self) -> gym.Env:
        return self.collector.env

    @property
    def env_steps(self) -> int:
        return self.collector.env_steps

    @property
    def episodes(self) -> int:
        return self.collector.episodes

    @property
    def progress(self) -> float:
        """The fraction of the budget done: what the learning rate and the CDF reconstruction follow."""
        return min(1.0, self.env_steps / self.budget)

    @property
    def selected(self) -> int:
        """The acting member."""
        return self.population.selected

    def translate(self, obs_plus: torch.Tensor, member: int) -> torch.Tensor:
        """One member's μ(o⁺) as π reads it, in acting and evaluation: through μ's acting copy."""
        return self.translator.translate(obs_plus, member, self.population.acting_mu)

    def act(self, obs: np.ndarray) -> int | np.ndarray:
        """a_t = π(μ(o⁺_t)) with the acting member, ε-greedy."""
        translated = lambda: self.translate(torch.from_numpy(obs[None]), self.selected)  # noqa: E731
        return epsilon_greedy(self.action_space, self.rng, self.s.epsilon, self.policy, translated)[0]

    def step(self) -> None:
        """One real env step (SB3's collect), then the scheduled flush and updates (SB3's train)."""
        self.collector.step(self.act(self.collector.obs))
        if self.target_mu is not None and self.env_steps % self.s.target_update_every == 0:
            self.target_mu.load_state_dict(self.translator.mu.state_dict())
        if self.env_steps % self.s.train_freq == 0:
            self.flush()
            if self.buffer.size >= self.s.learning_starts:
                self.train(self.s.gradient_steps)
        if self.env_steps % SPREAD_EVERY == 0 and self.buffer.size > 0:
            self.measure_spread()
        if (
            self.s.reflections
            and self.env_steps % REFLECT_EVERY == 0
            and self.buffer.size >= self.s.learning_starts
        ):
            reflect(self)

    @torch.no_grad()
    def measure_spread(self) -> None:
        """Each member's variance of translations over a draw of the buffer's starts; its
        SPREAD_FLOOR² share is the least a batch's spread counts for (gsrl.consistency.SPREAD_FLOOR)."""
        idx = self.spread_rng.integers(0, self.buffer.size, SPREAD_WINDOWS)
        y = self.translator.encode(torch.from_numpy(self.buffer.start[idx]))  # (P, N, d)
        self.least_var = (SPREAD_FLOOR**2 * y.var(1)).clamp_min(MIN_VAR)

    def flush(self) -> None:
        """Move completed windows into the buffer: one o⁺-statistics update, and with stored targets
        one batched rollout of f from μ̄."""
        windows = self.collector.drain()
        if windows is None:
            return
        buf = self.buffer
        self.translator.observe(torch.from_numpy(windows.start), torch.from_numpy(buf.start[: buf.size]))
        targets = None
        if self.target_mu is not None:
            targets = insertion_targets(
                self.translator, self.target_mu, self.forward_model, windows.start, windows.actions
            )
        buf.add(windows, targets)

    def train(self, gradient_steps: int) -> None:
        for _ in range(gradient_steps):
            self.update()

    def sample(self) -> Pairs:
        """``batch_size`` target pairs, ``pairs_per_window`` from each sampled window (``switched_share``
        of the windows among those whose actions changed)."""
        buf = self.buffer
        idx, k = buf.sample(self.rng, self.s.batch_size, self.s.pairs_per_window, self.s.switched_share)
        pair_idx, pair_k = idx.repeat(k.shape[1]), k.reshape(-1)  # one row per (window, k) pair
        stored = None if buf.targets is None else buf.targets[pair_idx, :, pair_k]
        terminal = buf.terminated[pair_idx] & (pair_k == buf.length[pair_idx] - 1)
        return Pairs(buf.start[idx], buf.actions[idx], k, buf.future[pair_idx, pair_k], stored, terminal)

    def loss_and_gradients(self, pairs: Pairs) -> Loss:
        """Equation 9 on ``pairs`` for every member, its gradient set on the translator's ``.grad``."""
        if self.target_mu is None:
            return attached_loss(self.translator, self.forward_model, pairs, self.loss, self.least_var)
        return stored_loss(self.translator, pairs, self.loss, self.least_var)

    def update(self) -> None:
        """One gradient step of equation 9 on sampled target pairs, all members at once."""
        self.translator.fade_rank_reconstruction(1.0 - self.progress)
        loss = self.loss_and_gradients(self.sample())
        trans = loss.per_dim.mean(1)
        total = trans + self.loss.beta * loss.reconstruction + loss.termination  # (P,)
        if not torch.isfinite(total).all():
            raise Diverged(f"non-finite loss at env step {self.env_steps}: {total.tolist()}")
        if self.s.lr_final is not None:
            self.optimiser.param_groups[0]["lr"] = self.s.lr + (self.s.lr_final - self.s.lr) * self.progress
        if self.s.max_grad_norm is not None:
            clip_member_gradients(list(self.translator.mu.parameters()), self.s.max_grad_norm)
        self.optimiser.step()
        self.updates += 1
        self.population.follow()
        if self.s.scale_free_selection:
            translations = loss.translations.transpose(1, 2)
            score = scale_free_score(
                loss.per_dim, translations, loss.reconstruction, self.loss.beta, self.least_var
            )
            total = score + loss.termination
        self.population.select(total)
        self.last_losses = {
            "loss/translation": float(trans[self.selected]),
            "loss/reconstruction": float(loss.reconstruction[self.selected]),
            "loss/total": float(total[self.selected]),
        }

    def state_dict(self) -> dict[str, Any]:
        """A snapshot of everything the loop carries between env steps except the env (gsrl.checkpoint)."""
        return copy.deepcopy(
            {
                "translator": self.translator.state_dict(),
                "target_mu": None if self.target_mu is None else self.target_mu.state_dict(),
                "population": self.population.state_dict(),
                "optimiser": self.optimiser.state_dict(),
                "buffer": vars(self.buffer),
                "collector": self.collector.state_dict(),
                "rng": self.rng.bit_generator.state,
                "spread_rng": self.spread_rng.bit_generator.state,
                "least_var": self.least_var,
                "updates": self.updates,
                "last_losses": self.last_losses,
            }
        )

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Continue from :meth:`state_dict` in a loop built from the same config."""
        state = copy.deepcopy(state)
        self.translator.load_state_dict(state["translator"])
        if self.target_mu is not None:
            self.target_mu.load_state_dict(state["target_mu"])
        self.population.load_state_dict(state["population"])
        self.optimiser.load_state_dict(state["optimiser"])
        for key, value in state["buffer"].items():  # arrays in place: views of them stay valid
            if isinstance(getattr(self.buffer, key), np.ndarray):
                getattr(self.buffer, key)[...] = value
            else:
                setattr(self.buffer, key, value)
        self.collector.load_state_dict(state["collector"])
        self.rng.bit_generator.state = state["rng"]
        self.spread_rng.bit_generator.state = state["spread_rng"]
        self.least_var = state["least_var"]
        self.updates, self.last_losses = state["updates"], state["last_losses"]


def termination_box(spec: EnvSpec, translator: Translator) -> torch.Tensor | None:
    """The spec's termination box in μ's normalised old units (2, d), or None without one."""
    if spec.termination_box is None:
        return None
    box = torch.as_tensor(np.stack(spec.termination_box), dtype=torch.float32)
    return translator.to_normalised(box)


class GSRLRun(TranslatorRun):
    """``method=gsrl`` as the pipeline drives it: the loop, its acting translator, its diagnostics."""

    label = "adaptation"  # progress bar
    resumable = True
    declares = True  # has a label-free confidence: stop=declared works

    def __init__(self, cfg: DictConfig, spec: EnvSpec, policy: Policy, perturbation: Any, name: str = "gsrl"):
        self.name, self.cfg, self.spec, self.policy = name, cfg, spec, policy
        settings, self.resolved = resolve_auto(cfg)
        dtype = (
            {"dtype": self.resolved["forward_model/dtype"]} if "forward_model/dtype" in self.resolved else {}
        )
        self.forward_model = build(cfg.forward_model, **dtype)(
            policy=policy, policy_key=policy_key(cfg.policy), cache_dir=cfg.cache_dir
        )
        env = training_env(cfg.env, perturbation)
        self.translator = translator_for(
            spec,
            env.observation_space.shape[0],
            settings.hidden,
            settings.population,
            settings.normalise_input,
            settings.rank_input,
            settings.circle_outputs,
        )
        self.agent = GSRL(
            env,
            policy,
            self.forward_model,
            self.translator,
            settings,
            cfg.lookahead,
            cfg.beta,
            cfg.steps,
            cfg.seed,
            termination_box(spec, self.translator),
            cfg.eval.action_tolerance,
        )

    def diagnostics(self) -> dict[str, Any]:
        """The forward model's 1- and λ-step errors on fresh transitions of the source policy, which
        channels it pins down (gsrl.identifiability), what the ``auto`` settings resolved to (they
        follow f and the CPU, not the config alone); and the label-free confidence's floor."""
        cfg = self.cfg
        validation = collect_transitions(
            cfg.env.id,
            self.policy,
            FORWARD_MODEL_VALIDATION_STEPS,
            0.3,
            cfg.seed + 1,
            cfg.env.full_state_init,
        )
        half_range = self.translator.half_range.numpy()
        names, tolerance = self.spec.obs_names, cfg.eval.action_tolerance
        identified = identifiability(
            self.forward_model,
            self.policy,
            validation,
            cfg.lookahead,
            half_range,
            names,
            tolerance,
            self.spec.termination_box,
        )
        discrete = bool(self.policy.n_actions)
        floors = forward_model_floor(
            self.forward_model, validation, cfg.lookahead, half_range, discrete, tolerance
        )
        phase = flow_shifts(
            self.forward_model,
            self.policy,
            validation,
            cfg.lookahead,
            half_range,
            tolerance,
            (fit_allowance(floors[0]), fit_allowance(floors[1])),
            cfg.eval.agreement_threshold,
        )
        read_switched = phase["identifiability/hidden_flow_shift"] > 0  # the typical pair is blind to a shift
        floor = floors[read_switched]
        at_risk = identified["identifiability/at_risk_channels"]
        self.confidence = Confidence(floor, at_risk, names, tolerance, read_switched)
        return {
            **forward_model_errors(self.forward_model, validation, cfg.lookahead, half_range),
            **identified,
            **phase,
            "label_free/floor": floor,
            **self.resolved,
        }

    def label_free(self, steps: int) -> dict[str, Any]:
        """This evaluation's label-free confidence, declaration and alarm (gsrl.confidence)."""
        return self.confidence.assess(self.agent, steps)

    def declaration(self) -> dict[str, Any]:
        """The summary's label-free outcome: declared at the end, since when, what the alarm says."""
        c = self.confidence
        return {
            "declared_recovered": c.declared_at is not None,
            "declared_at": c.declared_at,
            "ambiguity": c.alarm,
        }

    def evaluate(self, evaluator: Evaluator) -> tuple[dict[str, Any], Actor]:
        """The acting translator's metrics (with ground-truth errors and losses) and π∘μ as an actor."""
        member = self.agent.selected
        translate = lambda o: self.agent.translate(o, member)  # noqa: E731
        metrics = {
            **evaluator.evaluate(translate),
            **self.agent.last_losses,
            "population/selected": member,
        }
        if self.agent.s.reflections:  # their counts; a run without them keeps its columns
            pop = self.agent.population
            metrics |= {"population/reflections": pop.reflections, "population/mirrors": pop.mirrors}
        return metrics, evaluator.translated_actor(translate)

    def state_dict(self) -> dict[str, Any]:
        """The loop, its training env and the confidence's history: what a checkpoint needs to
        continue this run exactly."""
        return {
            "agent": self.agent.state_dict(),
            "env": env_state(self.agent.env, self.spec),
            "confidence": self.confidence.state_dict(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.agent.load_state_dict(state["agent"])
        load_env_state(self.agent.env, self.spec, state["env"])
        self.confidence.load_state_dict(state["confidence"])

    def save(self, path: Path) -> None:
        """The translator as π reads it: μ's acting copy in place of the online weights."""
        state = self.translator.state_dict()
        acting = self.agent.population.acting_mu.state_dict()
        state |= {f"mu.{key}": value for key, value in acting.items()}
        torch.save(state, path)
