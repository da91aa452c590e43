"""Callbacks for the generation loop that write what a run does where a user looks at it.

:class:`TensorBoardCallback` writes every generation's history columns as TensorBoard scalars,
one event folder per run and trial (``--tensorboard DIR``); it needs ``tensorboardX``, imported
only when a writer is made. Usage: ``docs/callbacks.md``.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from mbeann_jax.runs.driver import Generation

SCALARS: tuple[str, ...] = (
    "best",
    "mean",
    "std",
    "min",
    "best_ever",
    "best_hidden",
    "best_links",
    "mean_hidden",
    "mean_links",
    "n_diverged",
    "env_steps",
    "center",
    "env_steps_total",
    "time_eval",
)
"""The history columns :class:`TensorBoardCallback` writes by default, where a row has them
(``best_hidden`` ... ``mean_links`` are MBEANN's network sizes, ``center`` and
``env_steps_total`` the OpenAI-ES baseline's)."""


class TensorBoardCallback:
    """A callback that writes every generation's history rows as TensorBoard scalars.

    Each run gets a folder ``logdir/<run name>`` (a second run of the same name, e.g. two
    in-memory runs of one algorithm in ``run_together``, ``<run name>-<index>``), each trial
    a subfolder ``trial00``, ``trial01``, ... with one event file per writer, so TensorBoard
    draws the trials of a run as lines of one chart per column. A scalar's tag is the column
    name, its step the generation, its value the one ``history.csv`` holds. The writers are
    flushed after every generation and closed when their run is done or by :meth:`close`
    (also on leaving a ``with`` block). A resumed run appends new event files beside the old.

    The callback never asks to stop.

    Args:
        logdir: the folder of the event files (made if missing).
        scalars: the history columns to write (default :data:`SCALARS`); a column a row
            lacks is left out of that row.

    Raises:
        ImportError: when ``tensorboardX`` is not installed (the message says how to get it).
        TypeError: ``scalars`` not a sequence of column names.
    """

    def __init__(
        self, logdir: str | os.PathLike[str], scalars: tuple[str, ...] | list[str] = SCALARS
    ) -> None:
        try:
            from tensorboardX import SummaryWriter  # optional: only for a writer
        except ImportError as e:  # pragma: no cover - tensorboardX comes with brax
            raise ImportError(
                "TensorBoardCallback needs tensorboardX: pip install tensorboardX "
                "(or mbeann-jax[tensorboard])"
            ) from e
        if isinstance(scalars, str) or not all(isinstance(c, str) for c in scalars):
            raise TypeError(f"scalars must be a sequence of history column names, got {scalars!r}")
        self._summary_writer = SummaryWriter
        self.logdir = Path(logdir)
        self.scalars = tuple(scalars)
        self._folders: dict[int, str] = {}  # run index -> its folder name
        self._writers: dict[tuple[int, int], Any] = {}  # (run index, trial) -> writer

    def folder(self, generation: Generation) -> Path:
        """The event folder of a run (``logdir/<run name>``, made unique per run index).

        Args:
            generation: a record of the run.

        Returns:
            The folder of its trials' subfolders.
        """
        name = self._folders.get(generation.index)
        if name is None:
            name = generation.name
            if name in self._folders.values():
                name = f"{name}-{generation.index}"
            self._folders[generation.index] = name
        return self.logdir / name

    def __call__(self, generation: Generation) -> None:
        """Write the generation's rows (one scalar per column and trial) and flush them."""
        for row in generation.rows:
            trial = int(row["trial"])
            key = (generation.index, trial)
            writer = self._writers.get(key)
            if writer is None:
                path = self.folder(generation) / f"trial{trial:02d}"
                writer = self._writers[key] = self._summary_writer(logdir=str(path))
            for column in self.scalars:
                if column in row and row[column] is not None:
                    value = float(row[column])
                    writer.add_scalar(column, value, global_step=int(generation.generation))
            writer.flush()
        if generation.done:
            for (index, trial), writer in list(self._writers.items()):
                if index == generation.index:
                    writer.close()
                    del self._writers[(index, trial)]

    def close(self) -> None:
        """Flush and close every open writer (a later generation opens new ones)."""
        for writer in self._writers.values():
            writer.close()
        self._writers.clear()

    def __enter__(self) -> TensorBoardCallback:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
