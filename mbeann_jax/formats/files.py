"""Reading and writing the project's files with errors that name the file and what is wrong.

:func:`read_json` and :func:`read_csv` (which drops a last row cut off mid-write, with a
:class:`FileWarning`), :func:`write_json` (atomic; finite numbers only, NaN and infinities as
``null``), :func:`check_output_dir`, :func:`holds_no_generation` and :func:`run_record`;
:class:`FileError` (a ``ValueError``) carries the path.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import warnings
from pathlib import Path
from typing import Any

OPENAI_ES_FORMAT = "mbeann_jax.openai_es_run"
"""``config.json``'s ``format`` of an OpenAI-ES run of 0.1.0 (``mbeann_jax.runs.run_dir``
reads it)."""

_LEFTOVER_DIRS = ("champions", "checkpoints")
"""Folders a run creates before it writes ``config.json``; empty, they are what a kill at the
very start leaves behind."""


class FileError(ValueError):
    """A file that is missing, unreadable or damaged; the message names it.

    Attributes:
        path: the file.
    """

    def __init__(self, path: str | os.PathLike[str], problem: str) -> None:
        self.path = Path(path)
        super().__init__(f"{self.path} {problem}")


class NoChampionError(ValueError):
    """No best-champion file exists (yet) where one was looked for."""


class FileWarning(UserWarning):
    """A file was read with a repair (for example a cut-off last row dropped)."""


def read_json(path: str | os.PathLike[str], what: str, expect: type | None = dict) -> Any:
    """Parse a JSON file, with errors that name the file.

    Args:
        path: the file.
        what: what the file should be, for the messages (e.g. ``"a champion file"``).
        expect: the required type of the top level (None: any).

    Returns:
        The parsed value.

    Raises:
        FileError: when the file is missing, unreadable, not valid JSON (or not UTF-8), or its
            top level is not an ``expect``.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise FileError(path, f"does not exist (expected {what})") from None
    except IsADirectoryError:
        raise FileError(path, f"is a folder, not {what}") from None
    except UnicodeDecodeError as e:
        raise FileError(
            path, f"is not {what}: not UTF-8 text ({e.reason} at byte {e.start})"
        ) from None
    except OSError as e:
        raise FileError(path, f"cannot be read ({e.strerror or e})") from None
    if not text.strip():
        raise FileError(path, f"is empty (expected {what}; it may have been cut off)")
    try:
        data = json.loads(text)
    except json.JSONDecodeError as e:
        raise FileError(
            path, f"is not valid JSON (line {e.lineno} column {e.colno}: {e.msg}); expected {what}"
        ) from None
    except RecursionError:
        raise FileError(path, f"is not {what}: nested too deeply") from None
    if expect is not None and not isinstance(data, expect):
        raise FileError(
            path,
            f"is not {what}: its top level is a JSON {_json_kind(data)}, not a "
            f"{_json_kind(expect())}",
        )
    return data


def finite_json(value: Any) -> Any:
    """``value`` with every non-finite float (NaN, infinities) replaced by None, numpy scalars
    and arrays as Python numbers and lists: what :func:`write_json` writes."""
    if isinstance(value, dict):
        return {k: finite_json(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [finite_json(v) for v in value]
    if hasattr(value, "tolist") and not isinstance(value, str):  # numpy scalars and arrays
        return finite_json(value.tolist())
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def write_json(path: str | os.PathLike[str], data: Any) -> None:
    """Write ``data`` to ``path`` atomically (a temporary file, then a rename): an interrupt
    leaves the previous file whole. Non-finite numbers are written as ``null``
    (:func:`finite_json`), so every file is strict JSON."""
    path = Path(path)
    tmp = path.with_suffix(path.suffix + ".tmp")
    with open(tmp, "w") as f:
        json.dump(finite_json(data), f, indent=1, allow_nan=False)
    os.replace(tmp, path)


def _json_kind(value: Any) -> str:
    if isinstance(value, dict):
        return "object"
    if isinstance(value, list):
        return "array"
    if isinstance(value, str):
        return "string"
    if isinstance(value, bool):
        return "boolean"
    if value is None:
        return "null"
    return "number"


def read_csv(path: str | os.PathLike[str]) -> tuple[list[str], list[list[str]]]:
    """The header and rows of a CSV file written row by row (``history.csv``).

    Every row the project writes ends with a line end, so a last row without one was cut off
    by a kill mid-write: it is dropped with a :class:`FileWarning` naming the file. Blank lines
    are skipped.

    Args:
        path: the file.

    Returns:
        ``(header, rows)``; the header is empty for an empty file.

    Raises:
        FileError: when the file cannot be read or is not CSV text.
        FileNotFoundError: when it does not exist.
    """
    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8")
    except FileNotFoundError:
        raise
    except UnicodeDecodeError as e:
        raise FileError(
            path, f"is not CSV text: not UTF-8 ({e.reason} at byte {e.start})"
        ) from None
    except OSError as e:
        raise FileError(path, f"cannot be read ({e.strerror or e})") from None
    try:
        records = list(csv.reader(io.StringIO(text, newline="")))
    except csv.Error as e:
        raise FileError(path, f"is not valid CSV ({e})") from None
    if not records:
        return [], []
    header, rows = records[0], records[1:]
    if rows and not text.endswith(("\n", "\r")):
        cut = rows.pop()
        shown = ",".join(cut)
        shown = shown if len(shown) <= 60 else shown[:57] + "..."
        warnings.warn(
            f"{path}: its last row ends without a line end ({len(cut)} of {len(header)} "
            f"fields: {shown!r}), so it was cut off mid-write; it is left out",
            FileWarning,
            stacklevel=2,
        )
    return header, [r for r in rows if r]


def _only_leftovers(directory: Path) -> bool:
    """Whether ``directory`` holds nothing but the empty folders a run makes before config.json."""
    for entry in directory.iterdir():
        if entry.name not in _LEFTOVER_DIRS or not entry.is_dir() or any(entry.iterdir()):
            return False
    return True


def holds_no_generation(run_dir: str | os.PathLike[str]) -> bool:
    """Whether a run directory holds no completed generation: no row in ``history.csv``
    (missing, empty or its header alone) and nothing in ``checkpoints/``.

    Such a directory is what a run that failed before its first generation leaves (a fitness
    function that raised, a memory error): it is that run's own to replace, and a new run into
    it proceeds. A directory with a history row (even one cut off mid-write) or any checkpoint
    is a run to resume, never replaced.

    Args:
        run_dir: the run directory (MBEANN's or OpenAI-ES's).

    Returns:
        True when nothing of a completed generation is there.
    """
    path = Path(run_dir)
    checkpoints = path / "checkpoints"
    try:
        if checkpoints.exists() and not (checkpoints.is_dir() and not any(checkpoints.iterdir())):
            return False
        with open(path / "history.csv", newline="") as f:
            f.readline()  # the header
            return not any(line.strip() for line in f)
    except FileNotFoundError:
        return True
    except (OSError, UnicodeDecodeError):  # unreadable: it may hold generations; keep it
        return False


def check_output_dir(out: str | os.PathLike[str], kind: str = "run") -> None:
    """Refuse an output path that a new run (or experiment) must not write into.

    Accepted: a path that does not exist, an empty folder, a folder that already holds a run
    (``config.json``; the run itself then decides, e.g. "already holds a run; resume it"), an
    experiment folder (``experiment.json``), and the empty ``champions/`` and ``checkpoints/``
    folders a run left when it was stopped before writing ``config.json``.

    Args:
        out: the output path.
        kind: ``"run"`` or ``"experiment"`` (which record file marks the folder as ours).

    Raises:
        FileError: when ``out`` is a file, or a non-empty folder that holds no run.
    """
    path = Path(out)
    if not path.exists():
        if path.is_symlink():
            raise FileError(path, "is a broken symbolic link; choose another --out")
        return
    if not path.is_dir():
        raise FileError(path, f"is a file, not a folder: --out needs a {kind} directory")
    record = "experiment.json" if kind == "experiment" else "config.json"
    if (path / record).exists() or _only_leftovers(path):
        return
    if kind == "experiment" and _only_runs(path):
        return
    names = sorted(p.name for p in path.iterdir())
    shown = ", ".join(names[:5]) + (f" and {len(names) - 5} more" if len(names) > 5 else "")
    raise FileError(
        path,
        f"is a folder that holds other files ({shown}) but no {kind} ({record}): refusing to "
        f"write a new {kind} into it, which would overwrite or mix with them; choose another "
        "--out (a new or empty folder)",
    )


def _only_runs(path: Path) -> bool:
    """An experiment folder written before ``experiment.json`` existed: run folders only."""
    entries = list(path.iterdir())
    return bool(entries) and all(
        e.is_dir() and ((e / "config.json").exists() or _only_leftovers(e)) for e in entries
    )


def run_record(run_dir: str | os.PathLike[str]) -> dict[str, Any]:
    """The parsed ``config.json`` of a run directory, with errors that say what is there.

    Args:
        run_dir: the run directory.

    Returns:
        The JSON object.

    Raises:
        FileError: when the directory does not exist, is a file, holds no ``config.json`` (the
            message tells a run stopped before its first file apart from a folder that is no
            run), or ``config.json`` is damaged.
    """
    path = Path(run_dir)
    if not path.exists():
        raise FileError(path, "does not exist (no run directory there, so no config.json)")
    if not path.is_dir():
        raise FileError(path, "is a file, not a run directory")
    config = path / "config.json"
    if not config.exists():
        if not any(path.iterdir()):
            raise FileError(path, "is an empty folder, not a run directory (no config.json)")
        if _only_leftovers(path):
            raise FileError(
                path,
                "holds no config.json, only the empty folders a run makes first: the run was "
                "stopped before it wrote its first file, so there is nothing to resume; start "
                "it again with the same `mbeann-jax run ... --out` command",
            )
        if (path / "experiment.json").exists():
            raise FileError(
                path,
                "is an experiment directory, not a run directory: give one of its algorithm "
                "folders (e.g. its split-mbeann/), or run the same `mbeann-jax experiment` "
                "command again to continue it",
            )
        raise FileError(path, "is not a run directory (no config.json)")
    return read_json(config, "a run's config.json (a JSON object)")
