"""The paper's retraining baseline (``method=retrain``): a new SB3 DQN trained from scratch on o⁺.

Where GSRL keeps the source policy π and learns a translator, retraining throws π away and learns a
new policy directly on the perturbed observations, with rewards. :class:`Retrain` drives the same
evaluation schedule as GSRL's loop: the pipeline's ``after_step`` is called after every real env
step, through an SB3 callback, so both methods are evaluated and logged against env steps alike.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from omegaconf import DictConfig

from gsrl.envs import training_env
from gsrl.errors import ConfigError
from gsrl.evaluation import Actor, Evaluator
from gsrl.policies import Policy, quiet_logger
from gsrl.runner import Undeclared
from gsrl.specs import EnvSpec


class Retrain(Undeclared):
    """SB3 DQN ("MlpPolicy") on the perturbed training env, seeded, with the given hyperparameters."""

    label = "retrain"  # progress bar
    artifact = ("dqn.zip", "retrained_dqn")  # the saved model's file name and its W&B artifact name
    resumable = False  # SB3's replay buffer and schedules are not in gsrl's checkpoints

    def __init__(
        self,
        cfg: DictConfig,
        spec: EnvSpec,
        policy: Policy,
        perturbation: Any,
        hyperparams: dict[str, Any],
        name: str = "retrain",
    ):
        """A fresh DQN on the perturbed env, with the same full-state initialisation as GSRL's
        training env (``policy``, the source, is not used: retraining throws it away)."""
        from stable_baselines3 import DQN

        self.name = name
        env = training_env(cfg.env, perturbation)
        if not isinstance(env.action_space, gym.spaces.Discrete):
            raise ConfigError(
                f"method=retrain is invalid for env.id={env.unwrapped.spec.id!r}: allowed: envs with "
                "discrete actions (the baseline is a DQN)"
            )
        params = dict(hyperparams)
        params["policy_kwargs"] = dict(params.get("policy_kwargs") or {})
        try:
            self.model = DQN("MlpPolicy", env, seed=cfg.seed, device="cpu", verbose=0, **params)
        except TypeError as exc:  # an unknown or misspelt hyperparameter
            raise ConfigError(f"method.hyperparams={hyperparams!r} is invalid: {exc}") from None
        self.model.set_logger(quiet_logger())
        self.env_steps = self.episodes = 0

    @torch.no_grad()
    def act(self, obs: torch.Tensor) -> torch.Tensor:
        """The current DQN, greedily: new observations (N, d⁺) -> actions (N,)."""
        return self.model.policy._predict(obs.float(), deterministic=True).reshape(-1).long()

    def diagnostics(self) -> dict[str, Any]:
        """Summary entries of this method only: none (GSRL's are its forward model's errors)."""
        return {}

    def evaluate(self, evaluator: Evaluator) -> tuple[dict[str, Any], Actor]:
        """The shared return and agreement metrics of the current DQN, and the DQN as an actor."""
        return evaluator.evaluate_actor(self.act), self.act

    def train(self, steps: int, after_step: Callable[[], bool]) -> None:
        """``steps`` env steps of DQN training, calling ``after_step`` after each one."""
        from stable_baselines3.common.callbacks import BaseCallback

        owner = self

        class Hook(BaseCallback):
            def _on_step(self) -> bool:
                owner.env_steps = self.num_timesteps
                owner.episodes += int(np.sum(self.locals["dones"]))
                stop = after_step()
                return (
                    not stop and self.num_timesteps < steps
                )  # exactly `steps`: SB3 would finish its rollout

        self.model.learn(total_timesteps=steps, callback=Hook())

    def save(self, path: Path) -> None:
        self.model.save(path)
