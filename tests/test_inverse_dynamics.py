"""method=inverse_dynamics (appendix B): the inverse model, and a tiny run with GSRL's outputs."""

from __future__ import annotations

import json

import pytest
import torch
from test_pipeline import FAST, read_metrics

from gsrl.dynamics import collect_transitions, split_by_episode
from gsrl.inverse_dynamics import inverse_model_accuracy, learned_inverse_model, train_inverse_model
from gsrl.pipeline import run
from gsrl.policies import MountainCarHeuristic

TINY_MODEL = ["method.model.transitions=12000", "method.model.epochs=8", "method.model.hidden=128"]


def test_inverse_model_recovers_the_taken_action_on_held_out_episodes():
    """f⁻¹ trained on ε-greedy heuristic transitions names the action of unseen transitions."""
    data = collect_transitions("MountainCar-v0", MountainCarHeuristic(), 6000, 0.3, 0, True)
    train, held = split_by_episode(data, 0.2)
    model = train_inverse_model(train, 3, 64, 2, 1e-3, 5, 128, 0)
    assert inverse_model_accuracy(model, held) > 0.75  # the majority action is about 0.45


def test_inverse_model_is_cached_per_configuration(tmp_path):
    """The second call with the same settings loads the cached model instead of training again."""
    kwargs = dict(transitions=1500, epochs=1, hidden=16, layers=1, cache_dir=str(tmp_path))
    a, acc_a = learned_inverse_model("MountainCar-v0", MountainCarHeuristic(), {"h": 1}, **kwargs)
    files = list(tmp_path.glob("inverse_model/*/model.pt"))
    b, acc_b = learned_inverse_model("MountainCar-v0", MountainCarHeuristic(), {"h": 1}, **kwargs)
    assert len(files) == 1 and files == list(tmp_path.glob("inverse_model/*/model.pt"))
    assert acc_a == acc_b and all(
        torch.equal(x, y) for x, y in zip(a.state_dict().values(), b.state_dict().values())
    )


def test_a_cached_inverse_model_of_another_env_is_a_one_line_error(tmp_path):
    """A cache entry whose observation dim does not fit the env is rejected, naming cache_dir."""
    from gsrl.errors import ConfigError

    kwargs = dict(transitions=1500, epochs=1, hidden=16, layers=1, cache_dir=str(tmp_path))
    learned_inverse_model("MountainCar-v0", MountainCarHeuristic(), {"h": 1}, **kwargs)
    (entry,) = tmp_path.glob("inverse_model/*/model.pt")
    blob = torch.load(entry, weights_only=True)
    torch.save({**blob, "obs_dim": 4}, entry)
    with pytest.raises(ConfigError) as err:
        learned_inverse_model("MountainCar-v0", MountainCarHeuristic(), {"h": 1}, **kwargs)
    message = str(err.value)
    assert "\n" not in message and "inverse_model" in message and str(entry.parent) in message


@pytest.mark.slow
def test_inverse_dynamics_run_learns_and_logs_like_gsrl(compose_cfg, tmp_path):
    """A tiny run: the translator improves on the grid, metrics.csv has GSRL's columns, summary its keys."""
    steps = ["steps=1000", "eval_every=500", "seed=1"]
    summary = run(
        compose_cfg(*FAST, "method=inverse_dynamics", *TINY_MODEL, *steps), output_dir=tmp_path / "id"
    )
    gsrl = run(
        compose_cfg(*FAST, "steps=100", "eval_every=100", "adaptation.learning_starts=50"),
        output_dir=tmp_path / "g",
    )
    rows = read_metrics(tmp_path / "id" / "metrics.csv")
    gsrl_columns = list(read_metrics(tmp_path / "g" / "metrics.csv")[0])
    assert list(rows[0]) == [
        c for c in gsrl_columns if not c.startswith("label_free/")
    ]  # GSRL's: no declaration
    assert float(rows[-1]["translator/gt_error_grid"]) < 0.5 * float(rows[0]["translator/gt_error_grid"])
    assert summary["status"] == "finished" and summary["env_steps"] == 1000
    # GSRL's own diagnostics: f's errors and what its auto settings resolved to
    gsrl_keys = {
        k
        for k in gsrl
        if not k.startswith(("forward_model/", "adaptation/", "identifiability/", "label_free/"))
    }
    assert set(summary) == gsrl_keys | {"inverse_model/accuracy"}
    assert summary["inverse_model/accuracy"] > 0.9
    on_disk = json.loads((tmp_path / "id" / "summary.json").read_text())
    assert on_disk["config"]["method"]["name"] == "inverse_dynamics"


def test_inverse_dynamics_rejects_continuous_actions(compose_cfg, tmp_path):
    """Its inverse model classifies actions: Pendulum's torques are a one-line error naming the method."""
    from gsrl.errors import ConfigError

    with pytest.raises(ConfigError, match=r"method=inverse_dynamics is invalid for env.id='Pendulum-v1'"):
        run(
            compose_cfg(*FAST, "env=pendulum", "perturbation=permute", "method=inverse_dynamics"),
            output_dir=tmp_path / "x",
        )
