"""One run of any algorithm as the generation loop drives it: its state, history, best-ever
records, champion files and checkpoints.

:class:`AlgorithmRun` calls its algorithm's ``ask`` and ``tell``
(:mod:`mbeann_jax.algorithms.algorithm`) and owns what is the same for every algorithm: the
history rows (the algorithm's metrics plus ``best_ever``, ``capacity`` and the timing
columns), each trial's best-ever champion, the run directory (:mod:`mbeann_jax.runs.run_dir`)
and the checkpoint schedule. Only the state <-> checkpoint mapping is the algorithm's
(:mod:`mbeann_jax.runs.mbeann_checkpoint`, :mod:`mbeann_jax.runs.es_checkpoint`).
"""

from __future__ import annotations

import dataclasses
import math
import os
import warnings
from types import ModuleType
from typing import Any, NamedTuple

from mbeann_jax.algorithms.algorithm import Algorithm, Metrics
from mbeann_jax.algorithms.mbeann import MBEANN
from mbeann_jax.algorithms.openai_es import OpenAIES
from mbeann_jax.evaluation.interface import EvalBatch, EvalResult, Evaluator
from mbeann_jax.formats import checkpoint as ckpt
from mbeann_jax.formats.champion import Champion, champion_from_record, champion_record
from mbeann_jax.formats.files import finite_json, holds_no_generation, read_csv
from mbeann_jax.formats.history_io import HISTORY_COLUMNS
from mbeann_jax.runs import es_checkpoint, mbeann_checkpoint
from mbeann_jax.runs.driver import Generation
from mbeann_jax.runs.history import History
from mbeann_jax.runs.run_dir import RunDirectory, RunSpec, check_same

ES_NAME = OpenAIES.name


def algorithm_of(config: Any) -> tuple[Algorithm, ModuleType]:
    """The :class:`Algorithm` of a config and the module of its state <-> checkpoint mapping."""
    if config.algorithm == ES_NAME:
        return OpenAIES, es_checkpoint
    return MBEANN, mbeann_checkpoint


@dataclasses.dataclass(frozen=True)
class ResumePoint:
    """Where and how a run directory resumes (``RunRequest.resume``, ``resume``).

    Attributes:
        generation: resume from the checkpoint of this generation (the state before it is
            evaluated; 0 starts the run again from its initial population), dropping what
            the directory holds after it. None: the newest intact checkpoint (damaged newer
            ones are passed over with a warning).
        generations: the run's new generation count (extend or shorten it, to no fewer than
            the generations it resumes from); None keeps it.
        restart_without_checkpoint: when the directory has history rows but no complete
            checkpoint, start again from generation 0 with a warning instead of refusing.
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


class Told(NamedTuple):
    """What :meth:`AlgorithmRun.tell` hands to ``record``: the state that was asked, the
    algorithm's metrics and the capacity of the run's own networks."""

    asked: Any
    metrics: Metrics
    capacity: int


class Restored(NamedTuple):
    """A checkpoint read back: the state and the run's records of it."""

    state: Any
    history: History
    best: list[Champion | None]


class AlgorithmRun:
    """One run of any algorithm, with or without a run directory (see the module docstring).

    Attributes:
        spec: what the run is (config, trials, seed, budget).
        evaluation: the evaluation spec of its episodes (runs of one ``batch_key`` share a
            batch).
        algorithm: its :class:`Algorithm`.
        state: the algorithm's current state.
        history: every row so far.
        best: each trial's best-ever champion (None before a finite fitness).
        evaluator: the evaluator of its batch.
        generations: the generation count for the progress bar (None with a budget).
        name: its run directory's folder name, or its algorithm's.
        out: the run directory, or None.
    """

    def __init__(
        self,
        spec: RunSpec,
        out: str | os.PathLike[str] | None,
        resume: ResumePoint | None,
        evaluator: Evaluator,
    ) -> None:
        config = spec.config.resolved()
        if resume is not None and resume.generations is not None:
            config = config.replace(generations=resume.generations)
        self.spec = spec = dataclasses.replace(spec, config=config)
        self.algorithm, self.files = algorithm_of(config)
        self.evaluator, self.evaluation = evaluator, config.eval_spec()
        self.generations = config.generations if spec.env_step_budget is None else None
        self.run_dir = None if out is None else RunDirectory(out, spec)
        self.out = None if self.run_dir is None else self.run_dir.path
        self.name = config.algorithm if self.out is None else self.out.name
        self.algorithm_name = config.algorithm
        columns = (*HISTORY_COLUMNS, *self.algorithm.columns)
        restored = None if self.run_dir is None else self._open(resume)
        if restored is None:
            restored = Restored(self._init(), History(columns=columns), [None] * spec.trials)
        self.state, self.history, self.best = restored
        self.history.columns = columns
        self.checkpointed = self.state.generation if resume is not None else -1
        self._completed: tuple[Any, History, list[Champion | None]] | None = None
        if self.run_dir is not None:
            if resume is not None:
                self.run_dir.drop_after(self.state.generation)
            self.run_dir.start(self.history, self.files.record(self.state))
            if resume is not None:
                self.run_dir.best_ever(self.best)
                if self.state.done:  # a finished run's end files, had a stop come before them
                    self._final_files()

    @classmethod
    def in_memory(cls, state: Any, evaluator: Evaluator) -> AlgorithmRun:
        """A run of an existing state, without a run directory (its history starts empty)."""
        run = cls.__new__(cls)
        trials = len(state.trials) if isinstance(state.trials, list) else state.trials
        budget = getattr(state, "env_step_budget", None)
        run.spec = RunSpec(state.config, trials, state.seed, budget)
        run.algorithm, run.files = algorithm_of(state.config)
        run.evaluator, run.run_dir, run.out, run.state = evaluator, None, None, state
        run.evaluation = state.config.eval_spec()
        run.generations = state.config.generations
        run.name = run.algorithm_name = state.config.algorithm
        run.history = History(columns=(*HISTORY_COLUMNS, *run.algorithm.columns))
        run.best, run.checkpointed, run._completed = [None] * trials, -1, None
        return run

    @property
    def generation(self) -> int:
        return self.state.generation

    @property
    def done(self) -> bool:
        return self.state.done

    def _init(self) -> Any:
        spec = self.spec
        sizes = (self.evaluator.observation_size, self.evaluator.action_size)
        options = {} if spec.env_step_budget is None else {"env_step_budget": spec.env_step_budget}
        return self.algorithm.init(
            spec.config, spec.seed, sizes=sizes, trials=spec.trials, **options
        )

    # ------------------------------------------------------------------ the loop's calls

    def ask(self) -> EvalBatch:
        """The algorithm's ``ask`` of the current state."""
        return self.algorithm.ask(self.state)

    def tell(self, batch: EvalBatch, result: EvalResult, capacity: int) -> Told:
        """The algorithm's ``tell``: the run moves on to the next state."""
        asked = self.state
        self._completed = (asked, self.history, self.best)  # until record() has written it
        self.state, metrics = self.algorithm.tell(asked, result)
        return Told(asked, metrics, capacity)

    def record(self, told: Told, timing: dict[str, float]) -> list[dict[str, Any]]:
        """The generation's history rows (with ``best_ever``, ``capacity`` and ``timing``),
        the best-ever records, the files and a checkpoint on schedule; its rows."""
        best, rows, improved = list(self.best), [], []
        for row, c in zip(told.metrics.rows, told.metrics.champions, strict=True):
            ever = best[c.trial]
            if math.isfinite(c.fitness) and (ever is None or c.fitness > ever.fitness):
                best[c.trial] = ever = c
                improved.append(c)
            best_ever = math.nan if ever is None else float(ever.fitness)
            rows.append({**row, "best_ever": best_ever, "capacity": int(told.capacity), **timing})
        self.best, self.history = best, self.history.extended(rows)
        if self.run_dir is not None:
            self._write(told.metrics.champions, improved, rows)
        self._completed = None
        return rows

    def _write(
        self, champions: list[Champion], improved: list[Champion], rows: list[dict[str, Any]]
    ) -> None:
        """The generation's champion files, its rows, the final files and the checkpoint."""
        run_dir, state, config = self.run_dir, self.state, self.spec.config
        assert run_dir is not None
        for c in champions:
            if config.save_generation_champions or self._last_of(c.trial):
                run_dir.champion(f"trial{c.trial:02d}_gen{c.generation:04d}", c)
        for c in improved:
            run_dir.champion(f"trial{c.trial:02d}_best", c)
        run_dir.append(rows, self.history.columns)
        if state.done:
            self._final_files()
        every = config.checkpoint_every
        if state.done or (every > 0 and state.generation % every == 0):
            self.checkpoint()

    def _final_files(self) -> None:
        """The files the algorithm writes when the run ends (OpenAI-ES: the final centres)."""
        assert self.run_dir is not None
        for name, c in self.files.final_champions(self.state):
            self.run_dir.champion(name, c)

    def _last_of(self, trial: int) -> bool:
        """Whether the generation just told was the trial's last (the run's last, or the one
        that spent its env-step budget): its champion file is always written."""
        active = getattr(self.state, "active", None)
        return bool(self.state.done or (active is not None and not active[trial]))

    def checkpoint(self) -> None:
        """Save the state and the run's records now (nothing without a run directory, or if
        this generation is saved already)."""
        state, run_dir = self.state, self.run_dir
        if run_dir is None or self.checkpointed == state.generation:
            return
        arrays, meta = self.files.state_to_checkpoint(state)
        config = self.spec.config
        meta["history"] = finite_json(self.history.rows)
        meta["best_ever"] = [
            None if c is None else champion_record(c, config.task, config.algorithm, None)
            for c in self.best
        ]
        ckpt.save_checkpoint(
            run_dir.checkpoints, state.generation, arrays, meta, config.keep_checkpoints
        )
        self.checkpointed = state.generation

    def save_completed(self) -> int | None:
        """After an interrupt: go back to the last complete generation (dropping one under
        way) and checkpoint it; the generation count it holds, or None where nothing was saved
        (no run directory, or no generation completed)."""
        if self._completed is not None:
            (self.state, self.history, self.best), self._completed = self._completed, None
        if self.out is None or self.state.generation == 0:
            return None
        self.checkpoint()
        return int(self.state.generation)

    def generation_record(self, told: Told, rows: list[dict[str, Any]]) -> Generation:
        """The :class:`~mbeann_jax.runs.driver.Generation` handed to the callback."""
        champions = list(told.metrics.champions)
        return Generation(
            name=self.name,
            algorithm=self.algorithm_name,
            task=self.spec.config.task,
            generation=int(told.asked.generation),
            rows=tuple(dict(r) for r in rows),
            state=self.state,
            out=self.out,
            done=bool(self.done),
            _champions=lambda: champions,
        )

    # ------------------------------------------------------------------ opening

    def _open(self, point: ResumePoint | None) -> Restored | None:
        """What to resume from (None: start at generation 0), after every check."""
        run_dir, spec = self.run_dir, self.spec
        assert run_dir is not None
        has_run = (run_dir.path / "config.json").exists()
        if point is not None and not has_run:
            raise ValueError(f"{run_dir.path} holds no run to resume (no config.json)")
        if holds_no_generation(run_dir.path):
            if has_run:  # a run that failed before its first generation: this one replaces it
                run_dir.clear()
            return None
        if point is None:
            raise ValueError(
                f"{run_dir.path} already holds a run; resume it (mbeann-jax resume "
                f"{run_dir.path}) or choose another output directory"
            )
        free = ("generations",) if point.generations is not None else ()
        try:
            check_same(run_dir.path, spec, free)
        except ValueError as e:
            raise ckpt.CheckpointError(
                f"{run_dir.path}/config.json describes another run than the one requested: {e}"
            ) from None
        if point.generation == 0:
            return None
        got = ckpt.restore_intact(
            run_dir.checkpoints,
            lambda arrays, meta, step: self._restore(arrays, meta, step, free),
            step=point.generation,
            remedy=(
                f"restore {run_dir.checkpoints} from a backup, or start the run again from "
                f"generation 0 (mbeann-jax resume {run_dir.path} --from-generation 0)"
            ),
        )
        if got is None:
            return _no_checkpoint(run_dir, point)
        restored = got[0]
        if self.generations is not None and restored.state.generation > self.generations:
            steps = ", ".join(map(str, ckpt.all_steps(run_dir.checkpoints)))
            raise ValueError(
                f"{run_dir.path} resumes from generation {restored.state.generation}, past "
                f"the {self.generations} generations asked for: to shorten the run, resume "
                f"from an earlier checkpoint (--from-generation G with G <= "
                f"{self.generations}; its checkpoints: {steps})"
            )
        return restored

    def _restore(
        self, arrays: dict[str, Any], meta: dict[str, Any], step: int, free: tuple[str, ...]
    ) -> Restored:
        """``build`` of :func:`~mbeann_jax.formats.checkpoint.restore_intact`: the state and
        records of one checkpoint, checked to be this run's."""
        directory = self.run_dir.checkpoints if self.run_dir is not None else None
        try:
            state = self.files.state_from_checkpoint(arrays, meta, self.spec, self._init, free=free)
            if state.generation != step:
                raise ckpt.CheckpointDamaged(f"it holds generation {state.generation}")
            rows = [
                {k: (math.nan if v is None else v) for k, v in r.items()} for r in meta["history"]
            ]
            if "best_ever" in meta:
                best = [None if c is None else champion_from_record(c) for c in meta["best_ever"]]
            else:  # a checkpoint of 0.1.0 keeps them in the algorithm's state
                best = self.files.legacy_best(arrays, meta, state)
        except ckpt.CheckpointError as e:
            raise type(e)(f"checkpoint {step} in {directory}: {e}") from None
        except KeyError as e:
            raise ckpt.CheckpointDamaged(
                f"checkpoint {step} in {directory} is incomplete: missing {e}"
            ) from None
        except (TypeError, ValueError) as e:
            raise ckpt.CheckpointDamaged(
                f"checkpoint {step} in {directory} is inconsistent: {e}"
            ) from None
        if len(best) != self.spec.trials:
            raise ckpt.CheckpointDamaged(
                f"checkpoint {step} in {directory} holds {len(best)} best-ever records for "
                f"{self.spec.trials} trials"
            )
        return Restored(state, History(rows), best)


def _no_checkpoint(run_dir: RunDirectory, point: ResumePoint) -> None:
    """A resume that found no complete checkpoint: start again at generation 0 where nothing
    is lost (no history row yet) or where ``point`` allows it (with a warning), else refuse."""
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
            stacklevel=4,
        )
        return None
    raise ckpt.CheckpointError(
        f"{what}, so it cannot continue from where it stopped; start it again from generation "
        f"0 with `mbeann-jax resume {run_dir.path} --from-generation 0` (resume(out, "
        "generation=0)), which replaces its history, champions and checkpoints"
    )
