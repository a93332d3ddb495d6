"""The adaptation loop's settings, typed: the schema of the ``adaptation`` config group.

The dataclass's defaults *are* the robust preset (``adaptation=robust``, the default);
``conf/adaptation/paper.yaml`` lists only what the paper's settings change. Hydra checks every key's
type and enum against this schema when it composes the config; :func:`check` holds the range checks
that types cannot express, and :func:`resolve_auto` turns every ``auto`` into the value this run uses,
before anything is built. Why each default: benchmarks/README.md.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from enum import Enum
from typing import Any

from omegaconf import DictConfig, OmegaConf

from gsrl.dynamics import inference_dtype
from gsrl.errors import ConfigError


class Targets(str, Enum):
    """Where the consistency loss's targets ô = f^k(μ(o⁺_s)) come from (gsrl.consistency)."""

    attached = "attached"  # recomputed every update from the online μ; the gradient flows through f
    stored = "stored"  # the paper's: computed at insertion by a hard-copied target μ̄, then constants


@dataclass
class AdaptationSettings:
    """The GSRL loop's settings; the defaults are the robust preset's."""

    population: int = 8  # translators trained side by side; the most self-consistent one acts
    hidden: int = 128  # tanh units of μ and μ⁻¹ (the paper's)
    lr: float = 0.003
    lr_final: float | None = 0.0001  # lr decays linearly to this over the run's steps (null: constant)
    # target pairs per update; robust.yaml takes the env's value: MountainCar's 256 keeps 32 uniform
    # windows beside its 32 switched ones (below), the others 64 (benchmarks/README.md, session 43)
    batch_size: int = 256
    buffer_size: int = 10_000  # windows kept
    learning_starts: int = 200  # windows stored before the first update
    train_freq: int = 1  # env steps between flushes + updates (windows are batched per flush)
    # updates per train_freq env steps: MountainCar's 10,000 steps leave a mixing or warped sensor's
    # fit unfinished at one or two (benchmarks/README.md); robust.yaml takes the env's value
    gradient_steps: int = 4
    pairs_per_window: int = 4  # target pairs drawn from each sampled window (they share one rollout)
    # the share of sampled windows drawn among those whose actions changed, each pair at or after the
    # change: a translation moved along the flow of one action fits every window that kept it, so
    # only these pin the phase (MountainCar's pushes are bang-bang); robust.yaml takes the env's value
    switched_share: float = 0.5
    epsilon: float = 0.02  # ε-greedy exploration of the acting policy π∘μ
    targets: Targets = Targets.attached
    target_update_every: int = 500  # targets=stored: env steps between hard copies of μ into μ̄
    normalise_input: bool = True  # standardise o⁺ with running statistics of what the loop saw
    # μ also reads each o⁺ channel's empirical CDF (blind to a monotone warp), and the even members
    # reconstruct it, fading out over the run (gsrl.translator.reconstruction_weights)
    rank_input: bool = True
    # μ's outputs that encode one angle as (cos, sin) (the env spec's circle_pairs) sit on the unit
    # circle, so μ cannot inflate them; robust.yaml takes the env's value
    circle_outputs: bool = False
    huber_delta: float = 1.0
    selection_ema: float = 0.02  # weight of the newest loss in each member's running score
    scale_free_selection: bool = True  # score = translation loss / spread of the member's translations
    # Train on that score too, so that shrinking μ toward a point gains nothing: true | false | auto
    # (auto: on with an exact forward model, the oracle, only: its quadratic form once inflated μ with
    # a learned f). robust.yaml takes the env's value: true on MountainCar, auto on the others.
    scale_free_loss: bool | str = True
    # Huber δ of the scale-free loss, in spreads of the member's own translations: windows f cannot
    # follow (a wall, a clip) pull with a bounded force beyond it. robust.yaml takes the env's value.
    scale_free_delta: float = 0.02
    selection_margin: float = 0.1  # switch the acting member only if another is this much better
    reinit_ratio: float = 2.0  # restart members whose running score > ratio × the best (0: never)
    reinit_patience: int = 1000  # updates a member gets after a (re)start before it can be restarted
    # every 500 env steps a member may take a mirror image of its translation (old channels negated)
    # that is clearly more consistent, a move gradient steps cannot make, and the acting member's
    # about as consistent image is kept as a rival member (gsrl.reflections; method=gsrl only);
    # robust.yaml takes the env's value (on for Acrobot with the oracle: its mirror symmetry)
    reflections: bool = False
    # each member's μ gradient is scaled down to this norm where larger (null: never): on Acrobot a
    # member's norm grew 0.05 → 2,000 within 50 updates and its fit collapsed; robust.yaml takes the env's
    max_grad_norm: float | None = None
    # π acts through a Polyak average of μ at this rate per update (0: through μ itself) | auto:
    # LEARNED_F_ACTING_AVERAGE with a learned f, whose errors make μ's fit jitter; 0 with an exact one.
    acting_average: float | int | str = "auto"  # int: 0 from the command line


LEARNED_F_ACTING_AVERAGE = 0.005  # acting_average=auto with a learned f (benchmarks/README.md)
EXACT_FORWARD_MODELS = ("gsrl.dynamics.oracle",)  # forward_model._target_s that are the true dynamics


def _require(ok: bool, key: str, value: Any, allowed: str) -> None:
    if not ok:
        raise ConfigError(f"adaptation.{key}={value!r} is invalid: {allowed}")


def check(s: AdaptationSettings) -> None:
    """The range checks the schema's types cannot express, in one place, before any work."""
    for key in ("population", "batch_size", "buffer_size", "train_freq", "pairs_per_window"):
        _require(getattr(s, key) >= 1, key, getattr(s, key), "must be an integer >= 1")
    for key in ("learning_starts", "gradient_steps", "reinit_patience"):
        _require(getattr(s, key) >= 0, key, getattr(s, key), "must be an integer >= 0")
    _require(s.target_update_every >= 1, "target_update_every", s.target_update_every, "must be >= 1")
    _require(s.lr > 0 and math.isfinite(s.lr), "lr", s.lr, "must be a finite number > 0")
    _require(s.lr_final is None or s.lr_final > 0, "lr_final", s.lr_final, "must be null or a number > 0")
    for key in ("epsilon", "switched_share"):
        _require(0 <= getattr(s, key) <= 1, key, getattr(s, key), "must be in [0, 1]")
    _require(0 < s.selection_ema <= 1, "selection_ema", s.selection_ema, "must be in (0, 1]")
    _require(0 <= s.selection_margin < 1, "selection_margin", s.selection_margin, "must be in [0, 1)")
    _require(s.huber_delta > 0, "huber_delta", s.huber_delta, "must be > 0")
    _require(s.scale_free_delta > 0, "scale_free_delta", s.scale_free_delta, "must be > 0")
    norm = s.max_grad_norm
    finite = norm is None or (norm > 0 and math.isfinite(norm))
    _require(finite, "max_grad_norm", norm, "must be null or a finite number > 0")
    _require(s.reinit_ratio >= 0, "reinit_ratio", s.reinit_ratio, "must be >= 0 (0: never restart)")
    scale_free = s.scale_free_loss
    _require(isinstance(scale_free, bool) or scale_free == "auto", "scale_free_loss", scale_free, _AUTO_BOOL)
    average = s.acting_average
    number = isinstance(average, int | float) and not isinstance(average, bool)
    _require(average == "auto" or (number and 0 <= average <= 1), "acting_average", average, _AUTO_RATE)


_AUTO_BOOL = "allowed: true, false, auto"
_AUTO_RATE = "must be auto or a number in [0, 1] (0: act through μ)"


def settings_from(node: DictConfig) -> AdaptationSettings:
    """The ``adaptation`` node as a checked dataclass (also for configs built without the schema)."""
    values = OmegaConf.to_container(node, resolve=True)  # ${env.…} resolves against the whole config
    typed = OmegaConf.merge(OmegaConf.structured(AdaptationSettings), values)
    settings = OmegaConf.to_object(typed)
    check(settings)
    return settings


def resolve_auto(cfg: DictConfig) -> tuple[AdaptationSettings, dict[str, Any]]:
    """Every ``auto`` as this run uses it, decided once before anything is built, from what it depends
    on (whether f is the true dynamics, the CPU's bfloat16 units): the checked settings with them in
    place, and the resolved values by summary key (``forward_model/dtype`` with a learned f only)."""
    s = settings_from(cfg.adaptation)
    exact = cfg.forward_model.get("_target_") in EXACT_FORWARD_MODELS
    scale_free = exact if s.scale_free_loss == "auto" else bool(s.scale_free_loss)
    average = (0.0 if exact else LEARNED_F_ACTING_AVERAGE) if s.acting_average == "auto" else s.acting_average
    resolved: dict[str, Any] = {
        "adaptation/scale_free_loss": scale_free,
        "adaptation/acting_average": float(average),
    }
    if "dtype" in cfg.forward_model:
        resolved["forward_model/dtype"] = str(inference_dtype(cfg.forward_model.dtype)).removeprefix("torch.")
    settings = dataclasses.replace(s, scale_free_loss=scale_free, acting_average=float(average))
    return settings, resolved
