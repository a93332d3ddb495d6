"""Identifiability from f and old data alone: which channels the dynamics cannot pin down."""

from __future__ import annotations

import logging

import numpy as np
import pytest
import torch

from gsrl.dynamics import ORACLES, collect_transitions
from gsrl.identifiability import AMBIGUOUS, FLOW_STEPS, UNSTABLE_GROWTH, flow_shifts, identifiability
from gsrl.policies import heuristic
from gsrl.specs import env_spec


class ReadsCartPosition:
    """A CartPole policy that also steers by the cart's position: it depends on the blind channel."""

    n_actions = 2

    def act(self, obs: torch.Tensor) -> torch.Tensor:
        return (obs[..., 2] + 0.5 * obs[..., 3] + 0.2 * obs[..., 0] > 0).long()


def measure(env_id: str, policy, lookahead: int = 10, termination: bool = False) -> dict:
    spec = env_spec(env_id)
    data = collect_transitions(env_id, heuristic(env_id), 1500, 0.3, 1, True)
    half_range = (spec.obs_high - spec.obs_low) / 2
    box = spec.termination_box if termination else None
    return identifiability(ORACLES[env_id](), policy, data, lookahead, half_range, spec.obs_names, 0.2, box)


def test_cartpole_dynamics_cannot_pin_down_the_carts_offset():
    """Nothing in CartPole's dynamics depends on where the cart is: a shift of x is carried along
    exactly, while every other channel changes what follows."""
    found = measure("CartPole-v1", heuristic("CartPole-v1"))
    assert found["identifiability/offset_residual_x"] < 1e-5
    for name in ("x_dot", "theta", "theta_dot"):
        assert found[f"identifiability/offset_residual_{name}"] > AMBIGUOUS
    assert found["identifiability/ambiguous_channels"] == ["x"]
    assert found["identifiability/policy_sensitivity_x"] == 0.0  # the heuristic ignores the cart
    assert found["identifiability/at_risk_channels"] == []


def test_a_policy_that_reads_the_blind_channel_is_flagged_and_logged(caplog):
    """π steering by x: the summary names x as a channel where recovery can fail, and the log says why."""
    with caplog.at_level(logging.WARNING, logger="gsrl.identifiability"):
        found = measure("CartPole-v1", ReadsCartPosition())
    assert found["identifiability/policy_sensitivity_x"] > 0
    assert found["identifiability/at_risk_channels"] == ["x"]
    assert "x" in caplog.text and "recovery can fail" in caplog.text
    assert found["identifiability/termination_held_channels"] == []
    assert "no translator can pin" in caplog.text


def test_the_termination_rule_is_named_as_what_holds_the_carts_offset(caplog):
    """With CartPole's termination box, x is held by the rule, not at risk (no alarm), and the log
    says what the rule pins and what it does not."""
    with caplog.at_level(logging.WARNING, logger="gsrl.identifiability"):
        found = measure("CartPole-v1", ReadsCartPosition(), termination=True)
    assert found["identifiability/at_risk_channels"] == []
    assert found["identifiability/termination_held_channels"] == ["x"]
    assert "termination rule" in caplog.text and "no translator can pin" not in caplog.text


@pytest.mark.parametrize("env_id", ["MountainCar-v0", "Acrobot-v1", "Pendulum-v1"])
def test_every_channel_of_the_other_envs_is_pinned_down(env_id):
    """Gravity depends on the angles and positions, velocities move them: no channel is blind."""
    found = measure(env_id, heuristic(env_id))
    assert found["identifiability/ambiguous_channels"] == []
    residuals = [v for k, v in found.items() if k.startswith("identifiability/offset_residual_")]
    assert len(residuals) == len(env_spec(env_id).obs_names) and np.min(residuals) > AMBIGUOUS


def test_acrobots_ten_step_targets_are_flagged_unstable_and_one_step_targets_are_not(caplog):
    """Acrobot's double pendulum magnifies a start's error by thousands over 10 steps (2 s), by a few
    over one; MountainCar's valley keeps it near 1: only the first is flagged, and the log says why."""
    with caplog.at_level(logging.WARNING, logger="gsrl.identifiability"):
        acrobot = measure("Acrobot-v1", heuristic("Acrobot-v1"))
    assert acrobot["identifiability/rollout_growth_p99"] > 10 * UNSTABLE_GROWTH
    assert acrobot["identifiability/unstable_rollout"] and "unstable" in caplog.text
    one_step = measure("Acrobot-v1", heuristic("Acrobot-v1"), lookahead=1)
    assert one_step["identifiability/rollout_growth_p99"] < UNSTABLE_GROWTH / 5
    assert not one_step["identifiability/unstable_rollout"]
    valley = measure("MountainCar-v0", heuristic("MountainCar-v0"))
    assert 0.5 < valley["identifiability/rollout_growth_median"] < 2
    assert not valley["identifiability/unstable_rollout"]


def shifts(env_id: str, allowances: tuple[float, float], agreement: float = 0.95) -> dict:
    spec = env_spec(env_id)
    data = collect_transitions(env_id, heuristic(env_id), 1500, 0.3, 1, True)
    half_range = (spec.obs_high - spec.obs_low) / 2
    return flow_shifts(ORACLES[env_id](), heuristic(env_id), data, 10, half_range, 0.2, allowances, agreement)


def test_mountaincars_weak_push_leaves_the_phase_along_its_flow_barely_pinned(caplog):
    """MountainCar's truth moved one step along the flow fits the typical pair within the allowance
    (the push is weak beside gravity), less so the longer the shift, and the pairs whose actions
    changed see it more; Pendulum's torque pins the phase. Where even those pairs admit a shift that
    changes π's actions beyond the criterion's bar, the log says so."""
    car, pendulum = shifts("MountainCar-v0", (0.005, 0.005)), shifts("Pendulum-v1", (0.005, 0.005))
    typical, switched = (
        car["identifiability/flow_shift_residual"],
        car["identifiability/flow_shift_switched_residual"],
    )
    assert len(typical) == FLOW_STEPS and typical == sorted(typical)
    assert typical[0] < 0.005 < typical[-1] and car["identifiability/hidden_flow_shift"] >= 1
    assert all(w > t for w, t in zip(switched, typical, strict=True))
    assert pendulum["identifiability/flow_shift_residual"][0] > 5 * typical[0]
    assert pendulum["identifiability/hidden_flow_shift"] == 0
    assert "barely pin the phase" not in caplog.text
    with caplog.at_level(logging.WARNING, logger="gsrl.identifiability"):
        strict = shifts("MountainCar-v0", (0.005, 0.05), agreement=0.999)
    assert "barely pin the phase" in caplog.text and strict["identifiability/flow_shift_changes"][0] > 0.001
