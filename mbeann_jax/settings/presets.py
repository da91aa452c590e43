"""The paper's settings per task and algorithm (SPLIT-MBEANN, Sec. IV-B), as ``Config`` objects.

:data:`TASK_SETTINGS` holds each task's population, generations and step size;
:func:`algorithm_settings` what an algorithm fixes. The toy task gets small fast settings; any
other task gets :data:`GENERIC_SETTINGS` from :func:`for_task`.

Example:
    >>> cfg = paper("Hopper-v5", "split-mbeann", generations=10)
    >>> cfg.population, cfg.tournament_size, cfg.step_size, cfg.generations
    (500, 50, 0.005, 10)
"""

from __future__ import annotations

from typing import Any

from mbeann_jax.problems import task_name
from mbeann_jax.settings.config import ALGORITHMS, Config, known_tasks

TASK_SETTINGS: dict[str, dict[str, Any]] = {
    "HalfCheetah-v5": {"population": 200, "generations": 200, "step_size": 0.01},
    "Hopper-v5": {"population": 500, "generations": 500, "step_size": 0.005},
    "Walker2d-v5": {"population": 500, "generations": 500, "step_size": 0.005},
    "PointReach-v0": {
        "population": 32,
        "generations": 10,
        "step_size": 0.1,
        "episode_steps": 100,
        "chunk_steps": 10,
    },
}
"""Per-task settings (the rest are the common defaults below)."""

GENERIC_SETTINGS: dict[str, Any] = {"population": 100, "generations": 100, "step_size": 0.01}
"""The settings of a task without a named preset (:func:`for_task`): a population and a run
length that a CPU evaluates in minutes on a small problem, and HalfCheetah's step size."""

BASE_P_NODE = 0.03
BASE_P_LINK = 0.3


def algorithm_settings(algorithm: str) -> dict[str, Any]:
    """The settings that an algorithm fixes (normalization, topology probabilities).

    Args:
        algorithm: one of :data:`~mbeann_jax.settings.config.ALGORITHMS`.

    Returns:
        A dict of config fields.
    """
    if algorithm not in ALGORITHMS:
        raise ValueError(f"unknown algorithm {algorithm!r}; choose one of {', '.join(ALGORITHMS)}")
    factor = 2.0 if algorithm == "split-mbeann-2" else 1.0
    return {
        "algorithm": algorithm,
        "normalize": algorithm != "mbeann",
        "p_node": BASE_P_NODE * factor,
        "p_link": BASE_P_LINK * factor,
    }


def default_tournament_size(population: int) -> int:
    """The paper's tournament size population / 10, at least 2 and at most the population.

    Args:
        population: the population size.

    Returns:
        The tournament size.
    """
    return max(1, min(int(population), max(2, int(population) // 10)))


def paper(task: str, algorithm: str, **overrides: Any) -> Config:
    """The paper's configuration of ``algorithm`` on ``task``, with overrides.

    The tournament size follows an overridden population (population / 10) unless it is
    overridden itself. Only tasks with a named preset (:data:`TASK_SETTINGS`); any task at
    all: :func:`for_task`.

    Args:
        task: a task name with a preset (e.g. ``"HalfCheetah-v5"``).
        algorithm: ``"mbeann"``, ``"in-mbeann"``, ``"split-mbeann"`` or ``"split-mbeann-2"``.
        **overrides: any :class:`~mbeann_jax.settings.config.Config` field. ``None`` values are
            ignored (convenient for command-line options that were not given).

    Returns:
        The validated config.

    Raises:
        ValueError: for an unknown task, algorithm or setting, or an invalid value.
    """
    if task not in TASK_SETTINGS:
        if isinstance(task, str) and (task in known_tasks() or ":" in task):
            raise ValueError(
                f"task {task!r} has no preset; known presets: {sorted(TASK_SETTINGS)} "
                "(presets.for_task gives any task the generic settings)"
            )
        raise ValueError(f"unknown task {task!r}; known tasks: {', '.join(sorted(TASK_SETTINGS))}")
    return _config(task, TASK_SETTINGS[task], algorithm, overrides)


def for_task(task: str, algorithm: str = "split-mbeann", **overrides: Any) -> Config:
    """The configuration of ``algorithm`` on any task: its named preset if it has one (the
    paper's, :func:`paper`), else :data:`GENERIC_SETTINGS`; then the overrides.

    Args:
        task: a registered name, an entry point ``"module:attr"`` or the object it names
            (``mbeann_jax.problems``).
        algorithm: one of the four MBEANN variants.
        **overrides: any :class:`~mbeann_jax.settings.config.Config` field (``None``: ignored).

    Returns:
        The validated config.

    Raises:
        ValueError: for a task that cannot be built, an unknown algorithm or setting, or an
            invalid value.

    Example:
        >>> for_task("PointReach-v0", "in-mbeann").population
        32
    """
    task = task_name(task)
    return _config(task, TASK_SETTINGS.get(task, GENERIC_SETTINGS), algorithm, overrides)


def _config(task: str, base: dict[str, Any], algorithm: str, overrides: dict[str, Any]) -> Config:
    overrides = {k: v for k, v in overrides.items() if v is not None}
    fields = set(Config.setting_names())
    unknown = sorted(set(overrides) - fields)
    if unknown:
        raise ValueError(f"unknown config setting(s): {', '.join(unknown)}")
    settings: dict[str, Any] = {"task": task}
    settings.update(base)
    settings.update(algorithm_settings(algorithm))
    settings.update(overrides)
    if "tournament_size" not in overrides:
        settings["tournament_size"] = default_tournament_size(settings["population"])
    return Config(**settings)
