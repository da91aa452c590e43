"""MBEANN as an algorithm: ``init`` / ``ask`` / ``tell`` over an explicit state.

All four paper variants (MBEANN, IN-MBEANN, SPLIT-MBEANN, SPLIT-MBEANN-2) are settings of it
(``mbeann_jax.settings.config.Config``)::

    state = MBEANN.init(config, seed, trials=K, sizes=(I, O))  # generation 0's genomes
    batch = MBEANN.ask(state)            # EvalBatch: networks, reset seeds, normalizer, mask
    result = evaluate_batch(evaluator, batch, config.episode_steps)  # any evaluator
    state = MBEANN.tell(state, result)   # fitness, normalizer, best-ever, history, breeding

Every function is pure: ``ask`` and ``tell`` never change the state they are given (each
trial's ``numpy.random.Generator`` is copied before it draws), so a state may be kept, asked
again, compared or saved at any point. The :class:`MBEANNState` is the whole thing a
checkpoint saves (``mbeann_jax.runs.mbeann_files``). ``tell`` returns the next state, whose
``history`` ends with the generation's rows (:func:`last_rows`); the columns that describe the
evaluation rather than the evolution (``capacity``, the timings) are the driver's to add
(:func:`with_columns`). This module imports neither an evaluator nor the driver: of
``mbeann_jax.evaluation`` only the plain data types ``EvalBatch`` and ``EvalResult``.

K trials of one configuration are independent: trial k has seed ``s + k``, its own generator
(``default_rng(s + k)``), its own population and its own normalizer; only the evaluation is
shared. The network is padding-invariant (``mbeann_jax.bridge.phenotype``), so trial k of a
K-trial run equals a 1-trial run with ``seed = s + k`` exactly, whatever capacity the batch has.

Per trial, the random stream is consumed in this order (deterministic):

1. ``init``: ``population`` initial genomes, ``Genome.initial(I, O, rng)`` one after another;
2. every generation g (``ask`` draws a. and b. from a copy of the generator; ``tell`` draws
   them again from its own copy, the same numbers, and goes on with d. and e.):

   a. reset seeds: ``rng.integers(0, 2**32, size=population, dtype=uint32)``;
   b. record mask: ``rng.random(population) < calc_obstat_prob`` (drawn even when
      normalization is off, then ignored);
   c. (the evaluation; no host randomness)
   d. selection: ``selection.tournament`` for the ``population - elitism`` parents
      (``(population - elitism) * population`` uniforms; above
      ``selection.EXACT_DRAW_POPULATION`` individuals, ``2 * (population - elitism)``);
   e. mutation: ``mutation.mutate_population`` of the parents in order; with SPLIT the first
      ``n_topology`` children get topology + parameter mutations, the rest parameters only.

Generation g's networks see the normalizer of generations ``< g`` (one generation of lag):
after the evaluation, the recorded, non-diverged episodes' observation sums are added.

Fitness is the episode return; a diverged episode (or a non-finite return: a fitness
function's NaN) gets fitness ``-inf`` (it never wins a tournament against a finite one), is
left out of the history's fitness statistics (``best``, ``mean``, ``std``, ``min`` are over
the finite fitness values; NaN, an empty value, when none is finite) and is counted in the
``n_diverged`` column. The best-ever record (``best_ever``, the ``_best`` champion) starts at
a trial's first finite fitness: ``best_ever`` is NaN before it.

The generation's children are bred in ``tell`` (also after the last generation), so a state
after generation g holds everything needed to evaluate generation g + 1.
"""

from __future__ import annotations

import copy
import csv
import dataclasses
import math
import os
from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np

from mbeann_jax.algorithms.algorithm import Algorithm
from mbeann_jax.bridge.phenotype import transform
from mbeann_jax.evaluation.interface import EvalBatch, EvalResult
from mbeann_jax.formats.history_io import HISTORY_COLUMNS as DOCUMENTED_COLUMNS
from mbeann_jax.genomes.genome import Genome
from mbeann_jax.genomes.mutation import mutate_population
from mbeann_jax.genomes.normalizer import RunningStat, usable_episodes
from mbeann_jax.genomes.selection import clean_fitness, elites, fitness_summary, tournament
from mbeann_jax.settings.config import Config

HISTORY_COLUMNS: tuple[str, ...] = (
    *DOCUMENTED_COLUMNS,
    "n_diverged",
    "best_ever",
    "capacity",
    "compiles",
)
"""Columns of ``history.csv`` (the documented ones, then the extras)."""

TIMING_COLUMNS = (
    "time_eval",
    "time_host",
    "time_compile",
    "time_transfer",
    "compiles",
    "env_steps_executed",
)
"""Columns that depend on the machine or on the batch (not on the evolution itself)."""

GROUP_ELITE, GROUP_TOPOLOGY, GROUP_PARAMETER = 0, 1, 2


# ---------------------------------------------------------------------- history


class History:
    """The per-generation, per-trial statistics of a run (one row per generation and trial).

    Attributes:
        rows: list of dicts with the keys :data:`HISTORY_COLUMNS`.
    """

    def __init__(self, rows: Sequence[dict[str, Any]] = ()) -> None:
        self.rows: list[dict[str, Any]] = [dict(r) for r in rows]

    def __len__(self) -> int:
        return len(self.rows)

    def extended(self, rows: Sequence[dict[str, Any]]) -> History:
        """A new history of these rows and then ``rows`` (no row is copied or changed: a
        history's rows are never modified once recorded)."""
        out = History.__new__(History)
        out.rows = [*self.rows, *rows]
        return out

    def __iter__(self) -> Iterator[dict[str, Any]]:
        return iter(self.rows)

    def column(self, name: str, trial: int | None = None) -> np.ndarray:
        """One column as an array, optionally for one trial only (in generation order).

        Args:
            name: a column of :data:`HISTORY_COLUMNS`.
            trial: the trial, or None for all rows.

        Returns:
            (rows,) array.
        """
        if name not in HISTORY_COLUMNS:
            raise ValueError(f"unknown history column {name!r}")
        return np.asarray([r[name] for r in self.rows if trial is None or r["trial"] == trial])

    @property
    def trials(self) -> list[int]:
        """Trial indices present."""
        return sorted({int(r["trial"]) for r in self.rows})

    def evolution_rows(self, trial: int | None = None) -> list[dict[str, Any]]:
        """Rows without the machine-dependent columns (for comparing runs).

        Args:
            trial: only this trial (and without the ``trial`` and timing columns), or all.

        Returns:
            The rows.
        """
        drop = set(TIMING_COLUMNS) | ({"trial"} if trial is not None else set())
        return [
            {k: v for k, v in r.items() if k not in drop}
            for r in self.rows
            if trial is None or r["trial"] == trial
        ]

    def to_csv(self, path: str | os.PathLike[str]) -> None:
        """Write ``history.csv``.

        Args:
            path: the file.
        """
        append_csv(path, self.rows, header=True)


def append_csv(
    path: str | os.PathLike[str], rows: Sequence[dict[str, Any]], header: bool = False
) -> None:
    """Write history rows to ``history.csv``: the file anew with its header, or appended.

    Floats are written with ``repr`` (round-trip exact).

    Args:
        path: the file.
        rows: rows with the keys :data:`HISTORY_COLUMNS`.
        header: start the file with the header (replacing what it held).
    """
    with open(path, "w" if header else "a", newline="") as f:
        w = csv.DictWriter(f, fieldnames=HISTORY_COLUMNS)
        if header:
            w.writeheader()
        for r in rows:
            w.writerow(_csv_row(r))


def _csv_row(r: dict[str, Any]) -> dict[str, Any]:
    return {k: (repr(v) if isinstance(v, float) else v) for k, v in r.items()}


# ---------------------------------------------------------------------- state


@dataclasses.dataclass(frozen=True)
class TrialState:
    """One trial's evolutionary state (host).

    Attributes:
        trial: trial index k.
        seed: its seed (run seed + k).
        rng: its random generator, in the state before the next generation's draws (never
            drawn from: ``ask`` and ``tell`` draw from copies).
        population: the genomes to evaluate next.
        stat: its observation statistics (the normalizer of the next generation).
        fitness: (P,) the last evaluated generation's fitness (NaN before the first).
        best_fitness: best fitness ever (``-inf`` before any finite one).
        best_generation: generation of the best-ever individual (-1 before).
        best_genome: the best-ever genome.
        best_normalizer: the normalizer (JSON form) it was evaluated with, or None.
    """

    trial: int
    seed: int
    rng: np.random.Generator
    population: list[Genome]
    stat: RunningStat
    fitness: np.ndarray
    best_fitness: float = -math.inf
    best_generation: int = -1
    best_genome: Genome | None = None
    best_normalizer: dict[str, Any] | None = None


@dataclasses.dataclass(frozen=True)
class MBEANNState:
    """The whole state of a K-trial MBEANN run (what a checkpoint holds).

    Attributes:
        config: the settings.
        seed: run seed (trial k uses seed + k).
        generation: the next generation to evaluate.
        trials: per-trial states.
        history: the rows so far (one per generation and trial).
    """

    config: Config
    seed: int
    generation: int
    trials: list[TrialState]
    history: History

    @property
    def done(self) -> bool:
        """Whether every configured generation has been told."""
        return self.generation >= self.config.generations


def init(config: Config, seed: int, *, sizes: tuple[int, int], trials: int = 1) -> MBEANNState:
    """The state before generation 0: initial populations from each trial's generator.

    Args:
        config: the settings (any of the four variants).
        seed: the run seed; trial k draws from ``numpy.random.default_rng(seed + k)`` (an
            integer, not a generator, so that trial k of K equals a 1-trial run of seed + k).
        sizes: ``(I, O)``, the task's observation and action sizes (an evaluator's
            ``observation_size`` and ``action_size``).
        trials: K, the number of independent trials.

    Returns:
        The state.
    """
    if not isinstance(config, Config):
        raise ValueError(f"config must be a mbeann_jax Config, got {type(config).__name__}")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    if isinstance(trials, bool) or not isinstance(trials, int) or trials < 1:
        raise ValueError(f"trials must be an integer >= 1, got {trials!r}")
    n_inputs, n_outputs = (int(x) for x in sizes)
    states = []
    for k in range(trials):
        rng = np.random.default_rng(int(seed) + k)
        population = [Genome.initial(n_inputs, n_outputs, rng) for _ in range(config.population)]
        states.append(
            TrialState(
                trial=k,
                seed=int(seed) + k,
                rng=rng,
                population=population,
                stat=RunningStat.zeros(n_inputs),
                fitness=np.full(config.population, np.nan),
            )
        )
    return MBEANNState(config, int(seed), 0, states, History())


# ---------------------------------------------------------------------- breeding


def breed(
    population: Sequence[Genome],
    fitness: np.ndarray,
    config: Config,
    rng: np.random.Generator,
    mutation_config: Any | None = None,
) -> tuple[list[Genome], np.ndarray, np.ndarray]:
    """The next generation: elites, then tournament winners mutated by group.

    Selection acts on the whole population (the union of the previous groups). With SPLIT,
    the first ``n_topology`` parents get topology and parameter mutations and the others
    parameter mutation only; without SPLIT all get all mutations.

    Args:
        population: the evaluated genomes (not changed).
        fitness: (P,) their fitness (NaN / -inf lose).
        config: the configuration.
        rng: the generator to draw from (it advances).
        mutation_config: the mutation rules (default ``config.mutation_config()``).

    Returns:
        ``(children, parents, groups)``: the P new genomes, (P,) parent indices and (P,)
        group labels (``GROUP_ELITE``, ``GROUP_TOPOLOGY``, ``GROUP_PARAMETER``).
    """
    mcfg = config.mutation_config() if mutation_config is None else mutation_config
    n_elite, n_topology, n_parameter = config.group_sizes
    if len(population) != config.population:
        raise ValueError(
            f"population has {len(population)} genomes, config says {config.population}"
        )
    elite_idx = elites(fitness, n_elite)
    parent_idx = tournament(fitness, n_topology + n_parameter, config.tournament_size, rng)
    topology = np.arange(n_topology + n_parameter) < n_topology
    children = [population[i].copy() for i in elite_idx]
    children += mutate_population([population[i] for i in parent_idx], mcfg, rng, topology)
    parents = np.concatenate([elite_idx, parent_idx])
    groups = np.concatenate(
        [
            np.full(n_elite, GROUP_ELITE),
            np.where(topology, GROUP_TOPOLOGY, GROUP_PARAMETER),
        ]
    ).astype(np.int8)
    return children, parents, groups


# ---------------------------------------------------------------------- ask / tell


def input_clips(config: Config, n: int) -> np.ndarray:
    """The ``(n,)`` per-episode input clip of a run: ``obs_clip`` with normalization, else inf.

    Args:
        config: the run configuration.
        n: number of episodes.

    Returns:
        float32 clip bounds.
    """
    bound = float(config.obs_clip) if config.normalize else np.inf
    return np.full(int(n), bound, np.float32)


def _draw_episodes(
    ts: TrialState, config: Config
) -> tuple[np.random.Generator, np.ndarray, np.ndarray]:
    """Steps a and b of the module doc from a copy of the trial's generator.

    Returns:
        ``(rng, seeds, records)``: the copy, advanced past the draws; the (P,) reset seeds
        and the (P,) record mask (all False without normalization).
    """
    rng = copy.deepcopy(ts.rng)
    p = config.population
    seeds = rng.integers(0, 2**32, size=p, dtype=np.uint32)
    records = rng.random(p) < config.calc_obstat_prob
    return rng, seeds, records if config.normalize else np.zeros(p, bool)


def _normalizer(ts: TrialState, config: Config) -> tuple[np.ndarray, np.ndarray]:
    if config.normalize:
        return ts.stat.mean, ts.stat.std
    return np.zeros(ts.stat.sum.shape), np.ones(ts.stat.sum.shape)


def ask(state: MBEANNState) -> EvalBatch:
    """What the current generation evaluates: every trial's networks, trial-major.

    Args:
        state: the state (not changed).

    Returns:
        The batch of ``K * population`` episodes: the compiled genomes
        (``bridge.phenotype.transform``), each trial's normalizer (0 / 1 without
        normalization), reset seeds, record mask and input clip.
    """
    config, p = state.config, state.config.population
    seeds, records, means, stds = [], [], [], []
    for ts in state.trials:
        _, s, rec = _draw_episodes(ts, config)
        seeds.append(s)
        records.append(rec)
        mean, std = _normalizer(ts, config)
        means.append(np.broadcast_to(mean.astype(np.float32), (p, mean.shape[0])))
        stds.append(np.broadcast_to(std.astype(np.float32), (p, std.shape[0])))
    return EvalBatch(
        transform([g for ts in state.trials for g in ts.population]),
        np.concatenate(means),
        np.concatenate(stds),
        np.concatenate(seeds),
        np.concatenate(records),
        input_clips(config, len(state.trials) * p),
    )


def best_index(fitness: np.ndarray) -> int:
    """The index of a generation's best individual (the first of equals; NaN loses)."""
    return int(np.argmax(clean_fitness(fitness)))


def _tell_trial(
    ts: TrialState, config: Config, generation: int, result: EvalResult, sl: slice
) -> tuple[TrialState, dict[str, Any]]:
    """One trial's part of :func:`tell`: its next state and its history row."""
    rng, _, records = _draw_episodes(ts, config)
    returns, diverged = result.returns[sl], result.diverged[sl]
    nonfinite = diverged | ~np.isfinite(returns)
    fitness = np.where(nonfinite, -np.inf, returns)
    stat = ts.stat.copy()
    if config.normalize:
        osum, osq = result.obs_sum[sl], result.obs_sumsq[sl]
        use = usable_episodes(records, diverged, osum, osq)
        stat.increment(
            osum[use].sum(axis=0), osq[use].sum(axis=0), float(result.obs_count[sl][use].sum())
        )
    pop = ts.population
    best_i = best_index(fitness)
    best_genome, best_f = pop[best_i], float(fitness[best_i])
    best = {}
    if math.isfinite(best_f) and best_f > ts.best_fitness:
        best = dict(
            best_fitness=best_f,
            best_generation=generation,
            best_genome=best_genome,
            best_normalizer=ts.stat.to_json() if config.normalize else None,
        )
    best_ever = best.get("best_fitness", ts.best_fitness)
    row = {
        "generation": generation,
        "trial": ts.trial,
        "seed": ts.seed,
        **fitness_summary(fitness),
        "best_hidden": best_genome.n_hidden,
        "best_links": best_genome.n_links,
        "best_operons": best_genome.n_operons,
        "mean_hidden": float(np.mean([x.n_hidden for x in pop])),
        "mean_links": float(np.mean([x.n_links for x in pop])),
        "mean_operons": float(np.mean([x.n_operons for x in pop])),
        "env_steps": int(result.lengths[sl].sum()),
        "env_steps_executed": int(result.executed_by_episode()[sl].sum()),
        "n_diverged": int(nonfinite.sum()),
        "best_ever": float(best_ever) if math.isfinite(best_ever) else math.nan,
    }
    children = breed(pop, fitness, config, rng)[0]
    told = dataclasses.replace(ts, rng=rng, population=children, stat=stat, fitness=fitness, **best)
    return told, row


def tell(state: MBEANNState, result: EvalResult) -> MBEANNState:
    """Take the evaluation of :func:`ask`'s batch: the next state.

    Per trial: fitness (diverged episodes ``-inf``), the normalizer update from the recorded,
    non-diverged episodes, the best-ever record, the history row, and the next generation
    (selection and mutation, :func:`breed`).

    Args:
        state: the state that was asked (not changed).
        result: the evaluation of exactly ``ask(state)`` (``K * population`` episodes, in
            its order).

    Returns:
        The state of the next generation; its ``history`` ends with this generation's rows
        (:func:`last_rows`; without the ``capacity`` and timing columns).
    """
    config, p = state.config, state.config.population
    if len(result.returns) != len(state.trials) * p:
        raise ValueError(f"{len(result.returns)} results for {len(state.trials) * p} episodes")
    trials, rows = [], []
    for k, ts in enumerate(state.trials):
        told, row = _tell_trial(ts, config, state.generation, result, slice(k * p, (k + 1) * p))
        trials.append(told)
        rows.append(row)
    return MBEANNState(
        config, state.seed, state.generation + 1, trials, state.history.extended(rows)
    )


def last_rows(state: MBEANNState) -> list[dict[str, Any]]:
    """The history rows of the last generation told (one per trial; empty before any)."""
    if state.generation == 0:
        return []
    return state.history.rows[-len(state.trials) :]


def with_columns(state: MBEANNState, columns: dict[str, Any]) -> MBEANNState:
    """The state with ``columns`` added to the last generation's rows (a new state).

    The driver adds what describes the evaluation rather than the evolution: the batch's
    ``capacity`` and the timing columns.

    Args:
        state: a state after at least one ``tell`` (not changed).
        columns: column -> value, the same for every trial's row.

    Returns:
        The state with the new rows.
    """
    k = len(state.trials)
    if state.generation == 0 or len(state.history) < k:
        raise ValueError("with_columns needs a state after a tell")
    rows = state.history.rows
    history = History.__new__(History)
    history.rows = [*rows[:-k], *({**r, **columns} for r in rows[-k:])]
    return dataclasses.replace(state, history=history)


@dataclasses.dataclass(frozen=True)
class Champion:
    """One champion file's content before it is written.

    Attributes:
        trial: trial index.
        generation: the generation of the individual.
        fitness: its fitness.
        genome: the genome.
        normalizer: the normalizer it was evaluated with (JSON form), or None.
    """

    trial: int
    generation: int
    fitness: float
    genome: Genome
    normalizer: dict[str, Any] | None


def champions(before: MBEANNState, after: MBEANNState) -> list[tuple[Champion, Champion | None]]:
    """Per trial, the generation's best and (when it improved) the new best-ever.

    Args:
        before: the state that was asked.
        after: ``tell(before, result)``.

    Returns:
        ``(generation_best, best_ever or None)`` per trial.
    """
    out = []
    g, config = before.generation, before.config
    for b, a in zip(before.trials, after.trials, strict=True):
        i = best_index(a.fitness)
        norm = b.stat.to_json() if config.normalize else None
        gen_best = Champion(b.trial, g, float(a.fitness[i]), b.population[i], norm)
        ever = None
        if a.best_generation == g and a.best_genome is not None:
            ever = Champion(b.trial, g, a.best_fitness, a.best_genome, a.best_normalizer)
        out.append((gen_best, ever))
    return out


MBEANN = Algorithm("mbeann", init, ask, tell, last_rows, with_columns)
"""MBEANN (any of the four paper variants, by its ``Config``): :func:`init`, :func:`ask`,
:func:`tell` over an :class:`MBEANNState` (see the module docstring)."""
