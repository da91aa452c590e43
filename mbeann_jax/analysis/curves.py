"""The numbers behind the run figures: trials pooled per algorithm, mean and std over trials.

:func:`group_runs` reads the ``runs`` argument of every function here and in
:mod:`mbeann_jax.analysis.plot`: a sequence of run directories or
:class:`~mbeann_jax.formats.history_io.RunData` (labelled by algorithm; runs of one algorithm
are pooled), or a mapping ``label -> history`` (a ``history.csv`` dict, a ``RunData``, a
``History``, a run directory, or a list of those), or one history (labelled ``"run"``).
:func:`curve_stats` (per generation), :func:`final_samples` (per trial) and
:func:`env_step_curves` (against the env steps spent) compute what the figures draw; the
statistics are over trials, std with ``ddof=0``. No matplotlib here.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from mbeann_jax.analysis.style import ALGORITHM_ORDER
from mbeann_jax.formats.history_io import RunData, history_from_rows, history_matrix, load_run

__all__ = [
    "HistoryLike",
    "RunsLike",
    "curve_stats",
    "env_step_curves",
    "final_samples",
    "group_runs",
    "pooled_matrix",
]

HistoryLike = Mapping[str, np.ndarray] | RunData | str | os.PathLike
RunsLike = Sequence[RunData | str | os.PathLike] | Mapping[str, Any]


def _as_history(item: HistoryLike) -> Mapping[str, np.ndarray]:
    """One history as a dict of ``history.csv`` columns (see :data:`HistoryLike`)."""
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
        runs: see :func:`group_runs`.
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
        runs: see :func:`group_runs`.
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
        runs: see :func:`group_runs` (histories need ``env_steps`` and ``column``).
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
