"""The one generation loop: ask -> evaluate -> tell, once per generation, for any number of runs.

:func:`advance` takes runs of any algorithms (:class:`Run`; the library's is
``mbeann_jax.runs.algorithm_run.AlgorithmRun``) and, each generation, asks every unfinished
run for its batch, evaluates the batches of the runs that share an evaluation spec's
``batch_key`` with one evaluator call (networks zero-padded to the largest capacity), tells
every run its episodes' results and has it record them. It owns the clock (progress bar,
``stop_after``, ``time_limit``), the callbacks (:class:`Generation`, :class:`StopRun`) and the
interrupt: after Ctrl-C every run is checkpointed at its last complete generation, so
``resume`` continues it to the result of an uninterrupted run. Behaviour in detail:
``docs/callbacks.md`` and ``docs/architecture.md``.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, Protocol

from tqdm.auto import tqdm

from mbeann_jax.evaluation.interface import (
    EvalBatch,
    EvalResult,
    EvalSpec,
    Evaluator,
    evaluate_batch,
)
from mbeann_jax.formats.champion import Champion
from mbeann_jax.runs.deadline import Deadline, check_time_limit

LOGGER = logging.getLogger("mbeann_jax.runs")
"""The logger of the run loop and the run modules (a child of the library's ``mbeann_jax``)."""


class Run(Protocol):
    """What :func:`advance` needs from a run (see the module docstring).

    Attributes:
        evaluation: the evaluation spec of its episodes (runs of one ``batch_key`` share a
            batch).
        evaluator: the evaluator of its batch.
        generation: the next generation to evaluate.
        generations: the generation count for the progress bar (None: not known).
        done: whether the run has finished.
    """

    evaluation: EvalSpec
    evaluator: Evaluator
    generation: int
    generations: int | None

    @property
    def done(self) -> bool: ...

    def ask(self) -> EvalBatch:
        """The batch of the current generation."""
        ...

    def tell(self, batch: EvalBatch, result: EvalResult, capacity: int) -> Any:
        """Take the results of exactly ``batch``; returns what :meth:`record` writes."""
        ...

    def record(self, told: Any, timing: dict[str, float]) -> list[dict[str, Any]]:
        """Write the generation (history, champions, checkpoint on schedule); returns its
        history rows (one per trial that advanced, each with ``best_ever``)."""
        ...

    def checkpoint(self) -> None:
        """Save the state now (a stop before a time limit)."""
        ...

    def save_completed(self) -> int | None:
        """After an interrupt: go back to the state of the last complete generation and save
        it; the generation count that state holds (None: no run directory, or no generation
        completed, so nothing was saved)."""
        ...

    def generation_record(self, told: Any, rows: list[dict[str, Any]]) -> Generation:
        """The :class:`Generation` handed to the callback: ``told`` is what :meth:`tell`
        returned, ``rows`` what :meth:`record` returned."""
        ...


@dataclasses.dataclass(frozen=True)
class Generation:
    """What a callback receives after every generation, once per run that advanced.

    The state and the rows are the run's own: read them, do not change them (the rows are
    copies; the state is what the next generation and its checkpoint start from).

    Attributes:
        name: the run's name: its run directory's folder name (``"split-mbeann"`` in an
            experiment), or its algorithm for a run kept in memory.
        algorithm: ``"mbeann"``, ``"in-mbeann"``, ``"split-mbeann"``, ``"split-mbeann-2"`` or
            ``"openai-es"``.
        task: the task name.
        generation: the generation just evaluated (0 is the initial population).
        rows: its history rows, one per trial that advanced (the rows that ``history.csv``
            gets: ``trial``, ``best``, ``mean``, ``best_ever``, ``env_steps``, ...).
        state: the algorithm's state after the generation (an ``MBEANNState`` or
            ``ESRunState``).
        out: the run directory, or None.
        done: whether this was the run's last generation.
        index: the run's position among the runs of the loop (``run_together``'s order).
    """

    name: str
    algorithm: str
    task: str
    generation: int
    rows: tuple[dict[str, Any], ...]
    state: Any
    out: Path | None
    done: bool
    index: int = 0
    _champions: Callable[[], list[Champion]] | None = dataclasses.field(
        default=None, repr=False, compare=False
    )

    def champions(self) -> list[Champion]:
        """Per trial that advanced, the generation's best individual (computed on request:
        a callback that does not ask pays nothing).

        Returns:
            The :class:`Champion` of each trial, in the order of :attr:`rows`.
        """
        return [] if self._champions is None else self._champions()


class StopRun(Exception):  # noqa: N818 - a request, not an error
    """Raised by a callback to stop the loop after the current generation, like returning
    True: every run is checkpointed first, so ``resume`` continues it to the result of an
    uninterrupted run. The exception does not propagate; the call returns normally."""


Callback = Callable[[Generation], bool | None]
"""``callback(generation) -> bool | None``: called after every generation, once per run that
advanced, with its :class:`Generation`; returning True (or raising :class:`StopRun`) stops the
loop after that generation, with a checkpoint of every run (a stop that ``resume``
continues). Every run of the generation is reported before the loop stops."""


def check_callback(callback: Any) -> None:
    """Reject a ``callback`` that is neither None nor callable.

    Raises:
        TypeError: naming the value.
    """
    if callback is not None and not callable(callback):
        raise TypeError(
            f"callback must be a callable taking a mbeann_jax.runs.driver.Generation, or None; "
            f"got {callback!r} ({type(callback).__name__})"
        )


def check_limits(stop_after: Any, time_limit: Any, callback: Any) -> None:
    """Reject a ``stop_after`` that is not None or an integer >= 0, and a bad ``time_limit``
    or ``callback`` (:func:`~mbeann_jax.runs.deadline.check_time_limit`,
    :func:`check_callback`).

    Raises:
        ValueError, TypeError: naming the value.
    """
    if stop_after is not None and (
        isinstance(stop_after, bool) or not isinstance(stop_after, int) or stop_after < 0
    ):
        raise ValueError(f"stop_after must be an integer >= 0 or None, got {stop_after!r}")
    check_time_limit(time_limit)
    check_callback(callback)


def step(
    runs: Sequence[Run], evaluator: Evaluator
) -> tuple[list[Any], EvalResult, list[list[dict[str, Any]]]]:
    """One generation of runs that share one batch: ask, evaluate once, tell, record.

    Args:
        runs: unfinished runs whose specs share a ``batch_key``.
        evaluator: their evaluator.

    Returns:
        ``(told, result, rows)``: per run what its ``tell`` returned, the result of the whole
        batch, and per run the history rows it recorded.

    Timing columns (the same on every row of the batch): ``time_eval``, ``time_compile``
    (the evaluator's), ``time_transfer`` (host <-> device copies and the asks, whose cost is
    the genome -> network transform), ``time_host`` (the tells: selection, breeding,
    bookkeeping) and ``compiles`` (programs the evaluator compiled so far).
    """
    steps = {r.evaluation.episode_steps for r in runs}
    if len(steps) != 1:
        raise ValueError(f"runs evaluated together need one episode_steps, got {sorted(steps)}")
    t0 = time.perf_counter()
    batches = [r.ask() for r in runs]
    ask_seconds = time.perf_counter() - t0
    batch, slices = EvalBatch.concatenate(batches)
    result = evaluate_batch(evaluator, batch, steps.pop())
    t1 = time.perf_counter()
    # Each run's own capacity (its networks' bucket), not the padded batch's: a run's history
    # does not depend on the runs it shares a batch with (or on where a resume left them).
    told = [
        r.tell(b, result.episodes(sl), b.capacity)
        for r, b, sl in zip(runs, batches, slices, strict=True)
    ]
    timing = {
        "time_eval": result.eval_seconds,
        "time_host": time.perf_counter() - t1,
        "time_compile": result.compile_seconds,
        "time_transfer": result.transfer_seconds + ask_seconds,
        "compiles": int(getattr(evaluator, "n_compiles", 0)),
    }
    rows = [r.record(t, timing) for r, t in zip(runs, told, strict=True)]
    return told, result, rows


def advance(
    runs: Sequence[Run],
    *,
    progress: bool | None = None,
    stop_after: int | None = None,
    time_limit: float | None = None,
    clock: Deadline | None = None,
    desc: str = "",
    what: str = "",
    callback: Callback | None = None,
) -> str:
    """Run generations until every run is done, ``stop_after`` generations, the time limit,
    or a callback's stop request.

    Args:
        runs: the runs (each advances until it is done; a finished one drops out).
        progress: show a progress bar (default: when stderr is a terminal).
        stop_after: stop after this many generations in this call, without a checkpoint (an
            interruption; for tests).
        time_limit: seconds this call may take (see the module docstring).
        clock: the clock of a job that calls the loop several times (in place of
            ``time_limit``; its time runs from its creation).
        desc: the progress bar's label.
        what: names the runs in the time-limit message (e.g. ``"OpenAI-ES "``).
        callback: called after every generation, once per run that advanced, with its
            :class:`Generation` (see :data:`Callback`): the hook for logging, TensorBoard
            writers or early stopping.

    Returns:
        Why the loop ended: ``"done"`` (every run finished), ``"stop_after"``,
        ``"time_limit"`` or ``"callback"``.
    """
    check_limits(stop_after, time_limit, callback)
    if clock is not None and time_limit is not None:
        raise ValueError("give advance a time_limit or a clock, not both")
    if progress is None:
        progress = sys.stderr.isatty()
    groups: dict[str, list[Run]] = {}
    for r in runs:
        groups.setdefault(r.evaluation.batch_key(), []).append(r)
    totals = [r.generations for r in runs if r.generations is not None]
    bar = tqdm(
        total=max(totals) if totals else None,
        initial=min(r.generation for r in runs) if runs else 0,
        disable=not progress,
        desc=desc,
        unit="gen",
    )
    clock = Deadline(time_limit) if clock is None else clock
    generations = 0
    try:
        while not all(r.done for r in runs):
            if stop_after is not None and generations >= stop_after:
                return "stop_after"
            if clock.out_of_time(what):
                for r in runs:
                    r.checkpoint()
                return "time_limit"
            records = _generation(runs, groups, clock, bar)
            generations += 1
            if callback is not None and _stop_requested(callback, records):
                for r in runs:
                    r.checkpoint()
                last = ", ".join(f"{g.name} generation {g.generation}" for g in records)
                LOGGER.info(
                    "a callback asked to stop after %s: checkpoint saved, resume to continue",
                    last,
                )
                return "callback"
        return "done"
    except KeyboardInterrupt as interrupt:
        _save_completed(runs, interrupt)
        raise
    finally:
        bar.close()


def _generation(
    runs: Sequence[Run], groups: dict[str, list[Run]], clock: Deadline, bar: Any
) -> list[Generation]:
    """One generation of every unfinished run, a :func:`step` per batch; the progress bar and
    the log lines; the :class:`Generation` of each run that advanced."""
    t0 = time.perf_counter()
    advanced: list[tuple[Run, Any, list[dict[str, Any]]]] = []
    for group in groups.values():
        active = [r for r in group if not r.done]
        if active:
            told, _, rows = step(active, active[0].evaluator)
            advanced += zip(active, told, rows, strict=True)
    finite = [x["best_ever"] for _, _, rr in advanced for x in rr if math.isfinite(x["best_ever"])]
    clock.generation_done(t0)
    best = max(finite, default=math.nan)
    bar.set_postfix(best=f"{best:.2f}", s_per_gen=f"{clock.last_duration:.2f}")
    bar.update(1)
    index = {id(r): i for i, r in enumerate(runs)}
    records = [
        dataclasses.replace(r.generation_record(t, rr), index=index[id(r)]) for r, t, rr in advanced
    ]
    for g in records:
        _log_generation(g, clock.last_duration)
    return records


def _save_completed(runs: Sequence[Run], interrupt: KeyboardInterrupt) -> None:
    """After an interrupt: checkpoint every run at its last complete generation, adding a
    note per run to ``interrupt`` (shown under its traceback) that says what was saved."""
    for r in runs:
        out = getattr(r, "out", None)
        name = out if out is not None else getattr(r, "name", "a run")
        try:
            saved = r.save_completed()
        except Exception as e:  # e.g. a full disk: the other runs are still saved
            interrupt.add_note(f"{name}: its last complete generation could not be saved: {e}")
            continue
        if out is None:
            continue
        if saved is None:
            note = f"{out}: no generation completed, nothing saved"
        else:
            note = f"{out}: checkpoint after generation {saved - 1} saved; resume continues it"
        interrupt.add_note(note)


def _stop_requested(callback: Callback, records: list[Generation]) -> bool:
    """Call ``callback`` with every run's record (all of them, also after a stop request);
    whether any asked to stop (True or :class:`StopRun`)."""
    stop = False
    for g in records:
        try:
            stop = bool(callback(g)) or stop
        except StopRun:
            stop = True
    return stop


def _log_generation(g: Generation, seconds: float) -> None:
    """A DEBUG line of one run's generation (its trials' best, best-ever and non-finite
    episodes), and a WARNING when a trial had no finite fitness at all."""
    nonfinite = [r for r in g.rows if not math.isfinite(float(r["best"]))]
    if nonfinite:
        LOGGER.warning(
            "%s generation %d: no finite fitness in trial(s) %s (%d non-finite episode(s): NaN "
            "or infinite, each counts as -inf)",
            g.name,
            g.generation,
            ", ".join(str(int(r["trial"])) for r in nonfinite),
            sum(_nonfinite_episodes(r) for r in nonfinite),
        )
    if not LOGGER.isEnabledFor(logging.DEBUG) or not g.rows:
        return
    best = [float(r["best"]) for r in g.rows if math.isfinite(float(r["best"]))]
    ever = [float(r["best_ever"]) for r in g.rows if math.isfinite(float(r["best_ever"]))]
    LOGGER.debug(
        "%s generation %d: best %.3f, best-ever %.3f over %d trial(s), %d non-finite "
        "episode(s), %.2f s",
        g.name,
        g.generation,
        max(best, default=math.nan),
        max(ever, default=math.nan),
        len(g.rows),
        sum(_nonfinite_episodes(r) for r in g.rows),
        seconds,
    )


def _nonfinite_episodes(row: dict[str, Any]) -> int:
    """A history row's ``n_diverged`` (the episodes whose fitness was not finite), 0 if none."""
    n = float(row.get("n_diverged", 0) or 0)
    return int(n) if math.isfinite(n) else 0
