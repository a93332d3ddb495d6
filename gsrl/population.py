"""The population of translators: which member acts, running scores, restarts, the acting average.

P members train side by side on the same pairs; the one whose running self-supervised score is
lowest acts (with hysteresis), members stuck far above the best restart from fresh weights, and π
reads the acting member through a slow Polyak average of μ when ``acting_average`` > 0. Everything is
judged by the loop's own losses: no reward, no ground truth.
"""

from __future__ import annotations

import copy
from typing import Any

import torch

from gsrl.settings import AdaptationSettings
from gsrl.translator import PopulationMLP, Translator


class Population:
    """Selection and restarts of a translator's members, and the copy of μ that π acts through."""

    def __init__(
        self,
        translator: Translator,
        settings: AdaptationSettings,
        optimiser: torch.optim.Optimizer,
        shadows: list[PopulationMLP],
    ):
        self.translator, self.s, self.optimiser = translator, settings, optimiser
        self.acting_rate = float(settings.acting_average)
        self.acting_mu: PopulationMLP = translator.mu
        if self.acting_rate > 0:  # smooths the last updates' jitter out of what π reads
            self.acting_mu = copy.deepcopy(translator.mu).requires_grad_(False)
        # copies of μ that are not μ itself (the stored targets' μ̄, the acting average): a restart
        # gives them the fresh weights too
        self.shadows = [m for m in [*shadows, self.acting_mu] if m is not translator.mu]
        members = translator.members
        self.running_loss = torch.full((members,), float("inf"))
        self.member_age = torch.zeros(members, dtype=torch.long)
        self.selected = self.restarts = self.reflections = self.mirrors = 0

    @torch.no_grad()
    def follow(self) -> None:
        """Move the acting copy ``acting_average`` of the way toward the online weights (one update)."""
        if self.acting_mu is not self.translator.mu:
            online = list(self.translator.mu.parameters())
            torch._foreach_lerp_(list(self.acting_mu.parameters()), online, self.acting_rate)

    def select(self, score: torch.Tensor) -> None:
        """Act with the member whose running score is lowest, switching only for a clear improvement."""
        a = self.s.selection_ema
        fresh = torch.isinf(self.running_loss)
        self.running_loss = torch.where(fresh, score, (1 - a) * self.running_loss + a * score)
        self.member_age += 1
        best = int(torch.argmin(self.running_loss))
        if self.running_loss[best] < (1 - self.s.selection_margin) * self.running_loss[self.selected]:
            self.selected = best
        if self.s.reinit_ratio > 0:
            self.restart_stuck()

    def restart_stuck(self) -> None:
        """Give members stuck far above the best score a fresh start (never the acting one)."""
        best = self.running_loss.min()
        stuck = (self.running_loss > self.s.reinit_ratio * best) & (self.member_age >= self.s.reinit_patience)
        stuck[self.selected] = False
        if not stuck.any():
            return
        tr = self.translator
        tr.mu.reset_members(stuck)
        tr.mu_inv.reset_members(stuck)
        with torch.no_grad():
            for shadow in self.shadows:
                for copied, online in zip(shadow.parameters(), tr.mu.parameters()):
                    copied[stuck] = online[stuck]
        for p in tr.parameters():
            state = self.optimiser.state.get(p, {})
            for key in ("exp_avg", "exp_avg_sq"):
                if key in state:
                    state[key][stuck] = 0.0
        self.running_loss[stuck] = float("inf")
        self.member_age[stuck] = 0
        self.restarts += int(stuck.sum())

    @torch.no_grad()
    def reflect(self, member: int, signs: torch.Tensor) -> None:
        """Negate the old channels that ``signs`` (d,) marks with −1 in ``member``'s translations
        (gsrl.reflections): μ's output layer and its copies, the decoder's input layer so that it
        reconstructs as before, and their Adam momenta; its running score starts afresh."""
        tr = self.translator
        outputs = [tr.mu.w2, tr.mu.b2, *(m for shadow in self.shadows for m in (shadow.w2, shadow.b2))]
        for weight in outputs:
            weight[member] *= signs
        tr.mu_inv.w1[member] *= signs[:, None]
        for p, flip in ((tr.mu.w2, signs), (tr.mu.b2, signs), (tr.mu_inv.w1, signs[:, None])):
            if "exp_avg" in self.optimiser.state.get(p, {}):
                self.optimiser.state[p]["exp_avg"][member] *= flip
        self.running_loss[member] = float("inf")
        self.reflections += 1

    @torch.no_grad()
    def mirror_into(self, source: int, target: int, signs: torch.Tensor) -> None:
        """Overwrite ``target`` with a copy of ``source`` (weights, their copies, Adam's moments), then
        reflect it by ``signs``: both hypotheses train side by side and selection decides."""
        tr = self.translator
        for module in (tr.mu, tr.mu_inv, *self.shadows):
            for p in module.parameters():
                p[target] = p[source]
        for p in tr.parameters():
            state = self.optimiser.state.get(p, {})
            for key in ("exp_avg", "exp_avg_sq"):
                if key in state:
                    state[key][target] = state[key][source]
        self.member_age[target] = 0
        self.reflect(target, signs)
        self.mirrors += 1

    def state_dict(self) -> dict[str, Any]:
        """Scores, ages, the acting member and the acting copy's weights (for checkpoints)."""
        return {
            "acting_mu": self.acting_mu.state_dict(),
            "running_loss": self.running_loss,
            "member_age": self.member_age,
            "selected": self.selected,
            "restarts": self.restarts,
            "reflections": self.reflections,
            "mirrors": self.mirrors,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.acting_mu.load_state_dict(state["acting_mu"])
        self.running_loss, self.member_age = state["running_loss"], state["member_age"]
        self.selected, self.restarts = state["selected"], state["restarts"]
        self.reflections, self.mirrors = state["reflections"], state["mirrors"]
