"""OpenAI-ES runs: K trials of the baseline, their run directory, checkpoints and resume.

The algorithm is :class:`mbeann_jax.algorithms.openai_es.OpenAIES` (init / ask / tell over an
``ESRunState``: its random streams, normalization, budget and history columns); this module
runs it through the one generation loop (:mod:`mbeann_jax.runs.driver`) and owns its files.

Run directory: readable like MBEANN's (``config.json`` with ``"task"`` and ``"algorithm":
"openai-es"``, ``history.csv`` with the columns of ``docs/architecture.md`` and
``champions/``). As in ``evolution``, ``env_steps`` is the generation's own env steps of that
trial (the centre's episode included), ``best``, ``mean``, ``std``, ``min`` are over the
non-diverged perturbed episodes (NaN if all diverged), and ``n_diverged`` / ``best_ever``
follow; ``center`` is the unperturbed parameters' return (when ``eval_center``) and
``env_steps_total`` the trial's cumulative env steps. The size columns are the fixed
network's.

Checkpoints and resume: like MBEANN's, a run directory gets ``checkpoints/`` (orbax,
:mod:`mbeann_jax.formats.checkpoint`; every ``checkpoint_every`` generations, default 10, and
after the last). A checkpoint holds the whole ``ESRunState`` (ES parameters, Adam state, JAX
keys, numpy generator states, normalizer sums, generation, per-trial env steps, best-ever
records, history rows), so ``run_openai_es(..., resume=True)`` continues an interrupted run
bit for bit: its ``history.csv`` and champions equal an uninterrupted run's (timing columns
aside). Resuming checks that ``config.json`` and the checkpoint describe the requested run (a
``ValueError`` / ``CheckpointError`` names each differing setting); a damaged checkpoint is a
``CheckpointError``, never a silent restart. :func:`run_status` says ``"partial"`` for any
unfinished run; :func:`latest_checkpoint` tells whether it resumes from a checkpoint or (none
yet) starts again.

Champion files have MBEANN's format (``{"task", "algorithm", "trial", "generation",
"fitness", "genome", "normalizer"}``): ``trial{k:02d}_gen{g:04d}.json`` is the best perturbed
network of generation g (with the statistics that generation ran with; without
``save_generation_champions``, only of each trial's last generation: the run's last one, or the
one that spent the trial's env-step budget),
``trial{k:02d}_best.json`` the best ever, and ``trial{k:02d}_final_center.json`` the final
unperturbed parameters theta with the final statistics (``fitness`` null: not evaluated).
"""

from __future__ import annotations

__all__ = [
    "CHECKPOINT_KIND",
    "DEFAULT_CHECKPOINT_EVERY",
    "HISTORY_COLUMNS",
    "KEEP_CHECKPOINTS",
    "RUN_FORMAT",
    "ESHistory",
    "env_steps_of_run",
    "latest_checkpoint",
    "open_run",
    "run_openai_es",
    "run_status",
]

import dataclasses
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from mbeann_jax.algorithms import openai_es
from mbeann_jax.algorithms.fixed_topology import FixedTopology, params_to_genome
from mbeann_jax.algorithms.openai_es import ESRunState, OpenAIES
from mbeann_jax.formats import checkpoint as ckpt
from mbeann_jax.formats.history_io import check_same_run
from mbeann_jax.runs.deadline import check_time_limit
from mbeann_jax.runs.driver import LOGGER, AlgorithmRun, Callback, Champion, Told, check_callback
from mbeann_jax.runs.es_files import (
    CHECKPOINT_KIND,
    DEFAULT_CHECKPOINT_EVERY,
    HISTORY_COLUMNS,
    KEEP_CHECKPOINTS,
    RUN_FORMAT,
    RunWriter,
    env_steps_of_run,
    latest_checkpoint,
    restore_latest,
    run_identity,
    run_status,
    state_from_checkpoint,
    state_to_checkpoint,
    versions,
)
from mbeann_jax.settings.es_config import OpenAIESConfig, preset

# ---------------------------------------------------------------------- run loop


@dataclasses.dataclass
class ESHistory:
    """What :func:`run_openai_es` returns.

    Attributes:
      rows: one dict per generation and trial with the :data:`HISTORY_COLUMNS`.
      params: (K, D) float32 final parameters (theta) of each trial.
      best_fitness: (K,) best episode return ever of each trial.
      best_params: (K, D) the parameters of that episode.
      normalizers: the trials' final ``normalizer.RunningStat`` (None without normalization).
      topology: the fixed network.
    """

    rows: list[dict[str, Any]]
    params: np.ndarray
    best_fitness: np.ndarray
    best_params: np.ndarray
    normalizers: list[Any]
    topology: FixedTopology

    def column(self, name: str) -> np.ndarray:
        """One column as a (K, G) array (NaN where a trial has no row for a generation).

        Args:
          name: a column of :data:`HISTORY_COLUMNS`.

        Returns:
          The matrix, trial-major.
        """
        if name not in HISTORY_COLUMNS:
            raise ValueError(f"unknown history column {name!r}")
        k = 1 + max(int(r["trial"]) for r in self.rows)
        g = 1 + max(int(r["generation"]) for r in self.rows)
        out = np.full((k, g), np.nan)
        for r in self.rows:
            out[int(r["trial"]), int(r["generation"])] = r[name]
        return out


def _check_count(name: str, value: Any, minimum: int) -> None:
    if value is None:
        return
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum} or None, got {value!r}")


VERBOSE_TRIAL_LINES = 4
"""Up to this many trials, ``verbose`` logs a line per trial; beyond, one per generation."""


def _log_generation(generation: int, rows: list[dict[str, Any]], trials: int) -> None:
    """``verbose`` progress of one generation, at INFO on the ``mbeann_jax.runs`` logger: a
    line per trial for a few, else a summary.

    30 trials of a line each per generation would bury everything else in a long run's log
    (the baseline beside the MBEANN runs shares their output).
    """
    if not rows:
        return
    if len(rows) <= VERBOSE_TRIAL_LINES:
        for row in rows:
            LOGGER.info(
                f"gen {generation:4d} trial {row['trial']:2d} best {row['best']:10.2f} "
                f"mean {row['mean']:10.2f} center {row['center']:10.2f} "
                f"env_steps {row['env_steps_total']}"
            )
        return
    best = np.array([r["best"] for r in rows], dtype=float)
    center = np.array([r["center"] for r in rows], dtype=float)
    best_ever = np.array([r["best_ever"] for r in rows], dtype=float)
    with warnings.catch_warnings():  # an all-NaN column (no centre evaluated) logs nan
        warnings.simplefilter("ignore", RuntimeWarning)
        LOGGER.info(
            f"gen {generation:4d} {len(rows)} of {trials} trials: best {np.nanmax(best):10.2f} "
            f"(trials' mean {np.nanmean(best):.2f}) center mean {np.nanmean(center):.2f} "
            f"best-ever mean {np.nanmean(best_ever):.2f} "
            f"env_steps {max(r['env_steps_total'] for r in rows)}"
        )


# ---------------------------------------------------------------------- the run


class _ESRun(AlgorithmRun):
    """One OpenAI-ES run as the driver sees it: ``OpenAIES.ask`` / ``OpenAIES.tell`` of its
    state, and its files (``config.json``, history, champions, checkpoints on schedule)."""

    def __init__(
        self,
        config: OpenAIESConfig,
        trials: int,
        seed: int,
        out: str | Path | None,
        budget: int | None,
        restored: Any,
        evaluator: Any,
        every: int,
        keep: int,
        verbose: bool,
    ) -> None:
        import shutil

        self.algorithm, self.config, self.budget = OpenAIES, config, budget
        self.evaluator, self.every, self.keep, self.verbose = evaluator, every, keep, verbose
        self.spec = config.eval_spec()
        self.generations = None if budget is not None else config.generations
        sizes = (evaluator.observation_size, evaluator.action_size)
        topology = FixedTopology(*sizes, config.n_hidden)
        fns, compiled = openai_es.step_functions(config, topology, trials)
        self._setup_compile = fns.compile_seconds if compiled else 0.0
        state = OpenAIES.init(config, seed, sizes=sizes, trials=trials, env_step_budget=budget)
        if restored is not None:
            state = state_from_checkpoint(*restored, template=state)
        self.state: ESRunState = state
        self.topology = topology
        self.writer = None
        self.checkpoints = None
        self.algorithm_name = OpenAIES.name
        self.out = None if out is None else Path(out)
        self.name = OpenAIES.name if self.out is None else self.out.name
        if out is not None:
            self.checkpoints = Path(out) / "checkpoints"
            if restored is None and self.checkpoints.exists():
                shutil.rmtree(self.checkpoints)  # a fresh start: no other run's state survives
            meta = {
                "trials": trials,
                "seed": seed,
                "env_step_budget": budget,
                "network": topology.to_json(),
                "episodes_per_generation": config.episodes_per_generation,
                "versions": versions(),
            }
            self.writer = RunWriter(Path(out), config, topology, meta, state.rows)
            for k in np.flatnonzero(state.best_gen >= 0):  # the checkpoint's best-ever records
                args = (int(k), int(state.best_gen[k]), state.best_fit[k], state.best_params[k])
                self.writer.champion(f"trial{k:02d}_best", *args, state.best_stats[k])
        self._saved = state.generation if restored is not None else None
        self._first = True

    def checkpoint(self) -> None:
        """Save the state now (nothing without a run directory or if already saved)."""
        if self.checkpoints is None or self._saved == self.state.generation:
            return
        arrays, meta = state_to_checkpoint(self.state)
        ckpt.save_checkpoint(self.checkpoints, self.state.generation, arrays, meta, self.keep)
        self._saved = self.state.generation

    def write(self, told: Told, timing: dict[str, float]) -> list[dict[str, Any]]:
        """Add the timing columns, write the rows and champions, checkpoint on schedule."""
        columns = {c: timing[c] for c in ("time_eval", "time_host", "time_transfer")}
        columns["time_compile"] = timing["time_compile"] + (
            self._setup_compile if self._first else 0.0  # counted once per call
        )
        self._first = False
        self.state = openai_es.with_columns(self.state, columns)
        rows = openai_es.last_rows(self.state)
        if self.writer is not None:
            for row, (c, improved) in zip(
                rows, openai_es.champions(told.asked, self.state, told.result), strict=True
            ):
                self.writer.row(row)
                args = (c.trial, c.generation, c.fitness, c.params, c.stat)
                if self.config.save_generation_champions or self._last_of(c.trial):
                    self.writer.champion(f"trial{c.trial:02d}_gen{c.generation:04d}", *args)
                if improved:
                    self.writer.champion(f"trial{c.trial:02d}_best", *args)
            self.writer.flush()
        if self.verbose and rows:
            _log_generation(rows[0]["generation"], rows, self.state.trials)
        if self.done or (self.every > 0 and self.state.generation % self.every == 0):
            self.checkpoint()
        return rows

    def _last_of(self, trial: int) -> bool:
        """Whether the generation just told was the trial's last (the run's last generation,
        or the one that spent its env-step budget): its champion file is always written."""
        return bool(self.done or not self.state.active[trial])

    def champions(self, told: Told, after: ESRunState) -> list[Champion]:
        """Per trial that advanced, the generation's best perturbed network (as the genome of
        the fixed network, what its generation champion file holds)."""
        out = []
        for c, _ in openai_es.champions(told.asked, after, told.result):
            genome = params_to_genome(self.topology, c.params)
            norm = None if c.stat is None else c.stat.to_json()
            out.append(Champion(c.trial, c.generation, c.fitness, genome, norm))
        return out

    def close(self) -> None:
        """Close the run directory's files (after an error)."""
        if self.writer is not None:
            self.writer.close()

    def finish(self) -> ESHistory:
        """Write the final centre champions (when done), close the files; the history."""
        state = self.state
        final_params = np.asarray(state.es.params)
        try:
            if self.writer is not None and self.done:
                for k in range(state.trials):
                    name = f"trial{k:02d}_final_center"
                    args = (k, state.generation - 1, None, final_params[k], state.stats[k])
                    self.writer.champion(name, *args)
        finally:
            self.close()
        return ESHistory(
            rows=state.rows,
            params=final_params,
            best_fitness=state.best_fit,
            best_params=state.best_params,
            normalizers=state.stats,
            topology=self.topology,
        )


def open_run(
    task: str,
    config: OpenAIESConfig | None = None,
    trials: int = 1,
    seed: int = 0,
    out: str | Path | None = None,
    *,
    env_step_budget: int | None = None,
    backend: str | None = None,
    evaluator: Any = None,
    verbose: bool = False,
    resume: bool = False,
    checkpoint_every: int | None = None,
    keep_checkpoints: int | None = None,
) -> _ESRun:
    """An OpenAI-ES run, set up (or restored) for the generation loop (``mbeann_jax.runs.driver``).

    Arguments as :func:`run_openai_es`, which is ``open_run`` then ``driver.advance`` then
    the run's ``finish()`` (the final centres and the :class:`ESHistory`). ``experiment``
    advances it together with MBEANN runs, in their device batch.

    Returns:
      The run.
    """
    from mbeann_jax.evaluation.interface import get_evaluator
    from mbeann_jax.formats.files import holds_no_generation
    from mbeann_jax.formats.history_io import load_config

    if config is None:
        config = preset(task)
    if config.task != task:
        raise ValueError(f"config is for task {config.task!r}, not {task!r}")
    if backend is not None:
        config = config.replace(backend=backend)
    config = config.resolved()
    if isinstance(trials, bool) or not isinstance(trials, int) or trials < 1:
        raise ValueError(f"trials must be an integer >= 1, got {trials!r}")
    if env_step_budget is not None and int(env_step_budget) < 1:
        raise ValueError(f"env_step_budget must be >= 1, got {env_step_budget!r}")
    _check_count("checkpoint_every", checkpoint_every, 0)
    _check_count("keep_checkpoints", keep_checkpoints, 1)
    keep = config.keep_checkpoints if keep_checkpoints is None else int(keep_checkpoints)
    if resume and out is None:
        raise ValueError("resume=True needs the run directory `out`")
    every = config.checkpoint_every if checkpoint_every is None else int(checkpoint_every)
    identity = run_identity(config, trials, seed, env_step_budget)
    budget = identity["env_step_budget"]

    # Resume: check the run's identity and read the checkpoint before compiling anything.
    restored = None
    if resume and not holds_no_generation(out):  # else nothing to resume: a fresh start
        path = Path(out)
        saved = load_config(path)
        if saved:
            stored = type(config).normalized_json(saved.get("config"), config.to_json())
            saved = dict(saved, config=stored)
            check_same_run(path, saved, identity)
        restored = restore_latest(path, identity)  # None: no checkpoint, start from scratch

    if evaluator is None:
        evaluator = get_evaluator(config.eval_spec())
    return _ESRun(config, trials, seed, out, budget, restored, evaluator, every, keep, verbose)


def run_openai_es(
    task: str,
    config: OpenAIESConfig | None = None,
    trials: int = 1,
    seed: int = 0,
    out: str | Path | None = None,
    *,
    stop_after: int | None = None,
    time_limit: float | None = None,
    callback: Callback | None = None,
    **options: Any,
) -> ESHistory:
    """Run K independent OpenAI-ES trials batched on the device; optionally write a run dir.

    Trial k is seeded with ``seed + k`` (its own numpy generator for the initial parameters,
    reset seeds and record mask; ``jax.random.PRNGKey(seed + k)`` for the noise; its own
    normalizer), so trial k of a K-trial run equals a 1-trial run with ``seed + k``.

    Per generation: ``ask`` for every trial (``2 n`` perturbed networks, plus the centre with
    ``eval_center``), one batched ``evaluate`` of all K x episodes, ``tell`` with the ``2 n``
    returns (diverged episodes count as -inf), then each trial's normalizer adds its recorded,
    non-diverged episodes.

    Checkpoints: with ``out``, the whole loop state is saved to ``out/checkpoints/`` (orbax,
    :mod:`mbeann_jax.formats.checkpoint`, the newest ``keep_checkpoints`` kept) after every
    ``checkpoint_every``-th generation and after the last one. Step ``g`` holds what generation
    ``g`` needs: the ES state of every trial (parameters, optax Adam state, ``tell`` counter),
    the JAX keys, every trial's numpy generator state, the normalizer sums, the generation
    counter, the per-trial env steps and budget flags, the best-ever fitness, generation,
    parameters and statistics, and the history rows so far. ``resume=True`` continues from the
    latest checkpoint bit for bit: ``history.csv`` is rewritten from the checkpoint's rows and
    the run goes on, so the finished directory equals an uninterrupted run's (timing columns
    aside); the ``_best`` champion files are rewritten from the checkpoint's records.

    Args:
      task: task name.
      config: the settings; None uses :func:`preset` of ``task``. ``config.task`` must equal
        ``task``.
      trials: K.
      seed: base seed.
      out: run directory to write (``config.json``, ``history.csv``, ``champions/``,
        ``checkpoints/``), or None.
      stop_after: stop after this many generations in this call, without a final checkpoint
        or final-centre files (an interruption, for tests); None runs to the end.
      time_limit: seconds this call may take: it stops before a generation that would end
        past it (judged by the previous generation's duration; the first always runs) with a
        checkpoint when ``out`` is given, so a job under a wall-clock limit ends cleanly and
        ``resume=True`` continues it, as :func:`mbeann_jax.runs.evolution.run` does.
      callback: called after every generation with a
        :class:`~mbeann_jax.runs.driver.Generation` (its rows, one per trial that advanced,
        champions and the ``ESRunState``), as in :func:`mbeann_jax.runs.evolution.run`:
        returning True or raising :class:`~mbeann_jax.runs.driver.StopRun` stops after that
        generation with a checkpoint (when ``out`` is given), which ``resume=True`` continues
        to the result of an uninterrupted run; the final-centre files are not written then.
      **options: the keyword options below (those of :func:`open_run`).

    Keyword Args:
      env_step_budget: if given, each trial runs until its cumulative env steps reach this
        budget (``config.generations`` is then ignored); the generation that crosses the
        budget is the trial's last row. Use an MBEANN run's final ``env_steps`` to compare at
        equal cost (:func:`env_steps_of_run`).
      backend: overrides ``config.backend``.
      evaluator: the evaluator to use; None takes ``evaluator.get_evaluator`` of
        ``config.eval_spec()`` (cached: runs in one process share compiled programs).
      verbose: log progress at INFO on the ``mbeann_jax.runs`` logger: per generation, a
        line per trial for up to :data:`VERBOSE_TRIAL_LINES` trials, else one line of their
        summary.
      resume: continue the run in ``out`` from its latest checkpoint. Its ``config.json``
        must describe this run (settings, trials, seed, budget), and so must the checkpoint.
        A directory without ``config.json``, without a completed generation (a run that
        failed before its first: its ``config.json`` is not compared), or with partial files
        but no checkpoint (e.g. a run of a version without checkpoints), starts from
        scratch. False (the default)
        always starts from scratch, replacing whatever run ``out`` held, its checkpoints
        included.
      checkpoint_every: checkpoint after every this many generations (0: only after the
        last); None is the config's ``checkpoint_every``.
      keep_checkpoints: how many of the newest checkpoints to keep (an integer >= 1); None is
        the config's ``keep_checkpoints``. Not part of the run's identity: a resumed run
        may change it.

    Returns:
      The :class:`ESHistory` (all rows, those before a resume included).

    Raises:
      ValueError: on a task mismatch, trials < 1, a budget < 1, bad ``checkpoint_every`` /
        ``stop_after`` / ``time_limit`` / ``keep_checkpoints``, ``resume`` without ``out``,
        or, when resuming, a ``config.json`` of another run (the message names every
        differing setting).
      TypeError: a ``callback`` that is not callable.
      mbeann_jax.formats.checkpoint.CheckpointError: when resuming from a damaged checkpoint, a
        checkpoint directory without a complete step, or a checkpoint of another run.

    Example:
      >>> hist = run_openai_es("PointReach-v0", preset("PointReach-v0", generations=3))
      >>> len(hist.rows)
      3
    """
    from mbeann_jax.runs.driver import advance

    _check_count("stop_after", stop_after, 1)
    check_time_limit(time_limit)
    check_callback(callback)
    es_run = open_run(task, config, trials, seed, out, **options)
    try:
        advance(
            [es_run],
            progress=False,
            stop_after=stop_after,
            time_limit=time_limit,
            what="OpenAI-ES ",
            callback=callback,
        )
    except BaseException:
        es_run.close()
        raise
    return es_run.finish()
