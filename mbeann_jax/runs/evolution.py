"""Runs of any algorithm: ``run``, ``resume`` and ``run_together``, one API for every config.

``run(config, trials=K, seed=s, out=DIR)`` runs K independent trials of one configuration:
an MBEANN :class:`~mbeann_jax.settings.config.Config` (any of the four variants) or an
:class:`~mbeann_jax.settings.es_config.OpenAIESConfig`. ``resume(out)`` continues any run
directory from its newest intact checkpoint; ``run_together`` advances several runs in the
one generation loop (:mod:`mbeann_jax.runs.driver`), those that share an evaluation spec's
``batch_key`` in one device batch. Trial k of a K-trial run equals a 1-trial run with seed
``s + k``; a resumed run equals the uninterrupted one.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from mbeann_jax.algorithms.algorithm import check_trials_seed
from mbeann_jax.algorithms.mbeann import (
    GROUP_ELITE,
    GROUP_PARAMETER,
    GROUP_TOPOLOGY,
    MBEANN,
    MBEANNState,
    TrialState,
    breed,
    input_clips,
)
from mbeann_jax.evaluation.interface import EvalResult, Evaluator, get_evaluator
from mbeann_jax.formats.history_io import HISTORY_COLUMNS
from mbeann_jax.runs.algorithm_run import ES_NAME, AlgorithmRun, ResumePoint
from mbeann_jax.runs.driver import Callback, advance, check_callback, check_limits, step
from mbeann_jax.runs.history import TIMING_COLUMNS, History
from mbeann_jax.runs.memory import check_batch_fits
from mbeann_jax.runs.run_dir import RunSpec, read_run
from mbeann_jax.settings.config import Config
from mbeann_jax.settings.es_config import OpenAIESConfig

__all__ = [
    "GROUP_ELITE",
    "GROUP_PARAMETER",
    "GROUP_TOPOLOGY",
    "HISTORY_COLUMNS",
    "MBEANN",
    "TIMING_COLUMNS",
    "History",
    "MBEANNState",
    "ResumePoint",
    "RunRequest",
    "TrialState",
    "breed",
    "input_clips",
    "open_runs",
    "read_run",
    "resume",
    "run",
    "run_generation",
    "run_generations_together",
    "run_together",
]


def run_generations_together(
    states: Sequence[Any], evaluator: Evaluator
) -> tuple[list[Any], EvalResult, list[list[dict[str, Any]]]]:
    """One generation of several run states, evaluated in a single batched evaluator call.

    Each run draws from its own generators exactly as it would alone and the network is
    padding-invariant, so every run's results equal those it has alone wherever the
    evaluator's results do not depend on the other episodes of the batch.

    Args:
        states: algorithm states sharing one evaluator and ``episode_steps`` (not changed).
        evaluator: the evaluator.

    Returns:
        ``(states, result, rows)``: per run its next state, the evaluation of the whole batch,
        and per run the generation's history rows (without best-ever records from earlier
        generations: each call starts a run of its own).
    """
    if not states:
        raise ValueError("run_generations_together needs at least one run state")
    runs = [AlgorithmRun.in_memory(s, evaluator) for s in states]
    _, result, rows = step(runs, evaluator)
    return [r.state for r in runs], result, rows


def run_generation(state: Any, evaluator: Evaluator) -> tuple[Any, EvalResult, list[dict]]:
    """Evaluate the current generation of every trial of ``state``: the next state, the
    evaluation of the whole batch and the generation's rows (:func:`run_generations_together`)."""
    (told,), result, (rows,) = run_generations_together([state], evaluator)
    return told, result, rows


# ---------------------------------------------------------------------- checks


def _check_run(spec: RunSpec, out: Any, resume: Any) -> None:
    """Every check of a run's arguments, before anything is built."""
    config = spec.config
    if not isinstance(config, Config | OpenAIESConfig):
        raise ValueError(
            f"config must be a mbeann_jax Config or OpenAIESConfig, got {type(config).__name__}"
        )
    config.validate()
    check_trials_seed(spec.trials, spec.seed)
    budget = spec.env_step_budget
    if budget is not None:
        if config.algorithm != ES_NAME:
            raise ValueError("env_step_budget is an OpenAI-ES run's setting")
        if isinstance(budget, bool) or not isinstance(budget, int) or budget < 1:
            raise ValueError(f"env_step_budget must be an integer >= 1, got {budget!r}")
    if resume and out is None:
        raise ValueError("resume=True needs the run directory `out`")
    if isinstance(config, Config):
        check_batch_fits(config, spec.trials)  # before anything is built: a batch that cannot fit


def _point(resume: bool | ResumePoint) -> ResumePoint | None:
    return resume if isinstance(resume, ResumePoint) else (ResumePoint() if resume else None)


# ---------------------------------------------------------------------- run


def run(
    config: Config | OpenAIESConfig,
    trials: int = 1,
    seed: int = 0,
    out: str | os.PathLike[str] | None = None,
    *,
    resume: bool | ResumePoint = False,
    env_step_budget: int | None = None,
    progress: bool | None = None,
    evaluator: Evaluator | None = None,
    stop_after: int | None = None,
    time_limit: float | None = None,
    callback: Callback | None = None,
) -> History:
    """Run ``trials`` independent trials of ``config`` (batched on the device).

    Args:
        config: the configuration; it names the algorithm (e.g.
            ``presets.paper("HalfCheetah-v5", "split-mbeann")`` or
            ``es_config.preset("HalfCheetah-v5")``).
        trials: K, the number of independent trials; trial k has seed ``seed + k``.
        seed: the run seed.
        out: run directory (config.json, history.csv, champions/, checkpoints/); None keeps
            everything in memory.
        resume: continue from the newest intact checkpoint in ``out`` (its configuration,
            trials, seed and budget must equal these; see :func:`resume`), or as a
            :class:`ResumePoint` says.
        env_step_budget: OpenAI-ES only: each trial runs until its cumulative env steps reach
            this budget (``config.generations`` is then ignored).
        progress: show a progress bar (default: when stderr is a terminal).
        evaluator: an evaluator to use (default: the cached one of the config's backend).
        stop_after: stop after this many generations in this call without a final
            checkpoint (simulates an interruption; for tests).
        time_limit: seconds this call may take: it stops before a generation that would end
            past it with a checkpoint, so ``resume`` continues it.
        callback: called after every generation with a
            :class:`~mbeann_jax.runs.driver.Generation`; returning True or raising
            :class:`~mbeann_jax.runs.driver.StopRun` stops after that generation with a
            checkpoint (``docs/callbacks.md``).

    Returns:
        The :class:`~mbeann_jax.runs.history.History` (all generations, those before a
        resume included).

    Raises:
        ValueError: on bad arguments, or a run directory that already holds a run (a
            completed generation) when ``resume`` is False; one that holds none (a run that
            failed before its first generation) is replaced.
        TypeError: a ``callback`` that is not callable.
        mbeann_jax.formats.checkpoint.CheckpointError: when resuming from a damaged
            checkpoint or one of another run.
    """
    request = RunRequest(config, trials, seed, out, resume, env_step_budget)
    return run_together(
        [request],
        progress=progress,
        stop_after=stop_after,
        time_limit=time_limit,
        callback=callback,
        evaluator=evaluator,
    )[0]


@dataclasses.dataclass(frozen=True)
class RunRequest:
    """One run of :func:`run_together`: the arguments of :func:`run` it stands for.

    Attributes:
        config: the configuration (MBEANN or OpenAI-ES).
        trials: K.
        seed: the run seed (trial k has seed ``seed + k``).
        out: run directory, or None to keep the run in memory.
        resume: continue from the newest intact checkpoint in ``out`` (True), or as a
            :class:`ResumePoint` says.
        env_step_budget: an OpenAI-ES run's per-trial env-step budget.
    """

    config: Config | OpenAIESConfig
    trials: int = 1
    seed: int = 0
    out: str | os.PathLike[str] | None = None
    resume: bool | ResumePoint = False
    env_step_budget: int | None = None

    @property
    def spec(self) -> RunSpec:
        return RunSpec(self.config, self.trials, self.seed, self.env_step_budget)


def open_runs(
    requests: Sequence[RunRequest], evaluator: Evaluator | None = None
) -> list[AlgorithmRun]:
    """The runs of :func:`run_together`, opened (or restored) for ``driver.advance``.

    Args:
        requests: the runs (distinct ``out`` directories).
        evaluator: the evaluator of every run (see :func:`run_together`).

    Returns:
        The runs, in the order of ``requests``.
    """
    if not requests:
        raise ValueError("run_together needs at least one RunRequest")
    for r in requests:
        if not isinstance(r, RunRequest):
            raise ValueError(f"run_together takes RunRequest objects, got {type(r).__name__}")
    outs = [Path(r.out).resolve() for r in requests if r.out is not None]
    if len(outs) != len(set(outs)):
        raise ValueError("two runs of run_together write to the same run directory")
    evaluators: dict[str, Evaluator] = {}
    keys = []  # each run's batch: runs of one key share an evaluator
    for r in requests:
        _check_run(r.spec, r.out, r.resume)
        spec = r.config.eval_spec()
        keys.append(spec.batch_key())
        if keys[-1] not in evaluators:
            evaluators[keys[-1]] = evaluator if evaluator is not None else get_evaluator(spec)
    if evaluator is not None and len(evaluators) > 1:
        raise ValueError(
            "run_together's evaluator serves one batch, but these runs differ in task, backend, "
            "environment options, chunking, devices or episode_steps"
        )
    return [
        AlgorithmRun(r.spec, r.out, _point(r.resume), evaluators[key])
        for r, key in zip(requests, keys, strict=True)
    ]


def run_together(
    requests: Sequence[RunRequest],
    *,
    progress: bool | None = None,
    stop_after: int | None = None,
    time_limit: float | None = None,
    callback: Callback | None = None,
    evaluator: Evaluator | None = None,
) -> list[History]:
    """Several runs advanced in lockstep, those that share an evaluator in one device batch.

    Runs share a batch when their evaluation specs' ``batch_key`` is the same (task, backend,
    environment options, chunking, devices and ``episode_steps``): with the paper's presets
    the four MBEANN variants and the OpenAI-ES baseline of one task share one batch. Every
    run's history, champions and checkpoints are those that :func:`run` gives it alone (its
    host randomness is its own; its episodes are bitwise the same in any batch on the native
    backend and the toy task, to float32 rounding with MJX). Runs may be at different
    generations and have different generation counts; a finished run drops out.

    Args:
        requests: the runs (distinct ``out`` directories).
        progress: show one progress bar for all (default: when stderr is a terminal).
        stop_after: stop after this many lockstep generations in this call.
        time_limit: seconds this call may take (as in :func:`run`).
        callback: called after every generation, once per run that advanced (as in
            :func:`run`; :attr:`~mbeann_jax.runs.driver.Generation.index` is the run's
            position in ``requests``); a stop request stops every run, each with a checkpoint.
        evaluator: the evaluator of every run; all runs must then share one batch.

    Returns:
        Each run's :class:`~mbeann_jax.runs.history.History`, in the order of ``requests``.

    Raises:
        ValueError: on bad arguments (as :func:`run`), two runs with one ``out``, or an
            ``evaluator`` given for runs that do not share one batch.
    """
    check_limits(stop_after, time_limit, callback)
    active = open_runs(requests, evaluator)
    if len(active) == 1:
        desc = f"{active[0].algorithm_name} {active[0].spec.config.task}"
    else:
        desc = f"{len(active)} runs {','.join(sorted({r.config.task for r in requests}))}"
    limits = dict(stop_after=stop_after, time_limit=time_limit, callback=callback)
    advance(active, progress=progress, desc=desc, **limits)
    return [a.history for a in active]


def resume(
    out: str | os.PathLike[str],
    *,
    generation: int | None = None,
    generations: int | None = None,
    progress: bool | None = None,
    evaluator: Evaluator | None = None,
    stop_after: int | None = None,
    time_limit: float | None = None,
    callback: Callback | None = None,
) -> History:
    """Continue the run in ``out`` (any algorithm) from its newest intact checkpoint, to its
    configured end.

    A damaged newest checkpoint is passed over for the newest intact one, with a
    :class:`~mbeann_jax.formats.checkpoint.CheckpointWarning` naming both. A run directory with
    history rows but no complete checkpoint is refused (``CheckpointError``; ``generation=0``
    starts it again); one without any row starts at generation 0.

    Args:
        out: the run directory.
        generation: resume from the checkpoint of this generation instead (0 starts again
            from the initial population): the rows, generation champions and checkpoints
            after it are dropped and the best-ever champions rewritten from it.
        generations: the run's new generation count (extends or shortens the run, not below
            the generation it resumes from); ``config.json`` records it.
        progress: show a progress bar (default: when stderr is a terminal).
        evaluator: an evaluator to use (default: the cached one of the config's backend).
        stop_after: stop after this many generations in this call (as in :func:`run`).
        time_limit: seconds this call may take (as in :func:`run`).
        callback: called after every generation (as in :func:`run`).

    Returns:
        The full :class:`~mbeann_jax.runs.history.History`.

    Raises:
        mbeann_jax.formats.files.FileError: when ``out`` is no run directory or its
            ``config.json`` is damaged.
        mbeann_jax.formats.checkpoint.CheckpointError: no usable checkpoint (see above), the
            given ``generation`` has none, or it is damaged.
        ValueError: on bad arguments.
    """
    point = ResumePoint(generation=generation, generations=generations)
    check_callback(callback)
    spec = read_run(out)
    if point.generations is not None:
        spec = dataclasses.replace(spec, config=spec.config.replace(generations=generations))
    limits = dict(stop_after=stop_after, time_limit=time_limit, callback=callback)
    options = dict(env_step_budget=spec.env_step_budget, evaluator=evaluator, **limits)
    return run(spec.config, spec.trials, spec.seed, out, resume=point, progress=progress, **options)
