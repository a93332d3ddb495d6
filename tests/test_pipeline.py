"""run(cfg): the whole experiment outside Hydra, its outputs, determinism and that it learns."""

from __future__ import annotations

import csv
import json

import pytest
import torch

from gsrl.errors import ConfigError
from gsrl.pipeline import run
from gsrl.recording import checkpoint_steps

UNSHARED = ("wall_s", "env_steps_per_s", "output_dir")  # differ between any two jobs


def run_numbers(summary: dict) -> dict:
    """A summary without what differs between any two jobs (the clock, the output dir)."""
    return {k: v for k, v in summary.items() if k not in UNSHARED}


FAST = [
    "policy=heuristic",
    "forward_model=oracle",
    "logger=none",
    "eval.episodes=3",
    "eval.grid=21",
    "eval.policy_maps=1",
]


def read_metrics(path):
    with path.open() as fh:
        return list(csv.DictReader(fh))


def test_translator_learns_swap_scale_without_ground_truth(compose_cfg, tmp_path):
    """GSRL with the oracle learns the paper's affine re-encoding within 3000 real steps."""
    # Measured (seed 2, robust preset with gradient=full, 2026-12-15): grid gt error 0.60 -> 0.11,
    # visited gt error 0.087 -> 0.054, agreement 0.31 -> 0.97, return -200 -> -129 (source -120).
    # With rank_input (2026-12-16) μ's first layer is wider, so its random start differs: agreement
    # at step 0 is 0.63.
    # The visited-state error is already low at step 0 (an untrained translator leaves the car at the
    # bottom of the valley, near the centre of the box), so "much lower than at step 0" is judged on
    # the grid.
    cfg = compose_cfg(*FAST, "perturbation=swap_scale", "steps=3000", "eval_every=500", "seed=2")
    summary = run(cfg, output_dir=tmp_path / "out")
    rows = read_metrics(tmp_path / "out" / "metrics.csv")
    first, last = rows[0], rows[-1]
    assert int(first["env_steps"]) == 0 and int(last["env_steps"]) == 3000
    grid0, grid1 = float(first["translator/gt_error_grid"]), float(last["translator/gt_error_grid"])
    assert grid0 > 0.4  # an untrained translator is far off over the state space
    assert grid1 < 0.3 and grid1 < 0.5 * grid0
    assert float(last["translator/gt_error"]) < 0.15
    assert summary["final_gt_error"] == pytest.approx(float(last["translator/gt_error"]))
    assert float(first["eval/agreement"]) < 0.7 and float(last["eval/agreement"]) > 0.9
    assert float(last["eval/return"]) > float(first["eval/return"]) + 40
    # the auto settings as resolved for the oracle (exact f), in the summary
    assert summary["adaptation/scale_free_loss"] is True and summary["adaptation/acting_average"] == 0.0
    assert "forward_model/dtype" not in summary


def test_run_writes_outputs_and_is_reproducible(compose_cfg, tmp_path):
    """Same seed, same results: metrics and translator weights match bit for bit across runs."""
    cfg = compose_cfg(*FAST, "steps=300", "eval_every=150", "adaptation.learning_starts=50")
    a = run(cfg, output_dir=tmp_path / "a")
    b = run(cfg, output_dir=tmp_path / "b")
    for out in ("a", "b"):
        names = {p.name for p in (tmp_path / out).iterdir()}
        assert {"metrics.csv", "summary.json", "translator.pt", "policy_maps.png"} <= names

    def rows(out):  # everything but the wall clock
        return [
            {k: v for k, v in r.items() if k != "time/adaptation_s"}
            for r in read_metrics(tmp_path / out / "metrics.csv")
        ]

    assert rows("a") == rows("b") and len(rows("a")) == 3
    wa = torch.load(tmp_path / "a" / "translator.pt")
    wb = torch.load(tmp_path / "b" / "translator.pt")
    assert wa.keys() == wb.keys() and all(torch.equal(wa[k], wb[k]) for k in wa)
    assert run_numbers(a) == run_numbers(b)
    on_disk = json.loads((tmp_path / "a" / "summary.json").read_text())
    assert on_disk["final_gt_error"] == pytest.approx(a["final_gt_error"])
    assert on_disk["config"]["seed"] == 0 and on_disk["status"] == "finished"


def test_different_seeds_differ(compose_cfg, tmp_path):
    """seed really seeds the adaptation: another seed gives another translator."""
    base = [*FAST, "steps=100", "eval_every=100", "adaptation.learning_starts=50"]
    run(compose_cfg(*base, "seed=0"), output_dir=tmp_path / "s0")
    run(compose_cfg(*base, "seed=1"), output_dir=tmp_path / "s1")
    w0 = torch.load(tmp_path / "s0" / "translator.pt")
    w1 = torch.load(tmp_path / "s1" / "translator.pt")
    assert not torch.equal(w0["mu.w1"], w1["mu.w1"])


def test_run_rejects_bad_config_before_writing(compose_cfg, tmp_path):
    """A bad value raises ConfigError and leaves no outputs behind."""
    cfg = compose_cfg(*FAST, "lookahead=0")
    with pytest.raises(ConfigError, match="lookahead"):
        run(cfg, output_dir=tmp_path / "never")
    assert not (tmp_path / "never").exists()


@pytest.mark.parametrize("steps, every, maps", [(3000, 500, 4), (300, 100, 1), (1000, 300, 3)])
def test_policy_map_checkpoints_are_evaluation_steps(steps, every, maps):
    """Policy maps are drawn at step 0, at the last step, and only at steps that are evaluated."""
    chosen = checkpoint_steps(steps, every, maps)
    evaluated = set(range(0, steps, every)) | {steps}
    assert {0, steps} <= chosen <= evaluated
    assert len(chosen) == min(maps + 1, len(evaluated))


@pytest.mark.slow
def test_redundant_sensors_change_the_dimension_end_to_end(compose_cfg, tmp_path):
    """o⁺ ∈ R⁴ (three mixed sensors, one dead) for o ∈ R²: μ maps 4 (and their CDFs) -> 2 and learns
    from f alone."""
    # Seed 0 with the robust defaults (2026-12-16): grid error 0.72 -> 0.018, agreement 0.48 -> 0.97.
    # Seeds 1 and 2 of 0-5 stalled at a grid error of 0.3-0.4 on this family (benchmarks/README.md).
    cfg = compose_cfg(*FAST, "perturbation=redundant", "steps=2000", "eval_every=1000", "seed=0")
    summary = run(cfg, output_dir=tmp_path / "out")
    weights = torch.load(tmp_path / "out" / "translator.pt")
    assert weights["mu.w1"].shape[1] == 8 and weights["mu.w2"].shape[2] == 2  # 4 standardised, 4 CDF
    rows = read_metrics(tmp_path / "out" / "metrics.csv")
    grid0, grid1 = float(rows[0]["translator/gt_error_grid"]), float(rows[-1]["translator/gt_error_grid"])
    assert summary["status"] == "finished" and grid1 < 0.5 * grid0, (grid0, grid1)
    assert float(rows[-1]["eval/agreement"]) > float(rows[0]["eval/agreement"])


def test_pendulum_runs_with_continuous_actions(compose_cfg, tmp_path):
    """Pendulum (continuous torque): windows, f's rollouts, evaluation and agreement within tolerance."""
    cfg = compose_cfg(
        *FAST,
        "env=pendulum",
        "perturbation=permute",
        "steps=300",
        "eval_every=150",
        "adaptation.learning_starts=50",
    )
    summary = run(cfg, output_dir=tmp_path / "out")
    rows = read_metrics(tmp_path / "out" / "metrics.csv")
    assert summary["status"] == "finished" and [int(r["env_steps"]) for r in rows] == [0, 150, 300]
    assert all(0 <= float(r["eval/agreement"]) <= 1 for r in rows)
    assert {"translator/gt_error_cos_theta", "translator/agreement_theta_dot"} <= set(rows[0])
    assert summary["source_return"] > -400  # the heuristic swings up


def test_learned_forward_model_takes_continuous_actions(compose_cfg):
    """forward_model=learned on Pendulum feeds the torque itself (no one-hot) and predicts o_{t+1}."""
    cfg = compose_cfg(
        "env=pendulum", "policy=heuristic", "forward_model.transitions=2000", "forward_model.epochs=3"
    )
    from hydra.utils import instantiate

    model = instantiate(cfg.forward_model)(policy=instantiate(cfg.policy), policy_key={"h": 1})
    out = model(torch.zeros(5, 3), torch.ones(5, 1))
    assert out.shape == (5, 3) and model.net[0].in_features == 4


def test_saved_translator_is_the_one_pi_acts_through(compose_cfg, tmp_path):
    """With an acting average, translator.pt holds μ's acting copy (what was evaluated), and the
    decoder and input statistics as trained."""
    from gsrl.adaptation import GSRLRun
    from gsrl.config import build
    from gsrl.specs import env_spec

    cfg = compose_cfg(*FAST, "adaptation.acting_average=0.1", "adaptation.learning_starts=50")
    runner = GSRLRun(cfg, env_spec(cfg.env.id), build(cfg.policy), build(cfg.perturbation))
    runner.train(120, lambda: None)
    runner.save(tmp_path / "translator.pt")
    saved = torch.load(tmp_path / "translator.pt")
    acting, online = runner.agent.population.acting_mu.state_dict(), runner.translator.state_dict()
    assert not torch.equal(acting["w1"], online["mu.w1"])  # the copy lags the online weights
    for key, value in online.items():
        want = acting[key.removeprefix("mu.")] if key.startswith("mu.") else value
        assert torch.equal(saved[key], want), key
