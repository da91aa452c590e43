"""MBEANN runs: K trials of one configuration, their run directory, checkpoints and resume.

``run(config, trials=K, seed=s, out=DIR)`` runs K independent evolutionary runs of one
configuration (:mod:`mbeann_jax.algorithms.mbeann`: the algorithm, its random streams and history
columns); ``run_together`` advances several runs in the one generation loop
(:mod:`mbeann_jax.runs.driver`), those that share an evaluation spec's ``batch_key`` in one device
batch; ``resume`` continues a run directory from its latest checkpoint. Trial k of a K-trial
run equals a 1-trial run with ``seed = s + k`` exactly (the network is padding-invariant).

Run directory (``out``): ``config.json``, ``history.csv``, ``champions/`` and
``checkpoints/`` as in ``docs/architecture.md``.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from mbeann_jax.algorithms import mbeann
from mbeann_jax.algorithms.mbeann import (
    GROUP_ELITE,
    GROUP_PARAMETER,
    GROUP_TOPOLOGY,
    HISTORY_COLUMNS,
    MBEANN,
    TIMING_COLUMNS,
    History,
    MBEANNState,
    TrialState,
    breed,
    input_clips,
)
from mbeann_jax.evaluation.interface import EvalResult, Evaluator, get_evaluator
from mbeann_jax.formats import checkpoint as ckpt
from mbeann_jax.formats.files import holds_no_generation
from mbeann_jax.runs.deadline import check_time_limit
from mbeann_jax.runs.driver import (
    AlgorithmRun,
    Callback,
    Champion,
    Told,
    advance,
    check_callback,
    step,
)
from mbeann_jax.runs.mbeann_files import (
    RunDirectory,
    champion_json,
    read_run_config,
    state_from_checkpoint,
    state_to_checkpoint,
)
from mbeann_jax.runs.memory import check_batch_fits
from mbeann_jax.settings.config import Config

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
    "champion_json",
    "input_clips",
    "open_runs",
    "read_run_config",
    "resume",
    "run",
    "run_generation",
    "run_generations_together",
    "run_together",
    "state_from_checkpoint",
    "state_to_checkpoint",
]


def run_generations_together(
    states: Sequence[MBEANNState], evaluator: Evaluator
) -> tuple[list[MBEANNState], EvalResult]:
    """One generation of several runs, evaluated in a single batched evaluator call.

    Each run draws from its own generators exactly as it would alone, and the network is
    padding-invariant, so every run's history equals the one it has alone wherever the
    evaluator's results do not depend on the other episodes of the batch: bitwise on the
    native backend and the toy task; with MJX on the MuJoCo tasks, to float32 rounding only
    (:mod:`mbeann_jax.evaluation.mjx`). This is how :func:`run_together` puts several algorithms
    of one task on the device at once.

    Args:
        states: run states sharing one task, evaluator and ``episode_steps`` (not changed).
        evaluator: the evaluator.

    Returns:
        ``(states, result)``: per run its next state (``mbeann.last_rows(state)`` are the
        generation's rows, one per trial, with the run's own ``capacity`` and the timing
        columns of the whole batch) and the evaluation of the whole batch.
    """
    if not states:
        raise ValueError("run_generations_together needs at least one run state")
    runs = [_ActiveRun.in_memory(s, evaluator) for s in states]
    _, result, _ = step(runs, evaluator)
    return [r.state for r in runs], result


def run_generation(state: MBEANNState, evaluator: Evaluator) -> tuple[MBEANNState, EvalResult]:
    """Evaluate the current generation of every trial: the next state (bred) and the result.

    Args:
        state: the run state (not changed).
        evaluator: the evaluator.

    Returns:
        ``(state, result)``: the next state (its last rows are this generation's) and the
        evaluation result of the whole batch.
    """
    (told,), result = run_generations_together([state], evaluator)
    return told, result


# ---------------------------------------------------------------------- run


def _check_run_args(config: Config, trials: Any, seed: Any, out: Any, resume: bool) -> None:
    if not isinstance(config, Config):
        raise ValueError(f"config must be a mbeann_jax Config, got {type(config).__name__}")
    config.validate()
    if isinstance(trials, bool) or not isinstance(trials, int) or trials < 1:
        raise ValueError(f"trials must be an integer >= 1, got {trials!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    if resume and out is None:
        raise ValueError("resume=True needs the run directory `out`")
    check_batch_fits(config, trials)  # before anything is built: a batch that cannot fit


@dataclasses.dataclass(frozen=True)
class ResumePoint:
    """Where and how a run directory resumes (``RunRequest.resume``, :func:`resume`).

    Attributes:
        generation: resume from the checkpoint of this generation (the state before it is
            evaluated; 0 starts the run again from its initial population), dropping what
            the directory holds after it: its history rows, champion files and newer
            checkpoints. None: the newest intact checkpoint (damaged newer ones are passed
            over with a warning, :func:`mbeann_jax.formats.checkpoint.restore_intact`).
        generations: the run's new generation count (extend a finished or unfinished run, or
            shorten one to no fewer than the generations it resumes from); None keeps it.
        restart_without_checkpoint: when the directory has history rows but never got a
            complete checkpoint (a kill before the first one), start again from generation 0
            with a warning instead of refusing (``experiment``: running its command again is
            how it continues).
    """

    generation: int | None = None
    generations: int | None = None
    restart_without_checkpoint: bool = False

    def __post_init__(self) -> None:
        for name, low in (("generation", 0), ("generations", 1)):
            value = getattr(self, name)
            if value is None:
                continue
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ValueError(f"{name} must be an integer >= {low} or None, got {value!r}")
        if self.generations is not None and self.generation is not None:
            if self.generation > self.generations:
                raise ValueError(
                    f"cannot resume from generation {self.generation} a run of "
                    f"{self.generations} generations"
                )


class _ActiveRun(AlgorithmRun):
    """One MBEANN run as the driver sees it: ``MBEANN.ask`` / ``MBEANN.tell`` of its state,
    and its files (run directory, champions, history, checkpoints on schedule)."""

    def __init__(
        self,
        config: Config,
        trials: int,
        seed: int,
        out: str | os.PathLike[str] | None,
        resume: bool | ResumePoint,
        evaluator: Evaluator,
    ) -> None:
        point = resume if isinstance(resume, ResumePoint) else (ResumePoint() if resume else None)
        config = config.resolved()
        if point is not None and point.generations is not None:
            config = config.replace(generations=point.generations)
        self.algorithm, self.config = MBEANN, config
        self.spec = config.eval_spec()
        self.generations = config.generations
        self.evaluator = evaluator
        self.run_dir = None if out is None else RunDirectory(out, config, trials, seed)
        self._names(config)
        state = None
        if self.run_dir is not None:
            state = self._open(self.run_dir, config, trials, seed, point)
        if state is None:
            sizes = (evaluator.observation_size, evaluator.action_size)
            state = MBEANN.init(config, seed, sizes=sizes, trials=trials)
        self.state = state
        self.checkpointed = state.generation if point is not None else -1
        if self.run_dir is not None:
            if point is not None:
                self.run_dir.drop_after(state)
            self.run_dir.start(state.history)
            if point is not None:
                self.run_dir.restore_champions(state)

    @staticmethod
    def _open(
        run_dir: RunDirectory,
        config: Config,
        trials: int,
        seed: int,
        point: ResumePoint | None,
    ) -> MBEANNState | None:
        """The state to resume from (None: start at generation 0), after every check."""
        has_run = (run_dir.path / "config.json").exists()
        if point is None:
            if has_run and not holds_no_generation(run_dir.path):
                raise ValueError(
                    f"{run_dir.path} already holds a run; resume it (mbeann-jax resume "
                    f"{run_dir.path}) or choose another output directory"
                )
            if has_run:  # a run that failed before its first generation: this one replaces it
                run_dir.clear()
            return None
        if not has_run:
            raise ValueError(f"{run_dir.path} holds no run to resume (no config.json)")
        saved_config, saved_trials, saved_seed = read_run_config(run_dir.path)
        if point.generations is not None:
            saved_config = saved_config.replace(generations=point.generations)
        if saved_config != config or saved_trials != trials or saved_seed != seed:
            raise ckpt.CheckpointError(
                f"{run_dir.path}/config.json describes another run than the one requested"
            )
        if point.generation == 0:
            return None
        directory = run_dir.checkpoints

        def build(arrays: dict[str, Any], meta: dict[str, Any], step: int) -> MBEANNState:
            try:  # config.json holds the generation count (an extended run's is new)
                state = state_from_checkpoint(
                    arrays, meta, config, trials, seed, free=("generations",)
                )
            except ckpt.CheckpointError as e:
                raise type(e)(f"checkpoint {step} in {directory}: {e}") from None
            if state.generation != step:
                raise ckpt.CheckpointDamaged(
                    f"checkpoint {step} in {directory} holds generation {state.generation}"
                )
            return state

        remedy = (
            f"restore {directory} from a backup, or start the run again from generation 0 "
            f"(mbeann-jax resume {run_dir.path} --from-generation 0)"
        )
        got = ckpt.restore_intact(directory, build, step=point.generation, remedy=remedy)
        if got is None:
            return _no_checkpoint(run_dir, point)
        state = got[0]
        if state.generation > config.generations:
            steps = ", ".join(map(str, ckpt.all_steps(directory)))
            raise ValueError(
                f"{run_dir.path} resumes from generation {state.generation}, past the "
                f"{config.generations} generations asked for: to shorten the run, resume "
                f"from an earlier checkpoint (--from-generation G with G <= "
                f"{config.generations}; its checkpoints: {steps})"
            )
        return state

    @classmethod
    def in_memory(cls, state: MBEANNState, evaluator: Evaluator) -> _ActiveRun:
        """A run of an existing state, without a run directory."""
        run = cls.__new__(cls)
        run.algorithm, run.config, run.spec = MBEANN, state.config, state.config.eval_spec()
        run.generations = state.config.generations
        run.evaluator, run.run_dir, run.state, run.checkpointed = evaluator, None, state, -1
        run._names(state.config)
        return run

    def _names(self, config: Config) -> None:
        """The run's name, algorithm and directory as its callback records give them."""
        self.algorithm_name = config.algorithm
        self.out = None if self.run_dir is None else self.run_dir.path
        self.name = config.algorithm if self.out is None else self.out.name

    def champions(self, told: Told, after: MBEANNState) -> list[Champion]:
        """Per trial, the generation's best genome (what its generation champion file holds)."""
        return [
            Champion(b.trial, b.generation, b.fitness, b.genome, b.normalizer)
            for b, _ in mbeann.champions(told.asked, after)
        ]

    def write(self, told: Told, timing: dict[str, float]) -> list[dict[str, Any]]:
        """Add the batch's columns to the rows, write the generation (champions, history,
        a checkpoint on schedule); its rows."""
        columns = {"capacity": int(told.capacity), **timing}
        self.state = mbeann.with_columns(self.state, columns)
        rows = mbeann.last_rows(self.state)
        run_dir = self.run_dir
        if run_dir is None:
            return rows
        every, g = self.config.checkpoint_every, self.state.generation
        run_dir.champions_of(mbeann.champions(told.asked, self.state), g == self.config.generations)
        run_dir.append(rows)
        if g == self.config.generations or (every > 0 and g % every == 0):
            self.checkpoint()
        return rows

    def checkpoint(self) -> None:
        """Save the state now (nothing without a run directory or if already saved)."""
        state, run_dir = self.state, self.run_dir
        if run_dir is None or self.checkpointed == state.generation:
            return
        arrays, meta = state_to_checkpoint(state)
        ckpt.save_checkpoint(
            run_dir.checkpoints, state.generation, arrays, meta, self.config.keep_checkpoints
        )
        self.checkpointed = state.generation


def _no_checkpoint(run_dir: RunDirectory, point: ResumePoint) -> None:
    """A resume that found no complete checkpoint: start again at generation 0 where nothing
    is lost (no history row yet) or where ``point`` allows it (with a warning), else refuse."""
    import warnings

    from mbeann_jax.formats.files import read_csv

    try:
        rows = read_csv(run_dir.history)[1]
    except FileNotFoundError:
        rows = []
    if not rows:
        return None
    gens = len({r[0] for r in rows})
    what = (
        f"{run_dir.path} has {gens} generation{'s' if gens != 1 else ''} in history.csv but no "
        f"complete checkpoint in {run_dir.checkpoints}"
    )
    if point.restart_without_checkpoint:
        warnings.warn(
            f"{what} (stopped before its first checkpoint): starting it again from generation 0",
            ckpt.CheckpointWarning,
            stacklevel=3,
        )
        return None
    raise ckpt.CheckpointError(
        f"{what}, so it cannot continue from where it stopped; start it again from generation "
        f"0 with `mbeann-jax resume {run_dir.path} --from-generation 0` (resume(out, "
        "generation=0)), which replaces its history, champions and checkpoints"
    )


def run(
    config: Config,
    trials: int = 1,
    seed: int = 0,
    out: str | os.PathLike[str] | None = None,
    *,
    resume: bool = False,
    progress: bool | None = None,
    evaluator: Evaluator | None = None,
    stop_after: int | None = None,
    time_limit: float | None = None,
    callback: Callback | None = None,
) -> History:
    """Run ``trials`` independent evolutionary runs of ``config`` (batched on the device).

    Args:
        config: the configuration (e.g. ``presets.paper("HalfCheetah-v5", "split-mbeann")``).
        trials: K, the number of independent trials; trial k has seed ``seed + k``.
        seed: the run seed.
        out: run directory (config.json, history.csv, champions/, checkpoints/); None keeps
            everything in memory.
        resume: continue from the newest intact checkpoint in ``out`` (its configuration,
            trials and seed must equal these; see :func:`resume`).
        progress: show a progress bar (default: when stderr is a terminal).
        evaluator: an evaluator to use (default: the cached one of the config's backend).
        stop_after: stop after this many generations in this call without a final
            checkpoint (simulates an interruption; for tests).
        time_limit: seconds this call may take: it stops before a generation that would end
            past it (judged by the previous generation's duration) with a checkpoint, so a
            job under a wall-clock limit ends cleanly and ``resume`` continues it.
        callback: called after every generation with a
            :class:`~mbeann_jax.runs.driver.Generation` (the rows of the generation, one per
            trial, its champions and the state); returning True or raising
            :class:`~mbeann_jax.runs.driver.StopRun` stops after that generation with a
            checkpoint, which :func:`resume` continues to the result of an uninterrupted run.
            A ``KeyboardInterrupt`` (Ctrl-C) also stops it with a checkpoint, of the last
            complete generation, and goes on (``mbeann_jax.runs.driver``).

    Returns:
        The :class:`History` (all generations, including those before a resume).

    Raises:
        ValueError: on bad arguments, or a run directory that already holds a run (a
            completed generation: a ``history.csv`` row or a checkpoint) when ``resume`` is
            False; one that holds none (a run that failed before its first generation) is
            replaced.
        TypeError: a ``callback`` that is not callable.
        mbeann_jax.formats.checkpoint.CheckpointError: when resuming from a damaged checkpoint or
            one of another configuration.

    Example:
        >>> from mbeann_jax import presets
        >>> h = run(presets.paper("PointReach-v0", "split-mbeann"), trials=2)  # doctest: +SKIP
    """
    _check_run_args(config, trials, seed, out, resume)
    check_time_limit(time_limit)
    check_callback(callback)
    if evaluator is None:
        evaluator = get_evaluator(config.eval_spec())
    active = _ActiveRun(config, trials, seed, out, resume, evaluator)
    desc = f"{config.algorithm} {config.task}"
    limits = dict(stop_after=stop_after, time_limit=time_limit, callback=callback)
    advance([active], progress=progress, desc=desc, **limits)
    return active.state.history


@dataclasses.dataclass(frozen=True)
class RunRequest:
    """One run of :func:`run_together`: the arguments of :func:`run` it stands for.

    Attributes:
        config: the configuration.
        trials: K.
        seed: the run seed (trial k has seed ``seed + k``).
        out: run directory, or None to keep the run in memory.
        resume: continue from the newest intact checkpoint in ``out`` (True), or as a
            :class:`ResumePoint` says.
    """

    config: Config
    trials: int = 1
    seed: int = 0
    out: str | os.PathLike[str] | None = None
    resume: bool | ResumePoint = False


def open_runs(
    requests: Sequence[RunRequest], evaluator: Evaluator | None = None
) -> list[_ActiveRun]:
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
        _check_run_args(r.config, r.trials, r.seed, r.out, r.resume)
        key = r.config.eval_spec().batch_key()
        keys.append(key)
        if key not in evaluators:
            evaluators[key] = (
                evaluator if evaluator is not None else get_evaluator(r.config.eval_spec())
            )
    if evaluator is not None and len(evaluators) > 1:
        raise ValueError(
            "run_together's evaluator serves one batch, but these runs differ in task, backend, "
            "environment options, chunking, devices or episode_steps"
        )
    return [
        _ActiveRun(r.config, r.trials, r.seed, r.out, r.resume, evaluators[key])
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
    environment options, chunking, devices and ``episode_steps``); the input clip goes per
    episode, so with the paper's presets all four algorithms of one task share one
    batch (MBEANN's episodes are not clipped, the others' are). Each generation, every group of
    unfinished runs is evaluated with one call: the batch is the sum of the runs'
    ``trials * population``. A larger batch is what the GPU needs to approach its throughput
    ceiling (``benchmarks/env_throughput.py``).

    Every run's history, champions and checkpoints are those that :func:`run` gives it alone:
    its host randomness is its own, and its episodes are bitwise the same in any batch on the
    native backend and the toy task (with MJX on the MuJoCo tasks, to float32 rounding, which
    the dynamics amplify: :mod:`mbeann_jax.evaluation.mjx`). Runs may be at different generations
    (one resumed from a later checkpoint) and may have different generation counts; a finished
    run drops out.

    Args:
        requests: the runs (distinct ``out`` directories).
        progress: show one progress bar for all (default: when stderr is a terminal).
        stop_after: stop after this many lockstep generations in this call.
        time_limit: seconds this call may take (as in :func:`run`).
        callback: called after every generation, once per run that advanced (as in
            :func:`run`; :attr:`~mbeann_jax.runs.driver.Generation.index` is the run's position
            in ``requests``); a stop request stops every run, each with a checkpoint.
        evaluator: the evaluator of every run, in place of the cached one of each run's
            settings; all runs must then share one batch (the same ``batch_key``).

    Returns:
        Each run's :class:`History`, in the order of ``requests``.

    Raises:
        ValueError: on bad arguments (as :func:`run`), two runs with one ``out``, or an
            ``evaluator`` given for runs that do not share one batch.
    """
    check_time_limit(time_limit)
    check_callback(callback)
    active = open_runs(requests, evaluator)
    tasks = sorted({r.config.task for r in requests})
    desc = f"{len(active)} runs {','.join(tasks)}"
    limits = dict(stop_after=stop_after, time_limit=time_limit, callback=callback)
    advance(active, progress=progress, desc=desc, **limits)
    return [a.state.history for a in active]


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
    """Continue the run in ``out`` from its newest intact checkpoint, to its configured end.

    A damaged newest checkpoint is passed over for the newest intact one, with a
    :class:`~mbeann_jax.formats.checkpoint.CheckpointWarning` naming both (the damaged one is
    moved to ``checkpoints.damaged/``). A run directory with history rows but no complete
    checkpoint is refused (``CheckpointError``; ``generation=0`` starts it again); one without
    any row starts at generation 0.

    Args:
        out: the run directory.
        generation: resume from the checkpoint of this generation instead (it must be in
            ``checkpoints/``; 0 starts again from the initial population): the history rows,
            generation champions and checkpoints after it are dropped, the best-ever champions
            rewritten from it, and the run goes on as it did (bitwise on the native backend
            and the toy task).
        generations: the run's new generation count: extends a finished (or unfinished) run,
            which then equals a run started with ``generations`` (or shortens one, not below
            the generation it resumes from). ``config.json`` records the new count.
        progress: show a progress bar (default: when stderr is a terminal).
        evaluator: an evaluator to use (default: the cached one of the config's backend).
        stop_after: stop after this many generations in this call (as in :func:`run`).
        time_limit: seconds this call may take (as in :func:`run`).
        callback: called after every generation (as in :func:`run`).

    Returns:
        The full :class:`History`.

    Raises:
        mbeann_jax.formats.files.FileError: when ``out`` is no MBEANN run directory or its
            ``config.json`` is damaged.
        mbeann_jax.formats.checkpoint.CheckpointError: no usable checkpoint (see above), the
            given ``generation`` has none, or it is damaged.
        ValueError: on bad arguments.
    """
    point = ResumePoint(generation=generation, generations=generations)
    check_callback(callback)
    config, trials, seed = read_run_config(out)
    check_time_limit(time_limit)
    if point.generations is not None:
        config = config.replace(generations=point.generations)
    _check_run_args(config, trials, seed, out, True)
    if evaluator is None:
        evaluator = get_evaluator(config.eval_spec())
    active = _ActiveRun(config, trials, seed, out, point, evaluator)
    desc = f"{config.algorithm} {config.task}"
    limits = dict(stop_after=stop_after, time_limit=time_limit, callback=callback)
    advance([active], progress=progress, desc=desc, **limits)
    return active.state.history
