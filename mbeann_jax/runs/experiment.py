"""``experiment(task, algorithms, trials, out, **overrides)``: the paper's comparison, resumable.

Every algorithm runs ``trials`` trials of its preset (``presets.for_task``, the overrides
applied) into ``out/<algorithm>/``, the MBEANN variants in one device batch; calling it again
skips complete runs, resumes partial ones and starts the rest. ``"openai-es"`` adds the
baseline at SPLIT-MBEANN's env-step budget (or ``es_env_steps``). Behaviour in detail:
``docs/architecture.md`` ("Module notes").
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mbeann_jax.algorithms.algorithm import check_trials_seed
from mbeann_jax.formats import checkpoint as ckpt
from mbeann_jax.formats.files import FileError, holds_no_generation, read_json
from mbeann_jax.formats.history_io import run_difference
from mbeann_jax.runs.algorithm_run import ES_NAME
from mbeann_jax.runs.deadline import Deadline
from mbeann_jax.runs.driver import Callback, advance, check_callback
from mbeann_jax.runs.evolution import ResumePoint, RunRequest, open_runs
from mbeann_jax.runs.run_dir import (
    STATUS_COMPLETE,
    STATUS_NEW,
    STATUS_PARTIAL,
    RunSpec,
    env_steps_of_run,
    saved_identity,
)
from mbeann_jax.runs.run_dir import run_status as run_dir_status
from mbeann_jax.settings import es_config, presets
from mbeann_jax.settings.config import ALGORITHMS

__all__ = ["STATUS_COMPLETE", "STATUS_NEW", "STATUS_PARTIAL", "experiment", "run_status"]


@dataclasses.dataclass
class ExperimentResult:
    """What :func:`experiment` did.

    Attributes:
        out: the experiment directory.
        task: the task.
        trials: trials per algorithm.
        seed: the shared seed.
        run_dirs: algorithm -> its run directory.
        actions: algorithm -> what this call did: ``"ran"``, ``"resumed"``, ``"skipped"``
            (complete), ``"rerun"`` (a partial OpenAI-ES run without a checkpoint),
            ``"waiting"`` (OpenAI-ES, until the MBEANN runs are complete) or ``"deferred"``
            (not started: with a time limit, the MBEANN runs took this call).
        status: algorithm -> ``"complete"`` or ``"partial"`` after this call.
    """

    out: Path
    task: str
    trials: int
    seed: int
    run_dirs: dict[str, Path]
    actions: dict[str, str]
    status: dict[str, str]

    @property
    def complete(self) -> bool:
        """True when every algorithm's run is complete."""
        return all(s == STATUS_COMPLETE for s in self.status.values())


def parse_algorithms(algorithms: str | Sequence[str] | None) -> list[str]:
    """Validate a list of algorithm names (a comma-separated string is accepted).

    Args:
        algorithms: names, ``"mbeann,split-mbeann"``, or None for all four.

    Returns:
        The names, in the given order.

    Raises:
        ValueError: for an unknown or repeated name, or an empty list.
    """
    known = (*ALGORITHMS, ES_NAME)
    if algorithms is None:
        return list(ALGORITHMS)
    if isinstance(algorithms, str):
        algorithms = [a.strip() for a in algorithms.split(",") if a.strip()]
    names = [str(a).strip().lower() for a in algorithms]
    if not names:
        raise ValueError("no algorithm given")
    for a in names:
        if a not in known:
            raise ValueError(f"unknown algorithm {a!r}; choose from {', '.join(known)}")
    dup = sorted({a for a in names if names.count(a) > 1})
    if dup:
        raise ValueError(f"algorithm(s) listed twice: {', '.join(dup)}")
    return names


def run_status(run_dir: str | os.PathLike[str], config: Any, trials: int, seed: int) -> str:
    """Whether a run directory is new, partial or complete for this configuration.

    Args:
        run_dir: the algorithm's run directory.
        config: the requested ``Config``.
        trials: the requested number of trials.
        seed: the requested seed.

    Returns:
        :data:`STATUS_NEW` (no ``config.json``, or no completed generation: the directory of a
        run that failed before its first one, which the new run replaces),
        :data:`STATUS_PARTIAL` or :data:`STATUS_COMPLETE` (``history.csv`` has generations
        ``0..G-1`` for every trial).

    Raises:
        ValueError: if the directory holds a run of another configuration, trials or seed
            that completed a generation.
    """
    path = Path(run_dir)
    config = config.resolved()  # the physics a run records
    spec = RunSpec(config, int(trials), int(seed))
    if not holds_no_generation(path) and (path / "config.json").exists():
        stored = saved_identity(path, spec)["config"]
        wanted = spec.identity()
        longer = (
            dict(saved_identity(path, spec), config={**stored, "generations": config.generations})
            if isinstance(stored, dict)
            else {}
        )
        if (
            isinstance(stored, dict)
            and stored != wanted["config"]
            and not run_difference(longer, wanted)
        ):
            raise ValueError(
                f"{path} holds this experiment's run with {stored.get('generations')} "
                f"generations, not {config.generations}: an experiment's generation count "
                "cannot change (its OpenAI-ES baseline's budget is SPLIT-MBEANN's whole run); "
                f"extend one run with `mbeann-jax resume {path} --generations "
                f"{config.generations}`, or run the longer experiment into another directory"
            )
    return run_dir_status(path, spec)


def experiment(
    task: str,
    algorithms: str | Sequence[str] | None = None,
    trials: int = 30,
    out: str | os.PathLike[str] = "runs/experiment",
    seed: int = 0,
    *,
    progress: bool | None = None,
    stop_after: int | None = None,
    batch_algorithms: bool = True,
    time_limit: float | None = None,
    es_env_steps: int | None = None,
    es_trials: int | None = None,
    es_seed: int | None = None,
    callback: Callback | None = None,
    **overrides: Any,
) -> ExperimentResult:
    """Run (or resume) every algorithm on one task, each into ``out/<algorithm>/``.

    Args:
        task: the task, e.g. ``"HalfCheetah-v5"`` (or the toy ``"PointReach-v0"``).
        algorithms: names (or a comma-separated string); None for the paper's four.
        trials: independent trials per algorithm (30 in the paper).
        out: the experiment directory.
        seed: the seed shared by all algorithms (trial k has seed ``seed + k``).
        progress: show progress bars (default: when stderr is a terminal).
        stop_after: run at most this many generations per algorithm in this call (the next
            call resumes from the latest checkpoint; set ``checkpoint_every`` accordingly).
        batch_algorithms: advance the MBEANN algorithms in lockstep, those that share an
            evaluator in one device batch (:func:`mbeann_jax.runs.evolution.run_together`; the
            results are the same as one after the other, the device batches are larger);
            False runs them one after the other.
        time_limit: seconds this call may run: it stops cleanly with a checkpoint before a
            generation that would end past it (see :func:`mbeann_jax.runs.evolution.run`); the
            next call resumes. Every run advances under the one clock of the call: with
            ``batch_algorithms=False`` each algorithm gets what the earlier ones left, and
            a baseline that waited for the MBEANN runs gets what they left, its first
            generation judged by their last one; a run the limit leaves no time for is
            ``"deferred"`` to the next call.
        es_env_steps: the OpenAI-ES baseline's env-step budget per trial (an integer >= 1),
            in place of SPLIT-MBEANN's; needs ``"openai-es"`` among the algorithms. With its
            budget known, the baseline need not wait for the MBEANN runs: while they run
            (``batch_algorithms``), it runs beside them, its episodes in their device batch
            (:mod:`mbeann_jax.runs.driver`; each run's results are those it has alone, to the
            rounding that a batch changes on MJX).
        es_trials: the baseline's number of trials, when it differs from ``trials`` (for
            example all 30 trials of a baseline that runs beside the second half of a 30-trial
            experiment); needs ``es_env_steps``.
        es_seed: the baseline's first seed, when it differs from ``seed``; needs
            ``es_env_steps``.
        callback: called after every generation, once per run that advanced, with a
            :class:`~mbeann_jax.runs.driver.Generation` (its ``name`` is the algorithm), as in
            :func:`mbeann_jax.runs.evolution.run`. A stop request (True, or
            :class:`~mbeann_jax.runs.driver.StopRun`) ends this call after that generation
            with a checkpoint of every run: the runs not started yet are ``"deferred"`` and
            calling ``experiment`` again continues to the result of an uninterrupted one.
        **overrides: ``Config`` settings applied to every algorithm (``population``,
            ``generations``, ``episode_steps``, ``backend``, ...); None values are ignored.
            The baseline takes from them what applies to it (its evaluator's settings,
            ``checkpoint_every`` and ``keep_checkpoints``).

    Returns:
        An :class:`ExperimentResult`.

    Raises:
        ValueError: on an unknown algorithm or setting, or a run directory holding another
            run (see :func:`run_status`).
        TypeError: a ``callback`` that is not callable.
    """
    check_callback(callback)
    names = parse_algorithms(algorithms)
    # The ES baseline runs after the MBEANN algorithms so it can take their env-step budget.
    names = [a for a in names if a != ES_NAME] + [a for a in names if a == ES_NAME]
    check_trials_seed(trials, seed)
    if stop_after is not None and (not isinstance(stop_after, int) or stop_after < 1):
        raise ValueError(f"stop_after must be an integer >= 1 or None, got {stop_after!r}")
    _check_es_options(names, es_env_steps, es_trials, es_seed)
    trials, seed = int(trials), int(seed)
    es = (
        trials if es_trials is None else int(es_trials),
        seed if es_seed is None else int(es_seed),
        None if es_env_steps is None else int(es_env_steps),
    )
    configs: dict[str, Any] = {
        a: presets.for_task(task, a, **overrides) for a in names if a != ES_NAME
    }
    if ES_NAME in names:
        in_mbeann = presets.for_task(task, "in-mbeann", **overrides)
        configs[ES_NAME] = es_config.from_mbeann_config(in_mbeann)
    root = Path(out)
    _check_record(root, task)
    root.mkdir(parents=True, exist_ok=True)
    limits = dict(progress=progress, stop_after=stop_after, callback=callback)
    job = _Experiment(task, root, configs, trials, seed, es, Deadline(time_limit), limits)
    job.write_record(names, {k: v for k, v in overrides.items() if v is not None})
    stopped = job.run_mbeann(batch_algorithms)
    job.run_baseline(stopped)
    return ExperimentResult(
        out=root,
        task=task,
        trials=trials,
        seed=seed,
        run_dirs={a: root / a for a in names},
        actions=job.actions,
        status=job.statuses,
    )


def _check_es_options(names: list[str], es_env_steps: Any, es_trials: Any, es_seed: Any) -> None:
    """Refuse a bad ``es_env_steps`` / ``es_trials`` / ``es_seed``, or one without the baseline."""
    for name, value, minimum in (
        ("es_env_steps", es_env_steps, 1),
        ("es_trials", es_trials, 1),
        ("es_seed", es_seed, 0),
    ):
        if value is None:
            continue
        integer = isinstance(value, int | np.integer) and not isinstance(value, bool)
        if not integer or value < minimum:
            raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
        if name != "es_env_steps" and es_env_steps is None:
            raise ValueError(f"{name} needs es_env_steps (the baseline's budget given outright)")
    if es_env_steps is not None and ES_NAME not in names:
        raise ValueError(
            f"es_env_steps is the {ES_NAME} baseline's budget, but the algorithms "
            f"({', '.join(names)}) do not include {ES_NAME}"
        )


_AGAIN = ResumePoint(restart_without_checkpoint=True)
"""How an experiment resumes a partial run: from its newest intact checkpoint, or, stopped
before its first checkpoint, from generation 0 with a warning (running the command again is
how it goes on)."""


class _Experiment:
    """One call of :func:`experiment`: its runs' statuses, its record and what it did."""

    def __init__(
        self,
        task: str,
        root: Path,
        configs: dict[str, Any],
        trials: int,
        seed: int,
        es: tuple[int, int, int | None],
        clock: Deadline,
        limits: dict[str, Any],
    ) -> None:
        self.task, self.root, self.configs = task, root, configs
        self.trials, self.seed = trials, seed
        self.es_trials, self.es_seed, self.es_env_steps = es
        self.clock, self.limits = clock, dict(limits, clock=clock)
        self.mbeann = [a for a in configs if a != ES_NAME]
        self.statuses = {a: self.status_of(a) for a in configs}
        self.actions = {a: "skipped" for a, s in self.statuses.items() if s == STATUS_COMPLETE}
        self.record: dict[str, Any] = {}

    def es_budget(self) -> int | None:
        """The baseline's budget: the one given, else SPLIT-MBEANN's mean (once it ran)."""
        if self.es_env_steps is not None:
            return self.es_env_steps
        split = self.root / "split-mbeann"
        return env_steps_of_run(split, "mean") if (split / "history.csv").exists() else None

    def status_of(self, a: str) -> str:
        if a == ES_NAME:
            spec = RunSpec(self.configs[a], self.es_trials, self.es_seed, self.es_budget())
            return run_dir_status(self.root / a, spec)
        return run_status(self.root / a, self.configs[a], self.trials, self.seed)

    def write_record(self, names: list[str], overrides: dict[str, Any]) -> None:
        """Write ``experiment.json``: the request and each algorithm's status."""
        self.record = {
            "format": "mbeann_jax.experiment",
            "task": self.task,
            "algorithms": names,
            "trials": self.trials,
            "seed": self.seed,
            "overrides": overrides,
            **({"es_env_steps": self.es_env_steps} if self.es_env_steps is not None else {}),
            **({"es_trials": self.es_trials} if self.es_trials != self.trials else {}),
            **({"es_seed": self.es_seed} if self.es_seed != self.seed else {}),
            "status": dict(self.statuses),
        }
        _write_record(self.root, self.record)

    def update(self, a: str, action: str) -> None:
        """Record what was done to ``a`` and its status now."""
        self.actions[a] = action
        self.statuses[a] = self.status_of(a)
        self.record["status"] = dict(self.statuses)
        _write_record(self.root, self.record)

    def request(self, a: str) -> RunRequest:
        """The run of algorithm ``a``, resuming it where it is partial."""
        resume = _AGAIN if self.statuses[a] == STATUS_PARTIAL else False
        if a == ES_NAME:
            args = (self.es_trials, self.es_seed, self.root / a, resume, self.es_budget())
            return RunRequest(self.configs[a], *args)
        return RunRequest(self.configs[a], self.trials, self.seed, self.root / a, resume)

    def baseline_action(self) -> str:
        """What opening the baseline now does: ``"resumed"``, ``"rerun"`` or ``"ran"``."""
        if self.statuses[ES_NAME] != STATUS_PARTIAL:
            return "ran"
        checkpoints = self.root / ES_NAME / "checkpoints"
        return "resumed" if ckpt.latest_step(checkpoints) is not None else "rerun"

    @property
    def baseline_todo(self) -> bool:
        return ES_NAME in self.statuses and self.statuses[ES_NAME] != STATUS_COMPLETE

    def run_mbeann(self, batch: bool) -> bool:
        """Advance the MBEANN runs (in lockstep with ``batch``, the baseline beside them when
        its budget is given); whether a callback stopped the call."""
        pending = [a for a in self.mbeann if self.statuses[a] != STATUS_COMPLETE]
        requests = {a: self.request(a) for a in pending}
        if not batch:
            stopped = False
            for a, r in requests.items():
                if stopped or self.clock.out_of_time(quiet=True):
                    self.actions[a] = "deferred"  # the time or a callback stopped the call
                    continue
                why = advance(open_runs([r]), desc=f"{a} {self.task}", **self.limits)
                stopped = why == "callback"
                self.update(a, "resumed" if r.resume else "ran")
            return stopped
        beside = self.baseline_todo and self.es_env_steps is not None
        names = [*pending, ES_NAME] if beside else pending
        if beside:
            requests[ES_NAME], es_action = self.request(ES_NAME), self.baseline_action()
        runs = open_runs(list(requests.values())) if requests else []
        stopped = bool(runs) and (
            advance(runs, desc=f"{len(runs)} runs {self.task}", **self.limits) == "callback"
        )
        for a in names:
            self.update(
                a, es_action if a == ES_NAME else ("resumed" if requests[a].resume else "ran")
            )
        return stopped

    def run_baseline(self, stopped: bool) -> None:
        """Run the baseline after the MBEANN runs, once they are complete (its budget is
        SPLIT-MBEANN's whole run), with what the call's time leaves."""
        if not self.baseline_todo or ES_NAME in self.actions:
            return
        if not all(self.statuses[a] == STATUS_COMPLETE for a in self.mbeann):
            self.actions[ES_NAME] = "waiting"
        elif stopped or self.clock.out_of_time(quiet=True):
            self.actions[ES_NAME] = "deferred"  # the time limit is spent; the next call starts it
        else:
            action = self.baseline_action()
            advance(open_runs([self.request(ES_NAME)]), what="OpenAI-ES ", **self.limits)
            self.update(ES_NAME, action)


def _check_record(root: Path, task: str) -> None:
    """Read an existing ``experiment.json`` before anything is written: a damaged one, or one
    of another task, is an error naming it (never overwritten unread), unless none of the
    experiment's runs completed a generation (an experiment that failed before its first one
    is the new one's to replace)."""
    path = root / "experiment.json"
    if not path.exists():
        return
    if all(holds_no_generation(d) for d in root.iterdir() if d.is_dir()):
        return
    what = "an experiment record (a JSON object)"
    fix = "; restore it, or delete it to have it written again"
    try:
        record = read_json(path, what)
    except FileError as e:
        raise FileError(path, str(e).removeprefix(f"{path} ") + fix) from None
    if record.get("format") != "mbeann_jax.experiment":
        raise FileError(path, f"is not {what}: its format is {record.get('format')!r}{fix}")
    if record.get("task") != task:
        raise FileError(
            path,
            f"records an experiment on {record.get('task')!r}, not {task!r}: give the same task "
            "or another output directory",
        )


def _write_record(root: Path, record: dict[str, Any]) -> None:
    tmp = root / "experiment.json.tmp"
    tmp.write_text(json.dumps(record, indent=1, default=str))
    os.replace(tmp, root / "experiment.json")
