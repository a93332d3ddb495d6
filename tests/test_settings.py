"""The adaptation settings: range checks in one place, and every ``auto`` resolved before a run."""

from __future__ import annotations

import pytest
import torch
from omegaconf import OmegaConf

from gsrl.errors import ConfigError
from gsrl.settings import LEARNED_F_ACTING_AVERAGE, AdaptationSettings, resolve_auto, settings_from


@pytest.mark.parametrize(
    "forward_model, scale_free, average",
    [("oracle", True, 0.0), ("learned", False, LEARNED_F_ACTING_AVERAGE)],
)
def test_auto_follows_whether_the_forward_model_is_exact(compose_cfg, forward_model, scale_free, average):
    """``auto`` (CartPole's scale-free loss): the scale-free loss with the true dynamics only, the
    acting average with a learned f only; the settings carry the resolved values and the summary
    entries name them."""
    settings, resolved = resolve_auto(compose_cfg("env=cartpole", f"forward_model={forward_model}"))
    assert settings.scale_free_loss is scale_free and settings.acting_average == average
    assert resolved["adaptation/scale_free_loss"] is scale_free
    assert resolved["adaptation/acting_average"] == average
    assert ("forward_model/dtype" in resolved) == (forward_model == "learned")


@pytest.mark.parametrize("forward_model", ["oracle", "learned"])
def test_an_envs_scale_free_loss_holds_for_every_forward_model(compose_cfg, forward_model):
    """MountainCar's config trains on the scale-free loss with the learned f too (its raw loss let μ
    contract); ``env=mountain_car`` alone picks it, and the command line still wins."""
    chosen = ("env=mountain_car", f"forward_model={forward_model}")
    settings, resolved = resolve_auto(compose_cfg(*chosen))
    assert settings.scale_free_loss is True and resolved["adaptation/scale_free_loss"] is True
    raw, _ = resolve_auto(compose_cfg(*chosen, "adaptation.scale_free_loss=false"))
    assert raw.scale_free_loss is False


@pytest.mark.parametrize("forward_model", ["oracle", "learned"])
def test_explicit_values_hold_whatever_the_forward_model(compose_cfg, forward_model):
    """A value given on the command line is never replaced by ``auto``'s rule."""
    cfg = compose_cfg(
        f"forward_model={forward_model}", "adaptation.scale_free_loss=false", "adaptation.acting_average=0.3"
    )
    settings, resolved = resolve_auto(cfg)
    assert settings.scale_free_loss is False and settings.acting_average == 0.3
    assert resolved["adaptation/acting_average"] == 0.3


@pytest.mark.parametrize(
    "dtype, units, want",
    [
        ("auto", {"amx_bf16": True}, "bfloat16"),
        ("auto", {}, "float32"),
        ("float32", {"amx_bf16": True}, "float32"),
    ],
)
def test_forward_model_dtype_auto_follows_the_cpu(compose_cfg, monkeypatch, dtype, units, want):
    """forward_model.dtype=auto is bfloat16 only on a CPU with bfloat16 units, resolved with the rest."""
    monkeypatch.setattr(torch.cpu, "get_capabilities", lambda: units, raising=False)
    _, resolved = resolve_auto(compose_cfg("forward_model=learned", f"forward_model.dtype={dtype}"))
    assert resolved["forward_model/dtype"] == want


@pytest.mark.parametrize(
    "key, value",
    [
        ("population", 0),
        ("train_freq", 0),
        ("lr", -1.0),
        ("epsilon", 2.0),
        ("switched_share", -0.1),
        ("scale_free_loss", "maybe"),
        ("acting_average", 1.5),
        ("acting_average", "often"),
        ("selection_margin", 1.0),
    ],
)
def test_out_of_range_values_are_one_line_errors_naming_the_key(key, value):
    """Every range check names adaptation.<key>, the value and what is allowed, in one line."""
    with pytest.raises(ConfigError) as info:
        settings_from(OmegaConf.create({key: value}))
    message = str(info.value)
    assert message.startswith(f"adaptation.{key}={value!r} is invalid") and "\n" not in message


def test_an_untyped_node_gets_the_schema_defaults_and_types():
    """A plain dict from the Python API is typed and completed by the schema (targets as the enum)."""
    settings = settings_from(OmegaConf.create({"targets": "stored", "acting_average": 0}))
    assert settings.targets == "stored" and settings.population == AdaptationSettings().population
    assert settings.acting_average == 0
