"""``run_openai_es``: the OpenAI-ES baseline by task name, a convenience over ``run``.

``run_openai_es(task, config, trials, seed, out)`` is ``run(config, trials, seed, out)``
with ``config`` defaulting to :func:`~mbeann_jax.settings.es_config.preset` of ``task``; the
run, its directory and its resume are those of every algorithm (:mod:`mbeann_jax.runs.evolution`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from mbeann_jax.runs.driver import Callback
from mbeann_jax.runs.evolution import run
from mbeann_jax.runs.history import History
from mbeann_jax.runs.run_dir import env_steps_of_run
from mbeann_jax.settings.es_config import OpenAIESConfig, preset

__all__ = ["env_steps_of_run", "run_openai_es"]


def run_openai_es(
    task: str,
    config: OpenAIESConfig | None = None,
    trials: int = 1,
    seed: int = 0,
    out: str | Path | None = None,
    *,
    env_step_budget: int | None = None,
    backend: str | None = None,
    checkpoint_every: int | None = None,
    keep_checkpoints: int | None = None,
    callback: Callback | None = None,
    **options: Any,
) -> History:
    """Run K OpenAI-ES trials of ``task``: :func:`~mbeann_jax.runs.evolution.run` of ``config``.

    Args:
        task: the task name (``config.task`` must equal it).
        config: the settings; None: :func:`~mbeann_jax.settings.es_config.preset` of ``task``.
        trials: K.
        seed: the run seed (trial k has ``seed + k``).
        out: the run directory, or None.
        env_step_budget: each trial's env-step budget (None: ``config.generations``).
        backend: overrides ``config.backend``.
        checkpoint_every: overrides ``config.checkpoint_every``.
        keep_checkpoints: overrides ``config.keep_checkpoints``.
        callback: as in :func:`~mbeann_jax.runs.evolution.run`.
        **options: the other keyword arguments of :func:`~mbeann_jax.runs.evolution.run`
            (``resume``, ``evaluator``, ``stop_after``, ``time_limit``, ``progress``).

    Returns:
        The run's :class:`~mbeann_jax.runs.history.History`.

    Example:
        >>> h = run_openai_es("PointReach-v0", preset("PointReach-v0", generations=3))
        >>> len(h)
        3
    """
    config = preset(task) if config is None else config
    if config.task != task:
        raise ValueError(f"config is for task {config.task!r}, not {task!r}")
    settings = dict(
        backend=backend, checkpoint_every=checkpoint_every, keep_checkpoints=keep_checkpoints
    )
    config = config.replace(**{k: v for k, v in settings.items() if v is not None})
    options.setdefault("progress", False)
    return run(
        config, trials, seed, out, env_step_budget=env_step_budget, callback=callback, **options
    )
