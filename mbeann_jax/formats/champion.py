"""Champion files: one individual of a run, with what it ran with, written and read here only.

A champion file (``champions/trial{k:02d}_best.json``, ``..._gen{g:04d}.json``) holds
``task``, ``algorithm``, ``trial``, ``generation``, ``fitness`` (``null`` when not finite: a
trial whose episodes all diverged, or a final OpenAI-ES centre, which is not evaluated),
``genome``, ``normalizer`` (``{"mean", "std", "count", ...}`` or ``null``) and ``obs_clip``
(the clip of the normalized inputs, ``null`` without a normalizer); ``docs/formats.md``.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from mbeann_jax.formats.files import FileError, read_json, write_json
from mbeann_jax.genomes.genome import Genome

DEFAULT_OBS_CLIP = 5.0
"""The input clip of a champion with a normalizer but no ``obs_clip`` (an OpenAI-ES file of
0.1.0 whose run records none, or a champion dict built by hand): the baselines' 5."""


class Champion(NamedTuple):
    """One trial's individual as a champion file holds it.

    Attributes:
        trial: the trial index.
        generation: the generation it was evaluated in.
        fitness: its episode return (non-finite or None: written as ``null``).
        genome: its :class:`~mbeann_jax.genomes.genome.Genome` (an OpenAI-ES candidate as the
            genome of the fixed network).
        normalizer: the observation statistics it ran with (JSON form), or None.
    """

    trial: int
    generation: int
    fitness: float | None
    genome: Genome
    normalizer: dict[str, Any] | None


def champion_record(
    champion: Champion, task: str, algorithm: str, obs_clip: float | None
) -> dict[str, Any]:
    """The JSON content of a champion file.

    Args:
        champion: the champion.
        task: the run's task.
        algorithm: the run's algorithm name.
        obs_clip: the clip of its normalized inputs (dropped without a normalizer).
    """
    fitness = champion.fitness
    finite = fitness is not None and math.isfinite(fitness)
    return {
        "task": task,
        "algorithm": algorithm,
        "trial": int(champion.trial),
        "generation": int(champion.generation),
        "fitness": float(fitness) if finite else None,
        "genome": champion.genome.to_json(),
        "normalizer": champion.normalizer,
        "obs_clip": None if champion.normalizer is None else obs_clip,
    }


def write_champion(
    path: str | os.PathLike[str],
    champion: Champion,
    task: str,
    algorithm: str,
    obs_clip: float | None,
) -> None:
    """Write a champion file (atomically; :func:`champion_record`)."""
    write_json(path, champion_record(champion, task, algorithm, obs_clip))


def load_champion(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Load a champion file; ``"genome"`` becomes a ``Genome``, ``"normalizer"`` numpy arrays.

    ``"obs_clip"`` is always set: the file's; for a file written without one (OpenAI-ES, 0.1.0)
    the ``obs_clip`` of its run's ``config.json`` (``../config.json``), else
    :data:`DEFAULT_OBS_CLIP`; None without a normalizer.

    Raises:
        FileError: a file that is not a champion file or is damaged.
    """
    data = read_json(path, "a champion file (a JSON object)")
    if "genome" not in data:
        raise FileError(path, "is not a champion file (no 'genome' entry)")
    try:  # a damaged file names itself: never a bare KeyError, TypeError or OverflowError
        data["genome"] = Genome.from_json(data["genome"])
        norm = data.get("normalizer")
        if norm is not None:
            data["normalizer"] = {
                "mean": np.asarray(norm["mean"], np.float64),
                "std": np.asarray(norm["std"], np.float64),
                "count": float(norm.get("count", 0.0)),
            }
    except (ValueError, TypeError, KeyError, OverflowError, AttributeError) as e:
        what = f"missing entry {e}" if isinstance(e, KeyError) else str(e)
        raise FileError(path, f"is a damaged champion file: {what}") from None
    if data.get("normalizer") is None:
        data["obs_clip"] = None
    elif data.get("obs_clip") is None:
        data["obs_clip"] = _recorded_clip(Path(path))
    return data


def _recorded_clip(path: Path) -> float:
    """The ``obs_clip`` of the run a champion file belongs to (:data:`DEFAULT_OBS_CLIP` when
    it has no readable record of one)."""
    record = path.resolve().parent.parent / "config.json"
    try:
        clip = read_json(record, "a run's config.json").get("config", {}).get("obs_clip")
    except (FileError, OSError, AttributeError):
        return DEFAULT_OBS_CLIP
    return float(clip) if isinstance(clip, int | float) and clip > 0 else DEFAULT_OBS_CLIP


def champion_from_record(record: dict[str, Any]) -> Champion:
    """The :class:`Champion` of a :func:`champion_record` (as a checkpoint keeps best-ever
    records); a ``null`` fitness reads as -inf."""
    fitness = record["fitness"]
    return Champion(
        int(record["trial"]),
        int(record["generation"]),
        -math.inf if fitness is None else float(fitness),
        Genome.from_json(record["genome"]),
        record["normalizer"],
    )
