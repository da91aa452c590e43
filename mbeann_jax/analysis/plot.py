"""Figures of runs, the way the paper presents them (matplotlib).

:func:`plot_fitness` (best fitness per generation, Figs. 4, 7, 10), :func:`plot_topology` (the
best individual's size, Figs. 5, 8, 11) and :func:`plot_final` (final best fitness per trial,
Figs. 6, 9, 12), each as mean +/- std (``ddof=0``) over trials; :func:`plot_fitness_by_env_steps`
puts best-ever fitness against the env steps spent, the fair axis for algorithms whose
generations cost different numbers of steps (the OpenAI-ES baseline).

The ``runs`` argument is a sequence of run directories or
:class:`~mbeann_jax.formats.history_io.RunData` (labelled by algorithm; runs of one algorithm
are pooled), or a mapping ``label -> history`` (a ``history.csv`` dict, a ``RunData``, a
``History``, a run directory, or a list of those), or one history (labelled ``"run"``). Without
a display (and outside Jupyter) importing this module selects the Agg backend.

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

from mbeann_jax.formats.history_io import (  # noqa: E402
    RunData,
    history_from_rows,
    history_matrix,
    load_run,
)

ALGORITHM_ORDER: tuple[str, ...] = (
    "mbeann",
    "in-mbeann",
    "split-mbeann",
    "split-mbeann-2",
    "openai-es",
)
"""The paper's algorithms, then our fixed-topology OpenAI-ES baseline, in figure order."""

ALGORITHM_LABELS: dict[str, str] = {
    "mbeann": "MBEANN",
    "in-mbeann": "IN-MBEANN",
    "split-mbeann": "SPLIT-MBEANN",
    "split-mbeann-2": "SPLIT-MBEANN-2",
    "openai-es": "OpenAI-ES (fixed topology)",
}
"""Display names of the paper's algorithms."""

ALGORITHM_COLORS: dict[str, str] = {
    "mbeann": "tab:blue",
    "in-mbeann": "tab:orange",
    "split-mbeann": "tab:green",
    "split-mbeann-2": "tab:red",
    "openai-es": "tab:gray",
}
"""Fixed colors, so that an algorithm has the same color in every figure."""

TOPOLOGY_COLUMNS: dict[str, str] = {
    "best_hidden": "hidden nodes",
    "best_links": "links",
    "best_operons": "operons",
}
"""Topology-size columns of ``history.csv`` (of the best individual) and their axis labels."""

HistoryLike = Mapping[str, np.ndarray] | RunData | str | os.PathLike
RunsLike = Sequence[RunData | str | os.PathLike] | Mapping[str, Any]


# ---------------------------------------------------------------------------------- data


def _as_history(item: HistoryLike) -> Mapping[str, np.ndarray]:
    if isinstance(item, RunData):
        return item.history
    if isinstance(item, (str, os.PathLike)):
        return load_run(item).history
    if isinstance(item, Mapping):
        return item
    if isinstance(getattr(item, "rows", None), list):  # mbeann_jax.runs.evolution.History
        return history_from_rows(item.rows)
    raise ValueError(
        f"cannot read a history from {type(item).__name__}: pass a run directory, a RunData "
        "or a dict of history.csv columns"
    )


def group_runs(runs: RunsLike) -> dict[str, list[Mapping[str, np.ndarray]]]:
    """Normalize the ``runs`` argument to ``label -> list of histories``.

    Args:
        runs: see the module docstring.

    Returns:
        An ordered dict: the paper's algorithms first (in :data:`ALGORITHM_ORDER`), then any
        other label in the order first seen.

    Raises:
        ValueError: if ``runs`` is empty or holds something that is not a history.
    """
    groups: dict[str, list[Mapping[str, np.ndarray]]] = {}
    if isinstance(runs, Mapping) and isinstance(runs.get("generation"), np.ndarray):
        return {"run": [runs]}  # one unlabelled history dict
    if isinstance(getattr(runs, "rows", None), list):
        return {"run": [_as_history(runs)]}  # one unlabelled engine History
    if isinstance(runs, Mapping):
        for label, value in runs.items():
            items = value if isinstance(value, (list, tuple)) else [value]
            groups.setdefault(str(label), []).extend(_as_history(v) for v in items)
    elif isinstance(runs, (str, os.PathLike, RunData)):
        return group_runs([runs])
    else:
        for item in runs:
            if not isinstance(item, (RunData, str, os.PathLike)):
                raise ValueError(
                    "a sequence of runs must hold run directories or RunData; label histories "
                    "with a dict instead: {'split-mbeann': history}"
                )
            run = item if isinstance(item, RunData) else load_run(item)
            groups.setdefault(run.algorithm, []).append(run.history)
    if not groups:
        raise ValueError("no runs given")
    order = [a for a in ALGORITHM_ORDER if a in groups] + [
        a for a in groups if a not in ALGORITHM_ORDER
    ]
    return {a: groups[a] for a in order}


def pooled_matrix(
    histories: Sequence[Mapping[str, np.ndarray]], column: str
) -> tuple[np.ndarray, np.ndarray]:
    """Stack the trials of several histories into one (trials, generations) matrix.

    Args:
        histories: loaded histories (e.g. several runs of one algorithm).
        column: the column.

    Returns:
        ``(generations (G,), values (T, G))`` over the union of generations (NaN where missing).
    """
    mats = [history_matrix(h, column) for h in histories]
    gens = np.unique(np.concatenate([g for g, _ in mats]))
    rows = []
    for g, m in mats:
        full = np.full((m.shape[0], gens.size), np.nan)
        full[:, np.searchsorted(gens, g)] = m
        rows.append(full)
    return gens, np.concatenate(rows, axis=0)


def curve_stats(runs: RunsLike, column: str = "best") -> dict[str, dict[str, np.ndarray]]:
    """Mean and standard deviation over trials of one column, per generation and algorithm.

    Args:
        runs: see the module docstring.
        column: the history column (``"best"``, ``"best_hidden"``, ...).

    Returns:
        ``label -> {"generation", "mean", "std", "n"}`` arrays of shape (G,) (``n`` is the
        number of trials with a value at that generation).
    """
    out = {}
    for label, hists in group_runs(runs).items():
        gens, m = pooled_matrix(hists, column)
        n = np.sum(~np.isnan(m), axis=0)
        denom = np.maximum(n, 1)
        mean = np.where(n > 0, np.nansum(m, axis=0) / denom, np.nan)
        var = np.where(n > 0, np.nansum((m - mean) ** 2, axis=0) / denom, np.nan)
        out[label] = {"generation": gens, "mean": mean, "std": np.sqrt(var), "n": n}
    return out


def final_samples(runs: RunsLike, column: str = "best") -> dict[str, np.ndarray]:
    """The final-generation value of ``column`` for every trial, per algorithm.

    Args:
        runs: see the module docstring.
        column: the column (``"best"``: the final best fitness the paper tests).

    Returns:
        ``label -> (T,)`` array (trials of pooled runs concatenated).
    """
    out = {}
    for label, hists in group_runs(runs).items():
        _, m = pooled_matrix(hists, column)
        vals = []
        for row in m:
            ok = np.flatnonzero(~np.isnan(row))
            if ok.size:
                vals.append(row[ok[-1]])
        out[label] = np.asarray(vals, dtype=np.float64)
    return out


def label_of(name: str) -> str:
    """Display name of an algorithm (``split-mbeann`` -> ``SPLIT-MBEANN``).

    Args:
        name: the algorithm's registry name.

    Returns:
        The display name (the name itself when unknown).
    """
    return ALGORITHM_LABELS.get(name, name)


def color_of(name: str, index: int = 0) -> str:
    """The fixed color of an algorithm (a color cycle entry for unknown names).

    Args:
        name: the algorithm's registry name.
        index: position of the algorithm in the figure, used for unknown names.

    Returns:
        A matplotlib color.
    """
    if name in ALGORITHM_COLORS:
        return ALGORITHM_COLORS[name]
    return f"C{(index + 4) % 10}"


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
        runs: see the module docstring.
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


def env_step_curves(
    runs: RunsLike, points: int = 200, column: str = "best"
) -> dict[str, dict[str, np.ndarray]]:
    """Best-ever fitness against cumulative environment steps, mean and std over trials.

    Each trial's curve is the running maximum of ``column`` against the cumulative sum of its
    ``env_steps`` (a step function: the value after a generation holds until the next one);
    the trials are sampled on a common grid of ``points`` step counts from 0 to the largest
    total. ``n`` counts the trials with a value at a grid point (those past their first
    generation and not yet past their last); the mean and std are given only where all of an
    algorithm's trials have one, so the curve never jumps because a trial has ended.

    Args:
        runs: see the module docstring (histories need ``env_steps`` and ``column``).
        points: grid size.
        column: the fitness column.

    Returns:
        ``label -> {"steps", "mean", "std", "n"}`` arrays of shape (points,); the mean and
        std are NaN where not every trial has a value.
    """
    if points < 2:
        raise ValueError(f"points must be >= 2, got {points}")
    curves = {}
    for label, hists in group_runs(runs).items():
        _, steps = pooled_matrix(hists, "env_steps")
        _, fit = pooled_matrix(hists, column)
        per_trial = []
        for st, f in zip(steps, fit, strict=True):
            ok = ~np.isnan(st) & ~np.isnan(f)
            if ok.any():
                cum = np.cumsum(st[ok])
                per_trial.append((cum, np.maximum.accumulate(f[ok])))
        curves[label] = per_trial
    top = max((c[-1] for pts in curves.values() for c, _ in pts), default=0.0)
    grid = np.linspace(0.0, float(top), points)
    out = {}
    for label, per_trial in curves.items():
        m = np.full((len(per_trial), points), np.nan)
        for i, (cum, best) in enumerate(per_trial):
            # The value after the last generation whose cumulative steps are <= the grid point.
            idx = np.searchsorted(cum, grid, side="right") - 1
            m[i] = np.where((idx >= 0) & (grid <= cum[-1]), best[np.maximum(idx, 0)], np.nan)
        n = np.sum(~np.isnan(m), axis=0)
        full = n == len(per_trial)  # a mean over fewer trials would jump as trials end
        filled = np.where(full, m, 0.0)  # columns that are not full are masked out below
        if per_trial:
            mean = np.where(full, filled.mean(axis=0), np.nan)
            var = np.where(full, ((filled - np.nan_to_num(mean)) ** 2).mean(axis=0), np.nan)
        else:
            mean = var = np.full(points, np.nan)
        out[label] = {"steps": grid, "mean": mean, "std": np.sqrt(var), "n": n}
    return out


def plot_fitness_by_env_steps(
    runs: RunsLike, ax: Axes | None = None, title: str | None = None, band: bool = True
) -> Axes:
    """Best-ever fitness against environment steps (:func:`env_step_curves`), mean +/- std.

    Args:
        runs: see the module docstring.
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
        runs: see the module docstring.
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
        runs: see the module docstring.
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
        runs: see the module docstring.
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
        runs: see the module docstring.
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
