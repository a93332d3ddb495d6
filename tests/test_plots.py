"""Policy maps: legends name each env's own actions; continuous maps share the action bounds' scale."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
import pytest

from gsrl.plots import curves_figure, policy_map, save_policy_maps
from gsrl.specs import env_spec


@pytest.mark.parametrize(
    ("env_id", "labels"),
    [
        ("MountainCar-v0", ["push left", "no push", "push right"]),
        ("CartPole-v1", ["push left", "push right"]),
        ("Acrobot-v1", ["torque -1", "torque 0", "torque +1"]),
    ],
)
def test_discrete_legend_names_the_envs_actions(env_id, labels):
    """The legend says what each action does in this env (CartPole has no no-op)."""
    spec = env_spec(env_id)
    states = spec.grid(9)[:, list(spec.map_dims)]
    actions = np.arange(len(states)) % len(labels)
    fig, ax = plt.subplots()
    policy_map(ax, states, actions, spec, "t")
    assert ax.get_legend_handles_labels()[1] == labels
    plt.close(fig)


def test_continuous_maps_share_the_action_bounds_scale(tmp_path):
    """Two maps with different action ranges are drawn on one colour scale: Pendulum's [-2, 2]."""
    spec = env_spec("Pendulum-v1")
    states = spec.grid(9)
    fig, ax = plt.subplots()
    drawn = policy_map(ax, states, np.full((len(states), 1), 0.5), spec, "t")
    assert drawn.get_clim() == (-2.0, 2.0)
    plt.close(fig)
    maps = [("source", np.linspace(-2, 2, len(states))[:, None]), ("later", np.zeros((len(states), 1)))]
    path = save_policy_maps(tmp_path / "maps.png", spec, states, maps, "Pendulum")
    assert path.stat().st_size > 0


def test_row_legend_names_actions_missing_from_the_first_map(tmp_path, monkeypatch):
    """The shared legend lists every action drawn in the row, not only the first map's."""
    import matplotlib.figure

    spec = env_spec("MountainCar-v0")
    states = spec.grid(9)
    seen = {}
    original = matplotlib.figure.Figure.legend

    def record(self, handles, labels, **kwargs):
        seen["labels"] = list(labels)
        return original(self, handles, labels, **kwargs)

    monkeypatch.setattr(matplotlib.figure.Figure, "legend", record)
    maps = [("source", np.zeros(len(states), int)), ("later", np.arange(len(states)) % 3)]
    save_policy_maps(tmp_path / "maps.png", spec, states, maps)
    assert seen["labels"] == ["push left", "no push", "push right"]


def test_curves_figure_draws_each_mean_its_band_and_dashed_references():
    """One line and one ±std band per label; each reference level dashed, named in the legend."""
    x = np.array([0.0, 10.0, 20.0])
    curves = {"a (2 seeds)": (x, np.array([0.2, 0.5, 0.9]), np.array([0.1, 0.1, 0.0]))}
    fig = curves_figure(curves, [(0.95, "threshold")], "steps", "agreement", "env E · policy P")
    [ax] = fig.axes
    assert fig.get_suptitle() == "env E · policy P"
    assert ax.get_legend_handles_labels()[1] == ["a (2 seeds)", "threshold"]
    mean, level = ax.get_lines()
    assert list(mean.get_ydata()) == [0.2, 0.5, 0.9] and mean.get_linestyle() == "-"
    assert list(level.get_ydata()) == [0.95, 0.95] and level.get_linestyle() == "--"
    [band] = ax.collections
    lows_highs = band.get_paths()[0].vertices[:, 1]
    assert min(lows_highs) == pytest.approx(0.1) and max(lows_highs) == pytest.approx(0.9)
    plt.close(fig)
