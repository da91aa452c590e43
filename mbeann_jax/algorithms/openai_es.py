"""OpenAI-ES (Salimans et al. 2017) on a fixed network, as init / ask / tell.

The baseline beside the MBEANN variants: the strategy whose input normalization they borrowed
(:mod:`mbeann_jax.algorithms.es_strategy`: antithetic Gaussian perturbations, centered ranks,
L2 weight decay and Adam) on a network of fixed size
(:mod:`mbeann_jax.algorithms.fixed_topology`), at ``2 * pairs`` episodes per generation and,
with ``env_step_budget``, a per-trial env-step budget. Trial k is seeded with ``seed + k``
(its numpy generator, ``jax.random.PRNGKey(seed + k)`` and its own normalizer), so trial k of
a K-trial run equals a 1-trial run with ``seed + k``; streams and settings: ``docs/algorithm.md``.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import math
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from mbeann_jax.algorithms.algorithm import Algorithm, Metrics, check_trials_seed
from mbeann_jax.algorithms.es_strategy import OpenAIESState, openai_es
from mbeann_jax.algorithms.fixed_topology import (
    FixedTopology,
    init_params,
    params_to_genome,
    params_to_population,
)
from mbeann_jax.evaluation.interface import EvalBatch, EvalResult
from mbeann_jax.formats.champion import Champion
from mbeann_jax.genomes.normalizer import RunningStat, usable_episodes
from mbeann_jax.genomes.selection import fitness_summary
from mbeann_jax.settings.es_config import OpenAIESConfig

# ---------------------------------------------------------------------- the algorithm


@dataclasses.dataclass(frozen=True)
class StepFunctions:
    """The compiled device functions of K trials: ``init``, ``ask`` (the JAX keys split, the
    noise, the candidates and their compiled population) and ``tell``, all over a leading
    trial axis; ``compile_seconds`` is what compiling them took."""

    init: Any
    ask: Any
    tell: Any
    compile_seconds: float


def _hyper(config: OpenAIESConfig) -> tuple[float, ...]:
    c = config
    return (c.sigma, c.learning_rate, c.l2_coeff, c.adam_b1, c.adam_b2, c.adam_eps)


@functools.lru_cache(maxsize=16)
def _step_functions(
    hyper: tuple[float, ...], pairs: int, topology: FixedTopology, trials: int, center: bool
) -> StepFunctions:
    sigma, learning_rate, l2_coeff, b1, b2, eps = hyper
    es = openai_es(pairs, sigma, learning_rate, l2_coeff, b1, b2, eps)
    m = 2 * pairs + int(center)

    def ask_all(state: OpenAIESState, keys: jax.Array):
        keys, sub = jax.vmap(jax.random.split, out_axes=1)(keys)
        noise, cand = jax.vmap(es.ask)(state, sub)
        if center:
            cand = jnp.concatenate([cand, state.params[:, None, :]], axis=1)
        pop = params_to_population(topology, cand.reshape(trials * m, -1))
        return keys, noise, cand, pop

    f32 = jnp.float32
    sds = jax.ShapeDtypeStruct
    t0 = time.perf_counter()
    init = jax.jit(jax.vmap(es.init)).lower(sds((trials, topology.n_params), f32)).compile()
    state = jax.eval_shape(jax.vmap(es.init), sds((trials, topology.n_params), f32))
    keys = jax.eval_shape(jax.vmap(jax.random.PRNGKey), sds((trials,), jnp.uint32))
    ask = jax.jit(ask_all).lower(state, keys).compile()
    tell = (
        jax.jit(jax.vmap(es.tell))
        .lower(state, sds((trials, pairs, topology.n_params), f32), sds((trials, 2 * pairs), f32))
        .compile()
    )
    return StepFunctions(init, ask, tell, time.perf_counter() - t0)


def step_functions(
    config: OpenAIESConfig, topology: FixedTopology, trials: int
) -> tuple[StepFunctions, bool]:
    """The compiled functions of a run's shapes and settings (compiled ahead of time once per
    process and cached), and whether this call compiled them.

    Args:
        config: the settings.
        topology: the fixed network.
        trials: K.

    Returns:
        ``(functions, compiled_now)``.
    """
    hits = _step_functions.cache_info().hits
    fns = _step_functions(_hyper(config), config.pairs, topology, trials, config.eval_center)
    return fns, _step_functions.cache_info().hits == hits


@dataclasses.dataclass(frozen=True)
class ESRunState:
    """The whole state of a K-trial OpenAI-ES run (what a checkpoint holds).

    Attributes:
        config: the settings.
        seed: the run seed (trial k has ``seed + k``).
        env_step_budget: the per-trial env-step budget, or None (``config.generations``).
        topology: the fixed network (from the task's sizes and ``config.n_hidden``).
        es: the trials' strategy states, (K, ...) (parameters, Adam state, tell counter).
        keys: (K, 2) the trials' JAX keys (the next generation's noise).
        rngs: the trials' numpy generators (reset seeds and record masks; never drawn from:
            ``ask`` and ``tell`` draw from copies).
        stats: each trial's ``RunningStat`` (None without normalization).
        generation: the next generation to evaluate.
        env_steps_total: (K,) int64 env steps so far.
        active: (K,) bool, below the budget (still updated).
    """

    config: OpenAIESConfig
    seed: int
    env_step_budget: int | None
    topology: FixedTopology
    es: OpenAIESState
    keys: jax.Array
    rngs: list[np.random.Generator]
    stats: list[RunningStat | None]
    generation: int
    env_steps_total: np.ndarray
    active: np.ndarray

    @property
    def trials(self) -> int:
        """K."""
        return len(self.rngs)

    @property
    def done(self) -> bool:
        """No trial is active, or (without a budget) every generation has been told."""
        generations_left = self.env_step_budget is not None or (
            self.generation < self.config.generations
        )
        return not (self.active.any() and generations_left)

    @property
    def functions(self) -> StepFunctions:
        """The compiled device functions of its shapes (:func:`step_functions`)."""
        return step_functions(self.config, self.topology, self.trials)[0]


def init(
    config: OpenAIESConfig,
    seed: int,
    *,
    sizes: tuple[int, int],
    trials: int = 1,
    env_step_budget: int | None = None,
) -> ESRunState:
    """The state before generation 0: every trial's initial parameters, Adam state and key.

    Args:
        config: the settings.
        seed: the run seed (an integer: trial k's generator is ``default_rng(seed + k)``).
        sizes: ``(I, O)``, the task's observation and action sizes.
        trials: K.
        env_step_budget: the per-trial env-step budget (an integer >= 1), or None to run
            ``config.generations`` generations.

    Returns:
        The state.
    """
    check_trials_seed(trials, seed)
    if env_step_budget is not None and int(env_step_budget) < 1:
        raise ValueError(f"env_step_budget must be >= 1, got {env_step_budget!r}")
    seed = int(seed)
    topology = FixedTopology(int(sizes[0]), int(sizes[1]), config.n_hidden)
    fns = step_functions(config, topology, trials)[0]
    rngs = [np.random.default_rng(seed + k) for k in range(trials)]
    scale, std0 = config.hidden_init_scale, config.output_init_std
    p0 = np.stack([init_params(topology, r, scale, std0) for r in rngs])
    stats = [RunningStat.zeros(topology.n_inputs) if config.normalize else None] * trials
    stats = [None if st is None else st.copy() for st in stats]
    return ESRunState(
        config=config,
        seed=seed,
        env_step_budget=None if env_step_budget is None else int(env_step_budget),
        topology=topology,
        es=fns.init(jnp.asarray(p0)),
        keys=jnp.stack([jax.random.PRNGKey(seed + k) for k in range(trials)]),
        rngs=rngs,
        stats=stats,
        generation=0,
        env_steps_total=np.zeros(trials, np.int64),
        active=np.ones(trials, bool),
    )


def _episode_inputs(state: ESRunState) -> tuple[np.ndarray, np.ndarray, list[Any]]:
    """Per trial, from copies of the generators: reset seeds (shared within a pair with
    ``common_reset``) and the record mask; and the advanced copies."""
    config = state.config
    n, m = config.pairs, config.episodes_per_generation
    rngs = [copy.deepcopy(r) for r in state.rngs]
    seeds = np.empty((len(rngs), m), np.uint32)
    record = np.empty((len(rngs), m), bool)
    for k, r in enumerate(rngs):
        if config.common_reset:
            seeds[k, : 2 * n] = np.repeat(r.integers(0, 2**32, size=n, dtype=np.uint32), 2)
        else:
            seeds[k, : 2 * n] = r.integers(0, 2**32, size=2 * n, dtype=np.uint32)
        if config.eval_center:
            seeds[k, 2 * n] = r.integers(0, 2**32, dtype=np.uint32)
        record[k] = r.random(m) < config.calc_obstat_prob
    return seeds, record, rngs


def ask(state: ESRunState) -> EvalBatch:
    """The generation's episodes: every trial's ``2 n`` candidates (and its centre).

    Args:
        state: the state (not changed).

    Returns:
        The batch of ``K * episodes_per_generation`` episodes, trial-major: the candidates'
        compiled networks, each trial's normalizer, reset seeds, record mask and input clip
        (``config.obs_clip``; inf without one).
    """
    config, k_trials = state.config, state.trials
    m, obs_dim = config.episodes_per_generation, state.topology.n_inputs
    _, _, _, pop = state.functions.ask(state.es, state.keys)
    seeds, record, _ = _episode_inputs(state)
    if config.normalize:
        mean = np.stack([st.mean for st in state.stats])
        std = np.stack([st.std for st in state.stats])
    else:
        mean, std = np.zeros((k_trials, obs_dim)), np.ones((k_trials, obs_dim))
    mean = np.repeat(mean, m, axis=0).astype(np.float32)
    std = np.repeat(std, m, axis=0).astype(np.float32)
    clip = np.full(k_trials * m, config.eval_spec().obs_clip or np.inf, np.float32)
    jax.block_until_ready(pop)
    return EvalBatch(pop, mean, std, seeds.reshape(-1), record.reshape(-1), clip)


def candidates(state: ESRunState) -> np.ndarray:
    """The (K, episodes_per_generation, D) parameters :func:`ask` evaluates (recomputed)."""
    return np.asarray(state.functions.ask(state.es, state.keys)[2])


def _keep_finished(active: np.ndarray, new: Any, old: Any) -> Any:
    """The batched ES state with the trials that are no longer active left as they were.

    A trial that has spent its env-step budget is still evaluated (the batch keeps its shape)
    but no longer updated: its parameters, Adam state and normalizer stay those of its last
    recorded generation, so its final centre is the one its history ends with.
    """
    if active.all():
        return new
    keep = jnp.asarray(active)

    def pick(n: Any, o: Any) -> Any:
        if n.ndim == 0 or n.shape[0] != keep.shape[0]:
            return n
        return jnp.where(keep.reshape(keep.shape + (1,) * (n.ndim - 1)), n, o)

    return jax.tree_util.tree_map(pick, new, old)


def fitness_of(state: ESRunState, result: EvalResult) -> np.ndarray:
    """(K, episodes_per_generation) fitness: the returns, ``-inf`` for diverged episodes."""
    shape = (state.trials, state.config.episodes_per_generation)
    returns = result.returns.reshape(shape)
    return np.where(result.diverged.reshape(shape) | ~np.isfinite(returns), -np.inf, returns)


def tell(state: ESRunState, result: EvalResult) -> tuple[ESRunState, Metrics]:
    """Take the evaluation of :func:`ask`'s batch: the next state and the generation's metrics.

    The Adam step of every active trial from its ``2 n`` returns (diverged episodes count as
    ``-inf``), the normalizer update from its recorded, non-diverged episodes and its env
    steps; then the budget check.

    Args:
        state: the state that was asked (not changed).
        result: the evaluation of exactly ``ask(state)``.

    Returns:
        ``(state, metrics)``: the next state; a row and a champion (the best perturbed
        network, as the genome of the fixed network) per trial that was active.
    """
    config, k_trials = state.config, state.trials
    n, m, obs_dim = config.pairs, config.episodes_per_generation, state.topology.n_inputs
    if len(result.returns) != k_trials * m:
        raise ValueError(f"{len(result.returns)} results for {k_trials * m} episodes")
    fns = state.functions
    keys, noise, cand, _ = fns.ask(state.es, state.keys)
    _, record, rngs = _episode_inputs(state)
    fitness = fitness_of(state, result)
    new_es, _ = fns.tell(state.es, noise, jnp.asarray(fitness[:, : 2 * n], jnp.float32))
    es = _keep_finished(state.active, new_es, state.es)
    stats = [None if st is None else st.copy() for st in state.stats]
    if config.normalize:
        use = usable_episodes(
            record.reshape(-1), result.diverged, result.obs_sum, result.obs_sumsq
        ).reshape(k_trials, m)
        osum = result.obs_sum.reshape(k_trials, m, obs_dim)
        osq = result.obs_sumsq.reshape(k_trials, m, obs_dim)
        ocnt = result.obs_count.reshape(k_trials, m)
        for k in np.flatnonzero(use.any(axis=1) & state.active):
            u = use[k]
            stats[k].increment(osum[k][u].sum(0), osq[k][u].sum(0), ocnt[k][u].sum())
    env_steps = result.lengths.reshape(k_trials, m).sum(axis=1)
    executed = result.executed_by_episode().reshape(k_trials, m).sum(axis=1)
    env_steps_total = state.env_steps_total + np.where(state.active, env_steps, 0)
    jax.block_until_ready(es)
    metrics = _metrics(state, fitness, np.asarray(cand), env_steps, executed, env_steps_total)
    active = state.active.copy()
    if state.env_step_budget is not None:
        active &= env_steps_total < state.env_step_budget
    after = dataclasses.replace(
        state,
        es=es,
        keys=keys,
        rngs=rngs,
        stats=stats,
        generation=state.generation + 1,
        env_steps_total=env_steps_total,
        active=active,
    )
    return after, metrics


def _metrics(
    state: ESRunState,
    fitness: np.ndarray,
    cand: np.ndarray,
    env_steps: np.ndarray,
    executed: np.ndarray,
    env_steps_total: np.ndarray,
) -> Metrics:
    """The rows and champions of :func:`tell`, one per trial that was active."""
    n, top, generation = state.config.pairs, state.topology, state.generation
    rows, champions = [], []
    for k in np.flatnonzero(state.active):
        f = fitness[k, : 2 * n]
        i_best = int(np.argmax(f))
        stat = state.stats[k]
        genome = params_to_genome(top, cand[k, i_best])
        norm = None if stat is None else stat.to_json()
        champions.append(Champion(int(k), generation, float(f[i_best]), genome, norm))
        row = {"generation": generation, "trial": int(k), "seed": state.seed + int(k)}
        row.update(fitness_summary(f))
        row.update(
            best_hidden=top.n_hidden,
            best_links=top.n_links,
            best_operons=top.n_operons,
            mean_hidden=float(top.n_hidden),
            mean_links=float(top.n_links),
            mean_operons=float(top.n_operons),
            env_steps=int(env_steps[k]),
            env_steps_executed=int(executed[k]),
            n_diverged=int(np.sum(~np.isfinite(fitness[k]))),
            center=float(fitness[k, 2 * n]) if state.config.eval_center else math.nan,
            env_steps_total=int(env_steps_total[k]),
        )
        rows.append(row)
    return Metrics(rows, champions)


def final_centers(state: ESRunState) -> list[Champion]:
    """Every trial's final unperturbed parameters with its final statistics, as the champion
    of its last generation (fitness None: not evaluated)."""
    params = np.asarray(state.es.params)
    return [
        Champion(
            k,
            state.generation - 1,
            None,
            params_to_genome(state.topology, params[k]),
            None if state.stats[k] is None else state.stats[k].to_json(),
        )
        for k in range(state.trials)
    ]


OpenAIES = Algorithm("openai-es", init, ask, tell, ("center", "env_steps_total"))
"""The OpenAI-ES baseline: :func:`init`, :func:`ask`, :func:`tell` over an
:class:`ESRunState`."""
