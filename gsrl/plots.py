"""Figures a reader understands without the code: figure 7's policy maps, curves over seeds."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import PathCollection  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from gsrl.specs import EnvSpec  # noqa: E402

MARKERS = (("o", "tab:blue"), ("s", "tab:green"), ("x", "tab:orange"), ("^", "tab:purple"))


def policy_map(
    ax: plt.Axes, states: np.ndarray, actions: np.ndarray, spec: EnvSpec, title: str
) -> PathCollection | None:
    """Actions over the true state grid, one marker per discrete action named by the env spec;
    continuous actions (N, A) as the colour of their first entry on the action bounds' scale."""
    names = tuple(spec.state_names[i] for i in spec.map_dims)
    drawn = None
    if actions.ndim == 2:
        drawn = ax.scatter(
            states[:, 0],
            states[:, 1],
            s=8,
            c=actions[:, 0],
            cmap="coolwarm",
            marker="s",
            vmin=spec.action_low,
            vmax=spec.action_high,
        )
    for action in np.unique(actions) if actions.ndim == 1 else []:
        marker, colour = MARKERS[int(action) % len(MARKERS)]
        label = spec.action_names[action] if action < len(spec.action_names) else f"action {action}"
        pick = actions == action
        ax.scatter(states[pick, 0], states[pick, 1], s=8, marker=marker, c=colour, label=label)
    ax.set_xlabel(f"true {names[0]}")
    ax.set_ylabel(f"true {names[1]}")
    ax.set_title(title)
    return drawn


def policy_maps_figure(
    spec: EnvSpec, states: np.ndarray, maps: list[tuple[str, np.ndarray]], title: str | None = None
) -> Figure:
    """One row of policy maps (e.g. the source policy, then checkpoints), one legend for the row.

    The maps span the spec's two ``map_dims``; in more than two state dims they show the grid's
    slice with the other dims at the centre of the state box.
    """
    on_slice = spec.map_slice(states)
    xy = states[on_slice][:, list(spec.map_dims)]
    title_lines = title.count("\n") + 1 if title else 0
    fig, axes = plt.subplots(1, len(maps), figsize=(3.6 * len(maps), 3.4 + 0.3 * title_lines), squeeze=False)
    for ax, (map_title, actions) in zip(axes[0], maps):
        drawn = policy_map(ax, xy, actions[on_slice], spec, map_title)
    if title:
        fig.suptitle(title)
    legend = {}  # every action drawn in any map of the row, once (the source map may lack some)
    for ax in axes[0]:
        for handle, label in zip(*ax.get_legend_handles_labels()):
            legend.setdefault(label, handle)
    handles, labels = list(legend.values()), list(legend)
    if labels:
        fig.legend(handles, labels, loc="lower center", ncol=len(labels), frameon=False)
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    if drawn is not None:  # one colour scale (the action bounds) for every map of the row
        fig.colorbar(drawn, ax=axes[0].tolist(), label="action (first entry)", shrink=0.8)
    return fig


def save_policy_maps(
    path: Path,
    spec: EnvSpec,
    states: np.ndarray,
    maps: list[tuple[str, np.ndarray]],
    title: str | None = None,
) -> Path:
    """:func:`policy_maps_figure` saved as a PNG."""
    return save_figure(policy_maps_figure(spec, states, maps, title), path)


Curve = tuple[np.ndarray, np.ndarray, np.ndarray]


def curves_figure(
    curves: dict[str, Curve], references: list[tuple[float, str]], x_label: str, y_label: str, title: str
) -> Figure:
    """Mean ± std bands (x, mean, std), one per label, and dashed reference levels (a source
    return, a threshold), so that every line can be read against what it is meant to reach."""
    fig, ax = plt.subplots(figsize=(7, 4.6))
    for label, (x, mean, std) in curves.items():
        (line,) = ax.plot(x, mean, label=label)
        ax.fill_between(x, mean - std, mean + std, color=line.get_color(), alpha=0.2)
    for level, label in references:
        ax.axhline(level, color="black", ls="--", lw=1, label=label)
    ax.set_xlabel(x_label)
    ax.set_ylabel(y_label)
    ax.legend(fontsize=8)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


def save_figure(fig: Figure, path: Path) -> Path:
    """Save and close: a report draws many figures, and pyplot keeps every open one alive."""
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
