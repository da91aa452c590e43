"""MBEANN as an algorithm: ``init`` / ``ask`` / ``tell`` over an explicit state.

All four paper variants (MBEANN, IN-MBEANN, SPLIT-MBEANN, SPLIT-MBEANN-2) are settings of one
:class:`~mbeann_jax.algorithms.algorithm.Algorithm` (``mbeann_jax.settings.config.Config``).
Trial k has seed ``s + k`` and its own generator, population and normalizer, so trial k of a
K-trial run equals a 1-trial run with seed ``s + k``. The order in which a trial's generator
is drawn from (initial genomes; per generation reset seeds, record mask, selection,
mutation), fitness of diverged episodes and the normalizer's lag: ``docs/algorithm.md``.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Sequence
from typing import Any

import numpy as np

from mbeann_jax.algorithms.algorithm import Algorithm, Metrics, check_trials_seed
from mbeann_jax.bridge.phenotype import transform
from mbeann_jax.evaluation.interface import EvalBatch, EvalResult
from mbeann_jax.formats.champion import Champion
from mbeann_jax.genomes.genome import Genome
from mbeann_jax.genomes.mutation import mutate_population
from mbeann_jax.genomes.normalizer import RunningStat, usable_episodes
from mbeann_jax.genomes.selection import clean_fitness, elites, fitness_summary, tournament
from mbeann_jax.settings.config import Config

GROUP_ELITE, GROUP_TOPOLOGY, GROUP_PARAMETER = 0, 1, 2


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
    """

    trial: int
    seed: int
    rng: np.random.Generator
    population: list[Genome]
    stat: RunningStat
    fitness: np.ndarray


@dataclasses.dataclass(frozen=True)
class MBEANNState:
    """The whole state of a K-trial MBEANN run (what a checkpoint holds).

    Attributes:
        config: the settings.
        seed: run seed (trial k uses seed + k).
        generation: the next generation to evaluate.
        trials: per-trial states.
    """

    config: Config
    seed: int
    generation: int
    trials: list[TrialState]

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
    check_trials_seed(trials, seed)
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
    return MBEANNState(config, int(seed), 0, states)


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
) -> tuple[TrialState, dict[str, Any], Champion]:
    """One trial's part of :func:`tell`: its next state, history row and generation champion."""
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
    best_genome = pop[best_i]
    norm = ts.stat.to_json() if config.normalize else None
    champion = Champion(ts.trial, generation, float(fitness[best_i]), best_genome, norm)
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
    }
    children = breed(pop, fitness, config, rng)[0]
    told = dataclasses.replace(ts, rng=rng, population=children, stat=stat, fitness=fitness)
    return told, row, champion


def tell(state: MBEANNState, result: EvalResult) -> tuple[MBEANNState, Metrics]:
    """Take the evaluation of :func:`ask`'s batch: the next state and the generation's metrics.

    Per trial: fitness (diverged episodes ``-inf``), the normalizer update from the recorded,
    non-diverged episodes, the history row, the generation's best and the next generation
    (selection and mutation, :func:`breed`).

    Args:
        state: the state that was asked (not changed).
        result: the evaluation of exactly ``ask(state)`` (``K * population`` episodes, in
            its order).

    Returns:
        ``(state, metrics)``: the state of the next generation; a row and a champion per trial.
    """
    config, p = state.config, state.config.population
    if len(result.returns) != len(state.trials) * p:
        raise ValueError(f"{len(result.returns)} results for {len(state.trials) * p} episodes")
    told = [
        _tell_trial(ts, config, state.generation, result, slice(k * p, (k + 1) * p))
        for k, ts in enumerate(state.trials)
    ]
    trials, rows, champions = (list(x) for x in zip(*told, strict=True))
    return MBEANNState(config, state.seed, state.generation + 1, trials), Metrics(rows, champions)


MBEANN = Algorithm("mbeann", init, ask, tell)
"""MBEANN (any of the four paper variants, by its ``Config``): :func:`init`, :func:`ask`,
:func:`tell` over an :class:`MBEANNState` (see the module docstring)."""
