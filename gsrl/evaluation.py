"""Evaluation with ground truth, for diagnostics only: returns, translation error, policy agreement.

Episodes run in lockstep (one batched translation and policy call per time step for all episodes),
on the eval env with the original initialisation and fixed seeds.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from gsrl.envs import EnvSpec, make_env
from gsrl.perturbations import ObsFn
from gsrl.policies import Policy, policy_actions

ActFn = Callable[[np.ndarray], np.ndarray]  # observations (N, d) -> actions (N,)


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
            obs[i], reward, terminated, truncated, _ = envs[i].step(int(a))
            returns[i] += reward
            lengths[i] += 1
            active[i] = not (terminated or truncated)
    for env in envs:
        env.close()
    return Episodes(returns, lengths, np.concatenate(seen), np.concatenate(truth))


class Evaluator:
    """Computes every evaluation metric of a translator against the source policy's reference."""

    def __init__(
        self,
        env_id: str,
        spec: EnvSpec,
        perturbation: ObsFn,
        policy: Policy,
        normalise: Callable[[torch.Tensor], torch.Tensor],
        episodes: int,
        seed: int,
        grid: int,
        max_episode_steps: int | None = None,
    ):
        self.env_id, self.spec, self.perturbation, self.policy = env_id, spec, perturbation, policy
        self.normalise = normalise
        self.seeds = [seed + i for i in range(episodes)]
        self.max_episode_steps = max_episode_steps
        self.grid_states = spec.grid(grid)
        self.grid_old = spec.observe(self.grid_states)
        self.grid_new = torch.as_tensor(perturbation(self.grid_old), dtype=torch.float32)
        self.grid_actions = policy_actions(policy, self.grid_old)
        source = run_episodes(
            env_id, None, lambda o: policy_actions(policy, o), self.seeds, spec, max_episode_steps
        )
        self.source_return = float(source.returns.mean())
        self.source_return_std = float(source.returns.std())

    def grid_translated_actions(self, translate: Callable[[torch.Tensor], torch.Tensor]) -> np.ndarray:
        """π(μ(g⁺(s))) on the state grid: figure 7's policy map."""
        return self.policy.act(translate(self.grid_new)).numpy()

    def evaluate(self, translate: Callable[[torch.Tensor], torch.Tensor]) -> dict[str, float]:
        """Return, agreement and ground-truth translation error of one translator."""
        with torch.no_grad():
            act = lambda o: self.policy.act(translate(torch.as_tensor(o))).numpy()  # noqa: E731
            eps = run_episodes(
                self.env_id, self.perturbation, act, self.seeds, self.spec, self.max_episode_steps
            )
            visited_err = self._errors(translate(torch.as_tensor(eps.observations)), eps.old_observations)
            grid_err = self._errors(translate(self.grid_new), self.grid_old)
            agreement = float((self.grid_translated_actions(translate) == self.grid_actions).mean())
        metrics = {
            "eval/return": float(eps.returns.mean()),
            "eval/return_std": float(eps.returns.std()),
            "eval/episode_length": float(eps.lengths.mean()),
            "eval/agreement": agreement,
            "translator/gt_error": visited_err.pow(2).mean().sqrt().item(),
            "translator/gt_error_grid": grid_err.pow(2).mean().sqrt().item(),
        }
        for i, name in enumerate(self._dim_names(visited_err.shape[1])):
            metrics[f"translator/gt_error_{name}"] = visited_err[:, i].pow(2).mean().sqrt().item()
        return metrics

    def _errors(self, translated: torch.Tensor, truth: np.ndarray) -> torch.Tensor:
        return self.normalise(translated) - self.normalise(torch.as_tensor(truth))

    def _dim_names(self, dim: int) -> list[str]:
        names = self.spec.state_names
        return list(names) if len(names) == dim else [f"dim{i}" for i in range(dim)]

    def recovered(self, metrics: dict[str, float], tolerance: float, threshold: float) -> bool:
        """Within ``tolerance`` of the source return and agreeing on ≥ ``threshold`` of the grid."""
        floor = self.source_return - tolerance * abs(self.source_return)
        return metrics["eval/return"] >= floor and metrics["eval/agreement"] >= threshold
