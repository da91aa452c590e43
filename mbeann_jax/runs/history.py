"""A run's history in memory: one row per generation and trial, the same for every algorithm.

The driver builds the rows (the algorithm's metrics, then ``best_ever``, ``capacity`` and the
timing columns); :class:`History` is what ``run`` and ``resume`` return and what
``history.csv`` holds (:func:`append_csv`).
"""

from __future__ import annotations

import csv
import os
from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np

from mbeann_jax.formats.history_io import HISTORY_COLUMNS

TIMING_COLUMNS = (
    "time_eval",
    "time_host",
    "time_compile",
    "time_transfer",
    "compiles",
    "env_steps_executed",
)
"""Columns that depend on the machine or on the batch (not on the evolution itself)."""


class History:
    """The per-generation, per-trial statistics of a run (one row per generation and trial).

    Attributes:
        rows: dicts with the keys :attr:`columns`, in generation order.
        columns: :data:`~mbeann_jax.formats.history_io.HISTORY_COLUMNS`, then the algorithm's
            own (OpenAI-ES: ``center``, ``env_steps_total``).
    """

    def __init__(
        self, rows: Sequence[dict[str, Any]] = (), columns: Sequence[str] = HISTORY_COLUMNS
    ) -> None:
        self.rows: list[dict[str, Any]] = [dict(r) for r in rows]
        self.columns: tuple[str, ...] = tuple(columns)

    def __len__(self) -> int:
        return len(self.rows)

    def __iter__(self) -> Iterator[dict[str, Any]]:
        return iter(self.rows)

    def extended(self, rows: Sequence[dict[str, Any]]) -> History:
        """A new history of these rows and then ``rows`` (recorded rows are never changed)."""
        out = History.__new__(History)
        out.rows, out.columns = [*self.rows, *rows], self.columns
        return out

    def column(self, name: str, trial: int | None = None) -> np.ndarray:
        """One column as a (rows,) array, optionally of one trial only (in generation order).

        Args:
            name: one of :attr:`columns`.
            trial: the trial, or None for all rows.
        """
        if name not in self.columns:
            raise ValueError(f"unknown history column {name!r}")
        return np.asarray([r[name] for r in self.rows if trial is None or r["trial"] == trial])

    @property
    def trials(self) -> list[int]:
        """Trial indices present."""
        return sorted({int(r["trial"]) for r in self.rows})

    def evolution_rows(self, trial: int | None = None) -> list[dict[str, Any]]:
        """Rows without the machine-dependent columns (for comparing runs).

        Args:
            trial: only this trial (and without the ``trial`` and timing columns), or all.
        """
        drop = set(TIMING_COLUMNS) | ({"trial"} if trial is not None else set())
        return [
            {k: v for k, v in r.items() if k not in drop}
            for r in self.rows
            if trial is None or r["trial"] == trial
        ]

    def to_csv(self, path: str | os.PathLike[str]) -> None:
        """Write ``history.csv`` (header and every row)."""
        append_csv(path, self.rows, header=True, columns=self.columns)


def append_csv(
    path: str | os.PathLike[str],
    rows: Sequence[dict[str, Any]],
    header: bool = False,
    columns: Sequence[str] = HISTORY_COLUMNS,
) -> None:
    """Write history rows to ``history.csv``: the file anew with its header, or appended.

    Floats are written with ``repr`` (round-trip exact); NaN as ``nan``.

    Args:
        path: the file.
        rows: rows with the keys ``columns``.
        header: start the file with the header (replacing what it held).
        columns: the file's columns.
    """
    with open(path, "w" if header else "a", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(columns))
        if header:
            w.writeheader()
        for r in rows:
            w.writerow({k: (repr(v) if isinstance(v, float) else v) for k, v in r.items()})
