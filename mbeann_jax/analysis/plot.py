"""Figures of runs, the way the paper presents them (matplotlib).

:func:`plot_fitness` (best fitness per generation, Figs. 4, 7, 10), :func:`plot_topology` (the
best individual's size, Figs. 5, 8, 11) and :func:`plot_final` (final best fitness per trial,
Figs. 6, 9, 12), each as mean +/- std (``ddof=0``) over trials; :func:`plot_fitness_by_env_steps`
puts best-ever fitness against the env steps spent, the fair axis for algorithms whose
generations cost different numbers of steps (the OpenAI-ES baseline).

The ``runs`` argument is what :func:`mbeann_jax.analysis.curves.group_runs` reads (run
directories, ``RunData``, or histories by label); the numbers drawn come from
:mod:`mbeann_jax.analysis.curves`, the algorithms' labels and colors from
:mod:`mbeann_jax.analysis.style` (their names are importable from here too). Without a display
(and outside Jupyter) importing this module selects the Agg backend.

Example:
    >>> fig, axes = plt.subplots(1, 3, figsize=(15, 4))          # doctest: +SKIP
    >>> plot_fitness(["runs/x/mbeann", "runs/x/split-mbeann"], ax=axes[0])  # doctest: +SKIP
"""

from __future__ import annotations

import os
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

if (
    "MPLBACKEND" not in os.environ
    and not os.environ.get("DISPLAY")
    and "ipykernel" not in sys.modules
    and "matplotlib.pyplot" not in sys.modules
):
    matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402

from mbeann_jax.analysis.curves import (  # noqa: E402
    HistoryLike,
    RunsLike,
    curve_stats,
    env_step_curves,
    final_samples,
    group_runs,
    pooled_matrix,
)
from mbeann_jax.analysis.style import (  # noqa: E402
    ALGORITHM_COLORS,
    ALGORITHM_LABELS,
    ALGORITHM_ORDER,
    color_of,
    label_of,
)

__all__ = [
    "ALGORITHM_COLORS",
    "ALGORITHM_LABELS",
    "ALGORITHM_ORDER",
    "TOPOLOGY_COLUMNS",
    "HistoryLike",
    "RunsLike",
    "color_of",
    "curve_stats",
    "env_step_curves",
    "final_samples",
    "group_runs",
    "label_of",
    "plot_curves",
    "plot_final",
    "plot_fitness",
    "plot_fitness_by_env_steps",
    "plot_reevaluation",
    "plot_run_summary",
    "plot_topology",
    "pooled_matrix",
    "save_figure",
]

TOPOLOGY_COLUMNS: dict[str, str] = {
    "best_hidden": "hidden nodes",
    "best_links": "links",
    "best_operons": "operons",
}
"""Topology-size columns of ``history.csv`` (of the best individual) and their axis labels."""


def _new_ax(ax: Axes | None, figsize: tuple[float, float] = (6.4, 4.2)) -> Axes:
    if ax is not None:
        return ax
    _, ax = plt.subplots(figsize=figsize)
    return ax


# ---------------------------------------------------------------------------------- curves


def plot_curves(
    runs: RunsLike,
    column: str = "best",
    ax: Axes | None = None,
    ylabel: str | None = None,
    title: str | None = None,
    band: bool = True,
) -> Axes:
    """Mean over trials of one history column per generation, with a mean +/- std band.

    Args:
        runs: see :func:`~mbeann_jax.analysis.curves.group_runs`.
        column: the history column.
        ax: the axes to draw into (a new figure if None).
        ylabel: the y label (the column name if None).
        title: the axes title.
        band: draw the +/- one standard deviation band.

    Returns:
        The axes.
    """
    ax = _new_ax(ax)
    _mean_lines(ax, curve_stats(runs, column), "generation", band, title)
    ax.set_xlabel("generation")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_ylabel(ylabel or column)
    return ax


def _mean_lines(
    ax: Axes, curves: Mapping[str, Mapping[str, np.ndarray]], x: str, band: bool, title: str | None
) -> None:
    """One mean line per algorithm (legend: its trials), a +/- std band, grid and title."""
    for i, (label, c) in enumerate(curves.items()):
        color = color_of(label, i)
        n_max = int(c["n"].max()) if c["n"].size else 0
        ax.plot(c[x], c["mean"], color=color, lw=1.6, label=f"{label_of(label)} ({n_max})")
        if band:
            lo, hi = c["mean"] - c["std"], c["mean"] + c["std"]
            ax.fill_between(c[x], lo, hi, color=color, alpha=0.2, lw=0)
    if title:
        ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize="small", title="algorithm (trials)", title_fontsize="small")


def plot_fitness_by_env_steps(
    runs: RunsLike, ax: Axes | None = None, title: str | None = None, band: bool = True
) -> Axes:
    """Best-ever fitness against environment steps (:func:`env_step_curves`), mean +/- std.

    Args:
        runs: see :func:`~mbeann_jax.analysis.curves.group_runs`.
        ax: the axes (a new figure if None).
        title: the axes title.
        band: draw the +/- one standard deviation band.

    Returns:
        The axes.
    """
    ax = _new_ax(ax)
    _mean_lines(ax, env_step_curves(runs), "steps", band, title)
    ax.set_xlabel("environment steps per trial")
    ax.set_ylabel("best fitness so far")
    return ax


def plot_fitness(runs: RunsLike, ax: Axes | None = None, title: str | None = None) -> Axes:
    """Best fitness in the population per generation, mean +/- std over trials.

    Args:
        runs: see :func:`~mbeann_jax.analysis.curves.group_runs`.
        ax: the axes (a new figure if None).
        title: the axes title.

    Returns:
        The axes.
    """
    return plot_curves(runs, "best", ax=ax, ylabel="best fitness", title=title)


def plot_topology(
    runs: RunsLike,
    column: str = "best_hidden",
    ax: Axes | None = None,
    title: str | None = None,
) -> Axes:
    """Topology size of each generation's best individual, mean +/- std over trials.

    Args:
        runs: see :func:`~mbeann_jax.analysis.curves.group_runs`.
        column: ``"best_hidden"``, ``"best_links"`` or ``"best_operons"``.
        ax: the axes (a new figure if None).
        title: the axes title.

    Returns:
        The axes.
    """
    if column not in TOPOLOGY_COLUMNS:
        raise ValueError(f"column must be one of {sorted(TOPOLOGY_COLUMNS)}, got {column!r}")
    ax = plot_curves(
        runs, column, ax=ax, ylabel=f"{TOPOLOGY_COLUMNS[column]} of the best", title=title
    )
    ax.yaxis.set_major_locator(MaxNLocator(integer=True))
    if column == "best_hidden":
        ax.set_ylim(bottom=0)
    return ax


def plot_final(
    runs: RunsLike,
    column: str = "best",
    ax: Axes | None = None,
    title: str | None = None,
    seed: int = 0,
) -> Axes:
    """Final-generation best fitness of every trial: box plot plus jittered points.

    Args:
        runs: see :func:`~mbeann_jax.analysis.curves.group_runs`.
        column: the column (``"best"`` by default).
        ax: the axes (a new figure if None).
        title: the axes title.
        seed: seed of the horizontal jitter of the points.

    Returns:
        The axes.
    """
    ax = _new_ax(ax)
    ylabel = "final best fitness" if column == "best" else column
    return _box_strip(ax, final_samples(runs, column), ylabel, title, seed)


def _box_strip(
    ax: Axes, samples: Mapping[str, np.ndarray], ylabel: str, title: str | None, seed: int
) -> Axes:
    """One box per algorithm (no fliers) with its values as jittered points on top."""
    labels = list(samples)
    data = [np.asarray(samples[k], dtype=float) for k in labels]
    ax.boxplot(
        data,
        positions=np.arange(1, len(labels) + 1),
        widths=0.5,
        showfliers=False,
        medianprops={"color": "black"},
    )
    rng = np.random.default_rng(seed)
    for i, (label, vals) in enumerate(zip(labels, data, strict=True), start=1):
        x = i + rng.uniform(-0.12, 0.12, vals.size)
        ax.scatter(x, vals, s=18, color=color_of(label, i - 1), alpha=0.8, zorder=3)
    ax.set_xticks(np.arange(1, len(labels) + 1))
    ax.set_xticklabels([label_of(k) for k in labels], rotation=15)
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title)
    ax.grid(alpha=0.3, axis="y")
    return ax


def plot_reevaluation(
    replays: Mapping[str, Sequence[Mapping[str, Any]]],
    episodes: int,
    title: str | None = None,
    seed: int = 0,
) -> plt.Figure:
    """Each trial's champion: its fitness (one episode) against its mean return over many.

    The left panel plots every champion's fitness against its mean re-evaluated return, with
    the diagonal where the two agree: how far below it a champion falls is the luck of the
    episode that crowned it. The right panel is the box plot of the mean returns, one value per
    trial, the re-evaluated counterpart of :func:`plot_final`.

    Args:
        replays: algorithm -> one record per trial with ``"fitness"`` and ``"gym_mean"`` (what
            :func:`mbeann_jax.analysis.replay.replay_trial_champions` returns); a record without a
            fitness is left out of the left panel only.
        episodes: the episodes each mean is over (for the labels).
        title: the figure title (e.g. the task name).
        seed: seed of the horizontal jitter of the right panel's points.

    Returns:
        The figure.

    Raises:
        ValueError: if no algorithm has a record.
    """
    replays = {a: list(rs) for a, rs in replays.items() if len(rs)}
    if not replays:
        raise ValueError("plot_reevaluation needs at least one trial's replay")
    fig, (left, right) = plt.subplots(1, 2, figsize=(11.5, 4.2))
    lo, hi = np.inf, -np.inf
    for i, (alg, records) in enumerate(replays.items()):
        pairs = np.array(
            [(r["fitness"], r["gym_mean"]) for r in records if r.get("fitness") is not None],
            dtype=float,
        ).reshape(-1, 2)
        if pairs.size:
            left.scatter(*pairs.T, s=22, color=color_of(alg, i), alpha=0.8, label=label_of(alg))
            lo, hi = min(lo, pairs.min()), max(hi, pairs.max())
    if np.isfinite(lo):
        left.plot([lo, hi], [lo, hi], color="grey", lw=1, ls="--", label="return = fitness")
        left.legend(fontsize=8)
    left.set_xlabel("fitness (the one episode that crowned it)")
    left.set_ylabel(f"mean return over {episodes} episodes")
    left.set_title("each trial's best-ever champion")
    left.grid(alpha=0.3)
    means = {a: np.array([r["gym_mean"] for r in rs], dtype=float) for a, rs in replays.items()}
    title_right = "mean return of each trial's champion"
    _box_strip(right, means, f"mean return over {episodes} episodes", title_right, seed)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig


def plot_run_summary(runs: RunsLike, title: str | None = None) -> plt.Figure:
    """The three paper panels side by side: fitness, hidden nodes and links, final box plot.

    Args:
        runs: see :func:`~mbeann_jax.analysis.curves.group_runs`.
        title: the figure title (e.g. the task name).

    Returns:
        The figure.
    """
    fig, axes = plt.subplots(1, 4, figsize=(20, 4.2))
    plot_fitness(runs, ax=axes[0])
    plot_topology(runs, "best_hidden", ax=axes[1])
    plot_topology(runs, "best_links", ax=axes[2])
    plot_final(runs, ax=axes[3])
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig


def save_figure(fig: plt.Figure, path: str | os.PathLike[str], dpi: int = 110) -> Path:
    """Save a figure as PNG (creating the parent directory) and close it.

    Args:
        fig: the figure.
        path: the file to write.
        dpi: resolution.

    Returns:
        The path written.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi, bbox_inches="tight")
    plt.close(fig)
    return path
