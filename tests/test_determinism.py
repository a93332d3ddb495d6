"""Forward-model training is a function of its seed: same data, same weights, same errors."""

from __future__ import annotations

import torch
from test_dynamics import ENV, HALF_RANGE

from gsrl.dynamics import collect_transitions, forward_model_errors, split_by_episode, train_forward_model
from gsrl.policies import MountainCarHeuristic


def fit(seed: int) -> tuple[dict[str, torch.Tensor], dict[str, float]]:
    """A tiny forward model trained end to end from ``seed``: its weights and its held-out errors."""
    data = collect_transitions(ENV, MountainCarHeuristic(), 1500, 0.3, seed, True)
    train, hold = split_by_episode(data, 0.2)
    model = train_forward_model(train, 3, hidden=32, layers=2, lr=1e-3, epochs=2, batch_size=64, seed=seed)
    return model.state_dict(), forward_model_errors(model, hold, 5, HALF_RANGE)


def test_forward_model_training_is_deterministic_per_seed():
    """Twice with one seed: identical weights and errors; another seed: other data, other weights."""
    (w0, e0), (w0_again, e0_again), (w1, e1) = fit(0), fit(0), fit(1)
    assert w0.keys() == w0_again.keys() and all(torch.equal(w0[k], w0_again[k]) for k in w0)
    assert e0 == e0_again and set(e0) == {"forward_model/one_step_rmse", "forward_model/lookahead_rmse"}
    assert not torch.equal(w0["net.0.weight"], w1["net.0.weight"]) and e0 != e1
