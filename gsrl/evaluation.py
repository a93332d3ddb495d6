"""Evaluation with ground truth, for diagnostics only: returns, translation error, policy agreement.

Episodes run in lockstep (one batched translation and policy call per time step for all episodes),
on the eval env with the original initialisation and fixed seeds.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from gsrl.envs import make_env
from gsrl.perturbations import ObsFn
from gsrl.policies import Policy, close_actions, env_action, policy_actions, same_actions
from gsrl.specs import EnvSpec

ActFn = Callable[[np.ndarray], np.ndarray]  # observations (N, d) -> actions (N,)
Actor = Callable[[torch.Tensor], torch.Tensor]  # new observations o⁺ (N, d⁺) -> greedy actions (N,)


@dataclass
class Episodes:
    """Outcome of lockstep evaluation episodes."""

    returns: np.ndarray  # (E,)
    lengths: np.ndarray  # (E,)
    observations: np.ndarray  # (T, d⁺) every observation the agent saw
    old_observations: np.ndarray  # (T, d) g(s) of the same steps (ground truth)


def run_episodes(
    env_id: str,
    perturbation: ObsFn | None,
    act: ActFn,
    seeds: list[int],
    spec: EnvSpec,
    max_episode_steps: int | None = None,
) -> Episodes:
    """Greedy episodes with ``act`` on the eval env, all seeds advanced together."""
    envs = [make_env(env_id, perturbation, max_episode_steps=max_episode_steps) for _ in seeds]
    obs = np.stack([env.reset(seed=seed)[0] for env, seed in zip(envs, seeds)])
    returns = np.zeros(len(envs))
    lengths = np.zeros(len(envs), dtype=int)
    active = np.ones(len(envs), dtype=bool)
    seen, truth = [], []
    while active.any():
        live = np.flatnonzero(active)
        seen.append(obs[live])
        truth.append(np.stack([spec.observe(spec.get_state(envs[i])) for i in live]))
        actions = act(obs[live])
        for i, a in zip(live, actions):
            obs[i], reward, terminated, truncated, _ = envs[i].step(env_action(a))
            returns[i] += reward
            lengths[i] += 1
            active[i] = not (terminated or truncated)
    for env in envs:
        env.close()
    return Episodes(returns, lengths, np.concatenate(seen), np.concatenate(truth))


def action_classes(actions: np.ndarray) -> np.ndarray:
    """π's grid actions as classes for the balanced agreement: the indices themselves, or for
    continuous actions the quartile of the first entry (a saturated torque is one class)."""
    if actions.ndim == 1:
        return actions
    first = actions.reshape(len(actions), -1)[:, 0]
    return np.searchsorted(np.unique(np.quantile(first, [0.25, 0.5, 0.75])), first, side="right")


class Evaluator:
    """Evaluation metrics of a translator, or of any actor on o⁺, against the source policy's reference.

    Ground-truth errors are in the translator's normalised old units, ``(o - centre) / half_range``
    of the spec's old observation box.
    """

    def __init__(
        self,
        spec: EnvSpec,
        perturbation: ObsFn,
        policy: Policy,
        episodes: int,
        seed: int,
        grid: int,
        max_episode_steps: int | None = None,
        action_tolerance: float = 0.2,
    ):
        self.env_id, self.spec, self.perturbation, self.policy = spec.env_id, spec, perturbation, policy
        self.action_tolerance = action_tolerance
        low = torch.as_tensor(spec.obs_low, dtype=torch.float32)
        high = torch.as_tensor(spec.obs_high, dtype=torch.float32)
        self.centre, self.half_range = (high + low) / 2, (high - low) / 2
        self.seeds = [seed + i for i in range(episodes)]
        self.max_episode_steps = max_episode_steps
        self.grid_states = spec.grid(grid)
        self.grid_old = spec.observe(self.grid_states)
        self.grid_new = torch.as_tensor(perturbation(self.grid_old), dtype=torch.float32)
        self.grid_actions = policy_actions(policy, self.grid_old)
        self.grid_classes = action_classes(self.grid_actions)
        source = run_episodes(
            self.env_id, None, lambda o: policy_actions(policy, o), self.seeds, spec, max_episode_steps
        )
        self.source_return = float(source.returns.mean())
        self.source_return_std = float(source.returns.std())

    def translated_actor(self, translate: Callable[[torch.Tensor], torch.Tensor]) -> Actor:
        """o⁺ -> π(μ(o⁺)): the source policy acting through a translator."""
        return lambda o: self.policy.act(translate(o))

    def grid_actor_actions(self, act_new: Actor) -> np.ndarray:
        """The actions of any actor on g⁺(s) over the state grid: a policy map."""
        with torch.no_grad():
            return act_new(self.grid_new).numpy()

    def evaluate_actor(self, act_new: Actor) -> dict[str, float]:
        """Return and agreement of any actor on the perturbed observations (no translator metrics)."""
        return self._evaluate_actor(act_new)[0]

    def _evaluate_actor(self, act_new: Actor) -> tuple[dict[str, float], Episodes]:
        with torch.no_grad():
            act = lambda o: act_new(torch.as_tensor(o)).numpy()  # noqa: E731
            eps = run_episodes(
                self.env_id, self.perturbation, act, self.seeds, self.spec, self.max_episode_steps
            )
        grid_actions = self.grid_actor_actions(act_new)
        metrics = {
            "eval/return": float(eps.returns.mean()),
            "eval/return_std": float(eps.returns.std()),
            "eval/episode_length": float(eps.lengths.mean()),
            "eval/agreement": self.agreement(grid_actions),
            "eval/balanced_agreement": self.balanced_agreement(grid_actions),
            "eval/kappa": self.kappa(grid_actions),
        }
        return metrics, eps

    def evaluate(self, translate: Callable[[torch.Tensor], torch.Tensor]) -> dict[str, float]:
        """Return, agreement and ground-truth translation error of one translator."""
        metrics, eps = self._evaluate_actor(self.translated_actor(translate))
        with torch.no_grad():
            visited_err = self._errors(translate(torch.as_tensor(eps.observations)), eps.old_observations)
            grid_err = self._errors(translate(self.grid_new), self.grid_old)
        metrics["translator/gt_error"] = visited_err.pow(2).mean().sqrt().item()
        metrics["translator/gt_error_grid"] = grid_err.pow(2).mean().sqrt().item()
        for i, name in enumerate(self.spec.obs_names):
            metrics[f"translator/gt_error_{name}"] = visited_err[:, i].pow(2).mean().sqrt().item()
        metrics.update(self.agreement_per_dim(translate))
        return metrics

    @torch.no_grad()
    def agreement_per_dim(self, translate: Callable[[torch.Tensor], torch.Tensor]) -> dict[str, float]:
        """Agreement when only old channel i is translated (the others true): which channel's error
        changes π's actions, e.g. a cart position that the dynamics cannot pin down."""
        translated = translate(self.grid_new)
        truth = torch.as_tensor(self.grid_old)
        out = {}
        for i, name in enumerate(self.spec.obs_names):
            mixed = truth.clone()
            mixed[:, i] = translated[:, i]
            out[f"translator/agreement_{name}"] = self.agreement(self.policy.act(mixed).numpy())
        return out

    def agreement(self, actions: np.ndarray) -> float:
        """Fraction of grid states where ``actions`` match π(g(s)) (:meth:`matches`)."""
        return float(self.matches(actions).mean())

    def matches(self, actions: np.ndarray) -> np.ndarray:
        """Per grid state, whether ``actions`` match π(g(s)): equal indices, or continuous actions
        within ``action_tolerance`` in every entry."""
        a, b = actions.reshape(len(actions), -1), self.grid_actions.reshape(len(actions), -1)
        return same_actions(a, b, bool(self.policy.n_actions), self.action_tolerance)

    def balanced_agreement(self, actions: np.ndarray) -> float:
        """Agreement averaged over π's own actions on the grid (each action's states weigh alike), so
        that a nearly constant policy cannot score high by agreeing with π's most common action;
        continuous actions are grouped by the quartiles of π's first entry."""
        classes = self.grid_classes
        hits = self.matches(actions)
        return float(np.mean([hits[classes == c].mean() for c in np.unique(classes)]))

    def kappa(self, actions: np.ndarray) -> float:
        """Cohen's κ of ``actions`` against π's on the grid: agreement beyond what the same actions
        score when paired with π's at random states (0 for a constant policy, 1 for an exact one). A
        rare action of π weighs by its share here, where the balanced agreement gives it a full vote."""
        observed = self.agreement(actions)
        chance = self.chance_agreement(actions)
        return 1.0 if chance >= 1.0 else (observed - chance) / (1.0 - chance)

    def chance_agreement(self, actions: np.ndarray) -> float:
        """The agreement of ``actions`` with π's over all pairs of grid states (κ's expected term)."""
        if self.policy.n_actions:
            ours = np.bincount(actions, minlength=self.policy.n_actions) / len(actions)
            theirs = np.bincount(self.grid_actions, minlength=self.policy.n_actions) / len(actions)
            return float(ours @ theirs)
        a, b = actions.reshape(len(actions), -1), self.grid_actions.reshape(len(actions), -1)
        return float(close_actions(a[:, None], b[None], self.action_tolerance).mean())

    def _errors(self, translated: torch.Tensor, truth: np.ndarray) -> torch.Tensor:
        return self.normalised(translated) - self.normalised(torch.as_tensor(truth))

    def normalised(self, obs: torch.Tensor) -> torch.Tensor:
        """Old observations in the translator's normalised old units."""
        return (obs - self.centre) / self.half_range

    def recovered(
        self, metrics: dict[str, float], tolerance: float, threshold: float, kappa: float = 0.0
    ) -> bool:
        """Within ``tolerance`` of the source return, agreeing on ≥ ``threshold`` of the grid, and
        with Cohen's κ ≥ ``kappa`` there (a nearly constant policy cannot pass it by agreeing with
        π's commonest action; unlike the balanced agreement, a rare action of π weighs by its share)."""
        floor = self.source_return - tolerance * abs(self.source_return)
        agrees = metrics["eval/agreement"] >= threshold and metrics["eval/kappa"] >= kappa
        return metrics["eval/return"] >= floor and agrees
