"""The run directory of every algorithm: ``config.json``, ``history.csv``, champions, status.

One format for MBEANN and OpenAI-ES (layout in ``docs/formats.md``): ``config.json`` names
the algorithm and holds its settings, trials, seed, run options and library versions;
``history.csv`` has one row per generation and trial; ``champions/`` the champion files
(:mod:`mbeann_jax.formats.champion`); ``checkpoints/`` the states
(:mod:`mbeann_jax.formats.checkpoint`). Run directories of 0.1.0 (``"mbeann_jax.run"`` and
``"mbeann_jax.openai_es_run"``) are read as well.
"""

from __future__ import annotations

import dataclasses
import os
import platform
import re
import shutil
from collections.abc import Sequence
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from mbeann_jax.envs import TaskImportError, env_options_problem
from mbeann_jax.formats import checkpoint as ckpt
from mbeann_jax.formats.champion import Champion, write_champion
from mbeann_jax.formats.files import (
    OPENAI_ES_FORMAT,
    FileError,
    holds_no_generation,
    run_record,
    write_json,
)
from mbeann_jax.formats.history_io import check_same_run, read_history
from mbeann_jax.problems import register_recorded, task_record
from mbeann_jax.runs.history import History, append_csv
from mbeann_jax.settings.config import Config
from mbeann_jax.settings.es_config import ALGORITHM as ES_ALGORITHM
from mbeann_jax.settings.es_config import OpenAIESConfig

RUN_FORMAT = "mbeann_jax.run"
"""``config.json``'s ``format`` (OpenAI-ES runs of 0.1.0 have ``"mbeann_jax.openai_es_run"``)."""

STATUS_NEW, STATUS_PARTIAL, STATUS_COMPLETE = "new", "partial", "complete"
"""What :func:`run_status` says of a run directory."""

FINAL_SUFFIX = "_final_center.json"
"""The end of the name of an OpenAI-ES trial's final centre file (written when the run ends)."""

_GENERATION_CHAMPION = re.compile(r"trial\d+_gen(\d+)\.json")

_VERSIONED = ("mujoco", "brax", "orbax-checkpoint", "optax", "jax", "numpy")


def versions() -> dict[str, str]:
    """The versions of the run's libraries (read from the installed distributions, without
    importing them) and of Python."""
    from mbeann_jax import __version__  # the package's own version: a cycle at module level

    out = {"mbeann_jax": __version__, "python": platform.python_version()}
    for dist in _VERSIONED:
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:  # pragma: no cover - an optional library
            pass
    return out


@dataclasses.dataclass(frozen=True)
class RunSpec:
    """What a run is: its settings, trials, seed and run options (what ``config.json`` holds
    and a resume must match).

    Attributes:
        config: an MBEANN :class:`~mbeann_jax.settings.config.Config` or an
            :class:`~mbeann_jax.settings.es_config.OpenAIESConfig`.
        trials: K.
        seed: the run seed.
        env_step_budget: OpenAI-ES's per-trial env-step budget (None: ``config.generations``).
    """

    config: Any
    trials: int
    seed: int
    env_step_budget: int | None = None

    @property
    def algorithm(self) -> str:
        return self.config.algorithm

    def identity(self) -> dict[str, Any]:
        """The ``config.json`` entries two runs must share to be the same run."""
        out = {"config": self.config.to_json(), "trials": self.trials, "seed": self.seed}
        if self.config.algorithm == ES_ALGORITHM:
            out["env_step_budget"] = self.env_step_budget
        return out


def config_type(algorithm: Any) -> type:
    """The settings class of an algorithm name (``"openai-es"`` or an MBEANN variant)."""
    return OpenAIESConfig if algorithm == ES_ALGORITHM else Config


def read_run(run_dir: str | os.PathLike[str]) -> RunSpec:
    """The :class:`RunSpec` of a run directory's ``config.json`` (any algorithm).

    Raises:
        FileError: as :func:`~mbeann_jax.formats.files.run_record`, and when ``config.json``
            lacks an entry or holds an invalid setting.
        ValueError: when the task's module (a ``module:attr`` task) cannot be imported here.
    """
    data = run_record(run_dir)
    path = Path(run_dir) / "config.json"
    missing = [k for k in ("config", "trials", "seed") if k not in data]
    if missing:
        raise FileError(path, f"lacks the entr{'y' if len(missing) == 1 else 'ies'} {missing}")
    settings = data["config"]
    algorithm = settings.get("algorithm") if isinstance(settings, dict) else None
    if data.get("format") == OPENAI_ES_FORMAT:
        algorithm = ES_ALGORITHM
    try:
        trials, seed = _int(data["trials"], "trials"), _int(data["seed"], "seed")
        budget = data.get("env_step_budget")
        budget = None if budget is None else _int(budget, "env_step_budget")
        if isinstance(settings, dict):
            register_recorded(settings.get("task"), data)
        config = config_type(algorithm).from_json(settings)
    except TaskImportError as e:  # the record is fine; the task's module is not found here
        raise ValueError(
            f"{run_dir} is a run of the task {e.task!r}, which cannot be loaded here: {e.reason}"
        ) from None
    except (ValueError, TypeError, OverflowError) as e:
        raise FileError(path, f"holds an invalid run configuration: {e}") from None
    problem = env_options_problem(config.task, config.env_options)
    if problem:
        raise FileError(path, f"holds an invalid run configuration: {problem}")
    return RunSpec(config, trials, seed, budget)


def _int(value: Any, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    return value


def saved_identity(path: Path, spec: RunSpec) -> dict[str, Any]:
    """The identity ``config.json`` records, its settings read as this release writes them
    (settings added since read as their defaults; hardware and chunking taken from ``spec``)."""
    data = run_record(path)
    current = spec.config.to_json()
    stored = type(spec.config).normalized_json(data.get("config"), current)
    return {**data, "config": stored}


def check_same(path: Path, spec: RunSpec, free: Sequence[str] = ()) -> None:
    """Refuse to continue ``path`` as ``spec`` when its ``config.json`` describes another run
    (the message names every difference); the settings in ``free`` may differ.

    Raises:
        ValueError: naming each difference.
    """
    saved = saved_identity(path, spec)
    wanted = spec.identity()
    stored = saved.get("config")
    if isinstance(stored, dict):
        saved["config"] = {**stored, **{k: wanted["config"][k] for k in free if k in stored}}
    check_same_run(path, saved, wanted)


def run_status(run_dir: str | os.PathLike[str], spec: RunSpec) -> str:
    """Whether a run directory is new, partial or complete for the run ``spec``.

    Returns:
        :data:`STATUS_NEW` (no ``config.json``, or no completed generation: a run that failed
        before its first one, which the new run replaces), :data:`STATUS_PARTIAL`, or
        :data:`STATUS_COMPLETE` (every trial has the rows of all its generations, or with an
        env-step budget, reached it).

    Raises:
        ValueError: if the directory holds another run that completed a generation.
    """
    path = Path(run_dir)
    if holds_no_generation(path) or not (path / "config.json").exists():
        return STATUS_NEW
    spec = dataclasses.replace(spec, config=spec.config.resolved())  # the physics a run records
    check_same(path, spec)
    if not (path / "history.csv").exists():
        return STATUS_PARTIAL
    h = read_history(path / "history.csv")
    for k in range(spec.trials):
        mine = h["trial"] == k
        if spec.env_step_budget is None:
            done = set(h["generation"][mine].tolist())
            if not set(range(spec.config.generations)) <= done:
                return STATUS_PARTIAL
        elif not mine.any() or h["env_steps_total"][mine].max() < spec.env_step_budget:
            return STATUS_PARTIAL
    return STATUS_COMPLETE


def env_steps_of_run(run_dir: str | os.PathLike[str], reduce: str = "mean") -> int:
    """The env-step cost of a finished run from its ``history.csv``: ``reduce`` (``"mean"``,
    ``"max"`` or ``"min"``) over the trials of their summed ``env_steps`` (an OpenAI-ES
    ``env_step_budget`` of equal cost)."""
    reducers = {"mean": np.mean, "max": np.max, "min": np.min}
    if reduce not in reducers:
        raise ValueError(f"reduce must be one of {sorted(reducers)}, got {reduce!r}")
    hist = read_history(Path(run_dir) / "history.csv")
    if "env_steps" not in hist:
        raise ValueError(f"{run_dir}/history.csv has no env_steps column")
    finals = [hist["env_steps"][hist["trial"] == k].sum() for k in np.unique(hist["trial"])]
    return int(round(float(reducers[reduce](finals))))


class RunDirectory:
    """Writes one run's directory (see the module docstring)."""

    def __init__(self, out: str | os.PathLike[str], spec: RunSpec) -> None:
        self.path = Path(out)
        self.spec = spec
        self.champions = self.path / "champions"
        self.checkpoints = self.path / "checkpoints"
        self.history = self.path / "history.csv"

    def start(self, history: History, extra: dict[str, Any]) -> None:
        """Write ``config.json`` (with ``extra``, the algorithm's entries) and ``history.csv``
        (the rows so far: a resumed run's)."""
        self.champions.mkdir(parents=True, exist_ok=True)
        spec = self.spec
        record = {
            "format": RUN_FORMAT,
            "algorithm": spec.algorithm,
            **spec.identity(),
            **extra,
            **task_record(spec.config.task),
            "versions": versions(),
        }
        write_json(self.path / "config.json", record)
        history.to_csv(self.history)

    def append(self, rows: list[dict[str, Any]], columns: Sequence[str]) -> None:
        """Append a generation's rows to ``history.csv``."""
        append_csv(self.history, rows, columns=columns)

    def champion(self, name: str, champion: Champion) -> None:
        """Write ``champions/{name}.json``."""
        config = self.spec.config
        write_champion(
            self.champions / f"{name}.json", champion, config.task, config.algorithm, self.clip
        )

    @property
    def clip(self) -> float | None:
        """The input clip of the run's normalized episodes."""
        return self.spec.config.obs_clip

    def best_ever(self, best: Sequence[Champion | None]) -> None:
        """Write every trial's ``_best`` file from ``best`` (a resume from an earlier generation
        may find a later one on disk), removing it where a trial has none yet."""
        for k, c in enumerate(best):
            if c is None:
                (self.champions / f"trial{k:02d}_best.json").unlink(missing_ok=True)
            else:
                self.champion(f"trial{k:02d}_best", c)

    def clear(self) -> None:
        """Before a new run into the directory of a run that completed no generation: remove
        the champion files and (empty) checkpoints it may have left."""
        if self.checkpoints.exists():
            shutil.rmtree(self.checkpoints)
        if self.champions.is_dir():
            for f in self.champions.iterdir():
                if f.is_file():
                    f.unlink()

    def drop_after(self, generation: int) -> None:
        """Before a resume from ``generation``: delete the checkpoints after it (all of them
        when it starts again at 0) and the generation champions of it and later, which the
        resumed run writes again (``start`` rewrites ``history.csv``)."""
        if generation == 0:
            if self.checkpoints.exists():
                shutil.rmtree(self.checkpoints)
        else:
            ckpt.remove_steps_after(self.checkpoints, generation)
        if self.champions.is_dir():
            for f in self.champions.iterdir():
                m = _GENERATION_CHAMPION.fullmatch(f.name)
                if (m and int(m.group(1)) >= generation) or f.name.endswith(FINAL_SUFFIX):
                    f.unlink()
