"""Read run directories for figures and statistics: ``history.csv`` and ``config.json``.

:data:`HISTORY_COLUMNS` are the columns of every run's ``history.csv``; :func:`read_history`
loads one into numpy arrays (no pandas) and :func:`load_run` a run directory into a
:class:`RunData` with its per-generation views (:meth:`RunData.matrix`, :meth:`RunData.final_best`).
"""

from __future__ import annotations

import csv
import dataclasses
import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from mbeann_jax.formats.champion import load_champion  # noqa: F401  (the one champion reader)
from mbeann_jax.formats.files import FileError, read_csv, read_json

DOCUMENTED_COLUMNS: tuple[str, ...] = (
    "generation",
    "trial",
    "seed",
    "best",
    "mean",
    "std",
    "min",
    "best_hidden",
    "best_links",
    "best_operons",
    "mean_hidden",
    "mean_links",
    "mean_operons",
    "env_steps",
    "env_steps_executed",
    "time_eval",
    "time_host",
    "time_compile",
    "time_transfer",
)
"""The documented columns of ``history.csv``, in order (``docs/architecture.md``).

``env_steps`` is the env steps a trial's episodes of the generation took; ``env_steps_executed``
the env steps the device computed for them: equal on the native MuJoCo and the function
backends; on MJX each evaluator call's executed steps (padding and finished lanes included)
split evenly over the call's episodes, so that the rows of all runs that shared a call add up
to the call's executed steps (the rule: ``docs/formats.md``, "history.csv: env steps taken
and executed"; :meth:`mbeann_jax.evaluation.interface.EvalResult.executed_by_episode`). A
history written before the column existed has it empty (NaN when read) on those rows."""

HISTORY_COLUMNS: tuple[str, ...] = (
    *DOCUMENTED_COLUMNS,
    "n_diverged",
    "best_ever",
    "capacity",
    "compiles",
)
"""The columns of every run's ``history.csv``, in order: the documented ones, then
``n_diverged``, ``best_ever``, ``capacity`` and ``compiles``; an algorithm may add its own
after them (OpenAI-ES: ``center``, ``env_steps_total``)."""

REQUIRED_COLUMNS: tuple[str, ...] = ("generation", "trial", "best")
"""Columns the figures and statistics cannot do without."""

_INT_COLUMNS = ("generation", "trial", "seed")

History = dict[str, np.ndarray]
"""A loaded ``history.csv``: column name -> (rows,) array (int64 or float64)."""


def read_history(path: str | os.PathLike[str]) -> History:
    """Load a ``history.csv`` file.

    Integer columns (``generation``, ``trial``, ``seed``) become int64, every other column
    float64 (an empty cell becomes NaN). Unknown extra columns are kept.

    Args:
        path: the CSV file.

    Returns:
        A dict column -> (rows,) array.

    Raises:
        ValueError: if the file has no header or lacks a required column.
        FileError: if a cell is not a number (the message names the file, the row and the
            column); a ValueError too.
        FileNotFoundError: if the file does not exist.
    """
    path = Path(path)
    header, rows = read_csv(path)  # a last row cut off mid-write is dropped, with a warning
    if not header:
        raise ValueError(f"{path} is empty (no header row)")
    header = [h.strip() for h in header]
    missing = [c for c in REQUIRED_COLUMNS if c not in header]
    if missing:
        raise ValueError(f"{path} lacks the column(s) {missing}; header is {header}")
    out: History = {}
    for j, name in enumerate(header):
        cells = [r[j].strip() if j < len(r) else "" for r in rows]
        values = [_cell(path, i + 1, name, c) for i, c in enumerate(cells)]
        out[name] = np.array(values, dtype=np.int64 if name in _INT_COLUMNS else np.float64)
    return out


def _cell(path: Path, row: int, name: str, cell: str) -> int | float:
    """One ``history.csv`` cell: an int in the integer columns (empty: -1), else a float
    (empty: NaN); not a number, a :class:`~mbeann_jax.formats.files.FileError` naming the
    file, the row (counted after the header) and the column."""
    whole = name in _INT_COLUMNS
    if not cell:
        return -1 if whole else np.nan
    try:
        return int(float(cell)) if whole else float(cell)
    except (ValueError, OverflowError):
        kind = "an integer" if whole else "a number"
        raise FileError(
            path, f"row {row} (after the header), column {name!r}: {cell!r} is not {kind}"
        ) from None


def history_from_rows(rows: Iterable[Mapping[str, Any]]) -> History:
    """Column arrays from row dicts (e.g. the ``rows`` of ``mbeann_jax.runs.evolution.History``).

    Args:
        rows: one mapping per (generation, trial) with at least the required columns.

    Returns:
        A dict column -> (rows,) array, like :func:`read_history`.

    Raises:
        ValueError: if a required column is missing.
    """
    rows = list(rows)
    names = list(rows[0]) if rows else list(REQUIRED_COLUMNS)
    missing = [c for c in REQUIRED_COLUMNS if c not in names]
    if missing:
        raise ValueError(f"history rows lack the column(s) {missing}")
    out: History = {}
    for name in names:
        if name.startswith("_"):
            continue
        vals = [r.get(name) for r in rows]
        if name in _INT_COLUMNS:
            out[name] = np.array([int(v) for v in vals], dtype=np.int64)
        else:
            try:
                out[name] = np.array(
                    [np.nan if v is None or v == "" else float(v) for v in vals], dtype=np.float64
                )
            except (TypeError, ValueError):
                continue  # a non-numeric extra column: not needed for the figures
    return out


def write_history(path: str | os.PathLike[str], history: Mapping[str, Iterable[Any]]) -> None:
    """Write a history dict as CSV (the documented columns first, extra ones after).

    Used by tests and tools that build synthetic histories.

    Args:
        path: the CSV file to write.
        history: column name -> values (all of the same length).
    """
    cols = [c for c in HISTORY_COLUMNS if c in history] + [
        c for c in history if c not in HISTORY_COLUMNS
    ]
    arrays = [np.asarray(list(history[c])) for c in cols]
    n = {a.shape[0] for a in arrays}
    if len(n) > 1:
        raise ValueError(
            "history columns have different lengths: "
            f"{ {c: a.shape[0] for c, a in zip(cols, arrays, strict=True)} }"
        )
    with Path(path).open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(cols)
        for i in range(arrays[0].shape[0] if arrays else 0):
            w.writerow([a[i].item() for a in arrays])


def _find(config: Mapping[str, Any], key: str) -> Any:
    """``config[key]``, looking one level into nested dicts if needed (None if absent)."""
    if key in config:
        return config[key]
    for v in config.values():
        if isinstance(v, Mapping) and key in v:
            return v[key]
    return None


@dataclasses.dataclass
class RunData:
    """One run directory, loaded.

    Attributes:
        path: the run directory.
        config: the parsed ``config.json`` (empty dict if the file is missing).
        task: the task name (``config["task"]``).
        algorithm: the algorithm name (``config["algorithm"]``, else the directory name).
        history: the loaded ``history.csv``.
    """

    path: Path
    config: dict[str, Any]
    task: str
    algorithm: str
    history: History

    def setting(self, key: str, default: Any = None) -> Any:
        """One run setting from ``config.json`` (top level or one level down), or ``default``."""
        value = _find(self.config, key)
        return default if value is None else value

    @property
    def trials(self) -> np.ndarray:
        """Sorted distinct trial indices present in the history."""
        return np.unique(self.history["trial"])

    @property
    def generations(self) -> np.ndarray:
        """Sorted distinct generation indices present in the history."""
        return np.unique(self.history["generation"])

    def matrix(self, column: str) -> tuple[np.ndarray, np.ndarray]:
        """One column as a (trials, generations) matrix.

        Args:
            column: a history column, e.g. ``"best"`` or ``"best_hidden"``.

        Returns:
            ``(generations (G,), values (T, G))``; a missing (trial, generation) cell is NaN.
        """
        return history_matrix(self.history, column)

    def final_best(self, column: str = "best") -> np.ndarray:
        """The value of ``column`` in the last recorded generation of every trial.

        Args:
            column: the column (default ``"best"``: the best fitness of the final generation,
                the quantity the paper's box plots and tests use).

        Returns:
            (T,) array, one value per trial, in trial order.
        """
        return final_values(self.history, column)

    def champion_path(self, trial: int = 0, generation: int | None = None) -> Path:
        """Path of a champion file (the best-ever one when ``generation`` is None).

        Args:
            trial: the trial index.
            generation: the generation, or None for ``trial{k:02d}_best.json``.

        Returns:
            The path (not checked for existence).
        """
        name = (
            f"trial{trial:02d}_best.json"
            if generation is None
            else f"trial{trial:02d}_gen{generation:04d}.json"
        )
        return self.path / "champions" / name

    def champion(self, trial: int = 0, generation: int | None = None) -> dict[str, Any]:
        """Load a champion file (see :func:`load_champion`).

        Args:
            trial: the trial index.
            generation: the generation, or None for the best-ever champion of the trial.

        Returns:
            The champion dict with ``"genome"`` as a ``Genome``.
        """
        return load_champion(self.champion_path(trial, generation))


def history_matrix(history: Mapping[str, np.ndarray], column: str) -> tuple[np.ndarray, np.ndarray]:
    """One history column as a (trials, generations) matrix.

    Args:
        history: a loaded history (``read_history``) or any dict with ``generation``,
            ``trial`` and ``column`` arrays.
        column: the column to pivot.

    Returns:
        ``(generations (G,), values (T, G))`` with NaN where a (trial, generation) is missing.

    Raises:
        ValueError: if the column is absent.
    """
    if column not in history:
        raise ValueError(f"history has no column {column!r}; columns are {sorted(history)}")
    gen = np.asarray(history["generation"], dtype=np.int64)
    trial = np.asarray(history["trial"], dtype=np.int64)
    vals = np.asarray(history[column], dtype=np.float64)
    gens, gi = np.unique(gen, return_inverse=True)
    trials, ti = np.unique(trial, return_inverse=True)
    out = np.full((trials.size, gens.size), np.nan)
    out[ti, gi] = vals
    return gens, out


def final_values(history: Mapping[str, np.ndarray], column: str = "best") -> np.ndarray:
    """The value of ``column`` at each trial's last recorded generation.

    Args:
        history: a loaded history.
        column: the column.

    Returns:
        (T,) array in trial order.
    """
    _, m = history_matrix(history, column)
    out = np.empty(m.shape[0])
    for k, row in enumerate(m):
        ok = np.flatnonzero(~np.isnan(row))
        out[k] = row[ok[-1]] if ok.size else np.nan
    return out


def run_difference(saved: Mapping[str, Any], wanted: Mapping[str, Any]) -> list[str]:
    """What differs between a run directory's record and a requested run, setting by setting.

    Both are ``config.json``-style dicts: a ``"config"`` dict of settings plus top-level items
    (``trials``, ``seed``, ...). The config's settings are compared first (sorted by name),
    then the top-level items of ``wanted`` in their order.

    Args:
        saved: what the run directory holds (a non-dict ``"config"`` counts as empty).
        wanted: what is requested.

    Returns:
        ``"key: <saved> in the run, <wanted> requested"`` for every difference.
    """
    got = saved.get("config", {})
    got = got if isinstance(got, Mapping) else {}
    want = wanted.get("config", {})
    diff = [
        f"{k}: {got.get(k)!r} in the run, {want.get(k)!r} requested"
        for k in sorted(set(got) | set(want))
        if got.get(k) != want.get(k)
    ]
    diff += [
        f"{k}: {saved.get(k)!r} in the run, {v!r} requested"
        for k, v in wanted.items()
        if k != "config" and saved.get(k) != v
    ]
    return diff


def check_same_run(
    path: str | os.PathLike[str], saved: Mapping[str, Any], wanted: Mapping[str, Any]
) -> None:
    """Raise ``ValueError`` naming each difference (:func:`run_difference`) if there is one.

    Args:
        path: the run directory (for the message).
        saved: its record.
        wanted: the requested run.
    """
    diff = run_difference(saved, wanted)
    if diff:
        raise ValueError(
            f"{path} holds a different run than requested ({'; '.join(diff)}); use another "
            "output directory or the same settings"
        )


def load_config(run_dir: str | os.PathLike[str]) -> dict[str, Any]:
    """Parse ``config.json`` of a run directory (empty dict if there is none).

    Args:
        run_dir: the run directory.

    Returns:
        The configuration dict.
    """
    p = Path(run_dir) / "config.json"
    if not p.exists():
        return {}
    return read_json(p, "a run's config.json (a JSON object)")


def load_run(run_dir: str | os.PathLike[str]) -> RunData:
    """Load a run directory's configuration and history.

    Args:
        run_dir: a directory holding ``history.csv`` (and normally ``config.json``).

    Returns:
        The :class:`RunData`.

    Raises:
        FileNotFoundError: if the directory or its ``history.csv`` is missing.
    """
    path = Path(run_dir)
    if not path.is_dir():
        raise FileNotFoundError(f"run directory {path} does not exist")
    hist_path = path / "history.csv"
    if not hist_path.exists():
        raise FileNotFoundError(f"{path} has no history.csv (not a run directory, or not started)")
    config = load_config(path)
    task = _find(config, "task")
    algorithm = _find(config, "algorithm")
    return RunData(
        path=path,
        config=config,
        task=str(task) if task is not None else "unknown-task",
        algorithm=str(algorithm) if algorithm is not None else path.name,
        history=read_history(hist_path),
    )
