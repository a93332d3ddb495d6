"""The label-free confidence: it reads no ground truth, it declares, it stops a run, it raises alarms."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
import torch
from test_adaptation import make_agent
from test_pipeline import FAST

from gsrl.confidence import (
    FIT_FLOOR,
    FIT_MOST,
    FIT_SLACK,
    Confidence,
    best_rival,
    fit_allowance,
    fit_residual,
    sample_errors,
    scale_free_rmse,
    typical,
)
from gsrl.errors import ConfigError
from gsrl.pipeline import run

# heuristic π + oracle, λ = 10, seed 0: recovered from 500 steps, declared at 2750 (2026-12-18, with
# the spread floor; 1750 before it, when a budget of 2500 was enough)
DECLARES = [*FAST, "steps=3000", "eval_every=250", "stop=declared"]


def label_free_rows(out) -> list[dict]:
    with (out / "metrics.csv").open() as fh:
        return [{k: v for k, v in r.items() if k.startswith("label_free/")} for r in csv.DictReader(fh)]


@pytest.fixture(scope="module")
def judged_twice(tmp_path_factory):
    """One run with stop=declared, and the same run judged by another evaluation (other grid, episodes
    and seeds: other ground truth): their output dirs and summaries."""
    from conftest import CONF
    from hydra import compose, initialize_config_dir

    from gsrl.config import register_configs

    register_configs()
    root = tmp_path_factory.mktemp("judged")
    extra = [f"cache_dir={root / 'cache'}"]
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg_a = compose("config", overrides=[*extra, *DECLARES])
        cfg_b = compose(
            "config", overrides=[*extra, *DECLARES, "eval.grid=15", "eval.episodes=2", "eval.seed=777"]
        )
    return root, run(cfg_a, output_dir=root / "a"), run(cfg_b, output_dir=root / "b")


def test_label_free_signals_and_stopping_read_no_ground_truth(judged_twice):
    """The same run judged by other ground truth gives the same label_free/* values at every
    evaluation and stops at the same step."""
    root, a, b = judged_twice
    assert a["source_return"] != b["source_return"]  # the ground truth did differ
    assert label_free_rows(root / "a") == label_free_rows(root / "b")
    assert a["env_steps"] == b["env_steps"] and a["declared_at"] == b["declared_at"]


def test_stop_declared_ends_the_run_at_the_first_declaring_evaluation(judged_twice):
    """stop=declared: the run stops at the evaluation whose declaration holds, with a full summary;
    steps stays the upper bound."""
    root, summary, _ = judged_twice
    rows = label_free_rows(root / "a")
    first = next(i for i, r in enumerate(rows) if r["label_free/declared"] == "True")
    assert summary["env_steps"] == summary["declared_at"] == 250 * first < 3000
    assert summary["declared_recovered"] is True and summary["status"] == "finished"
    assert summary["recovered_at_end"] is True  # the ground truth agrees here
    on_disk = json.loads((root / "a" / "summary.json").read_text())
    assert on_disk["declared_at"] == summary["declared_at"] and on_disk["ambiguity"] == {}


@pytest.mark.parametrize(
    "overrides, message",
    [
        (["stop=soon"], "stop='soon' is invalid: allowed: budget, declared"),
        (["stop=declared", "method=retrain"], "stop=declared is invalid with method=retrain"),
        (
            ["stop=declared", "method=inverse_dynamics"],
            "stop=declared is invalid with method=inverse_dynamics",
        ),
    ],
)
def test_bad_stop_is_one_line_before_any_work(compose_cfg, tmp_path, overrides, message):
    """stop= other values, or a method without a declaration, stop the run before it writes anything."""
    with pytest.raises(ConfigError) as info:
        run(compose_cfg(*FAST, *overrides), output_dir=tmp_path / "never")
    assert str(info.value).startswith(message) and "\n" not in str(info.value)
    assert not (tmp_path / "never").exists()


def test_a_channel_pi_reads_but_f_cannot_pin_down_keeps_the_alarm_on():
    """With a channel at risk (gsrl.identifiability), the alarm stands and nothing is declared, however
    consistent the translator looks."""
    agent = make_agent("swap_scale", population=3)
    for _ in range(400):
        agent.step()
    confidence = Confidence(0.0, ["velocity"], ("position", "velocity"), 0.2)
    for steps in (400, 400):
        metrics = confidence.assess(agent, steps)
    assert metrics["label_free/alarm"] is True and metrics["label_free/declared"] is False
    assert confidence.declared_at is None and confidence.alarm["at_risk_channels"] == ["velocity"]


def test_a_forward_model_too_coarse_to_vouch_for_a_fit_declares_nothing():
    """With f's own floor at 0.3 of the spread (Acrobot's learned f), a residual that FIT_SLACK × floor
    would admit but that is above FIT_MOST does not fit, so the run is not declared; the true dynamics'
    floor (0) keeps the allowance at FIT_FLOOR."""
    agent = make_agent("swap_scale", population=3)
    for _ in range(210):  # a few updates: a residual between FIT_MOST and FIT_SLACK × 0.3
        agent.step()
    coarse = Confidence(0.3, [], ("position", "velocity"), 0.2)
    for steps in (210, 210, 210):
        metrics = coarse.assess(agent, steps)
    assert FIT_MOST < metrics["label_free/fit_residual"] < FIT_SLACK * 0.3 + FIT_FLOOR
    assert metrics["label_free/fit_term"] < 1.0 and not metrics["label_free/declared"]
    assert metrics["label_free/margin_term"] == metrics["label_free/stability_term"] == 1.0
    assert fit_allowance(0.3) == FIT_MOST and fit_allowance(0.0) == FIT_FLOOR


def test_the_fit_reads_the_typical_probe_pair_so_a_few_outliers_cannot_set_it():
    """A residual small everywhere but on 5 % of the pairs (a wall, a clip): the RMS follows the few,
    the median pair's error the many; a residual wrong on every pair moves both."""
    g = torch.Generator().manual_seed(0)
    values = torch.randn(256, 2, generator=g)
    small = 0.01 * torch.randn(256, 2, generator=g)
    spiked = small.clone()
    spiked[:13] += 3.0
    usual = typical(sample_errors(small, values))
    assert scale_free_rmse(spiked, values) > 10 * scale_free_rmse(small, values)
    assert typical(sample_errors(spiked, values)) < 1.2 * usual
    assert typical(sample_errors(small + 0.1, values)) > 5 * usual


def test_assessing_changes_nothing_the_loop_uses():
    """The probe draws from its own generator and trains nothing: the loop goes on exactly as without it."""
    plain, judged = make_agent("swap_scale"), make_agent("swap_scale")
    confidence = Confidence(0.0, [], ("position", "velocity"), 0.2)
    for step in range(300):
        plain.step()
        judged.step()
        if step % 50 == 49:
            confidence.assess(judged, step + 1)
    assert plain.rng.bit_generator.state == judged.rng.bit_generator.state
    for a, b in zip(plain.translator.parameters(), judged.translator.parameters(), strict=True):
        assert np.array_equal(a.detach().numpy(), b.detach().numpy())


def test_a_twin_of_the_acting_member_is_no_rival_however_it_drives_pi():
    """Member 1 changes π's actions on 20 % of the probe states but lies 0.005 from the acting
    translation (within its accepted wobble): not another answer. Member 2, as far as a mirror image,
    is the rival even when less consistent; with no member apart, there is none."""
    residuals, agree = np.array([0.004, 0.004, 0.4]), np.array([1.0, 0.8, 0.2])
    assert best_rival(residuals, agree, np.array([0.0, 0.005, 1.2])) == 2
    assert best_rival(residuals, agree, np.array([0.0, 0.05, 1.2])) == 1
    assert best_rival(residuals, agree, np.array([0.0, 0.005, 0.01])) is None
    assert best_rival(residuals, np.array([1.0, 0.95, 0.95]), np.array([0.0, 0.5, 1.2])) is None


def test_the_fit_reads_the_pairs_whose_actions_changed_where_they_fit_worse():
    """A translation moved along the flow of the window's one action fits every pair whose actions
    stayed the same (the flow commutes with itself) and misses where they changed: the fit reads the
    larger of the typical pair and the typical switched pair; with no switch, the typical pair."""
    errors = torch.tensor([0.001, 0.002, 0.001, 0.001, 0.001, 0.03, 0.04])
    switched = np.array([False, False, False, False, False, True, True])
    assert float(fit_residual(errors, switched)) == pytest.approx(0.04)
    assert float(fit_residual(errors, np.zeros(7, bool))) == pytest.approx(0.001)
