"""The evolutionary run loop: K independent trials batched on the device.

``run(config, trials=K, seed=s, out=DIR)`` runs K independent evolutionary runs of one
configuration. Trial k has seed ``s + k``, its own ``numpy.random.Generator``
(``default_rng(s + k)``), its own population and its own normalizer; only the device
evaluation is shared (one jitted call for all ``K * population`` episodes). The evaluator's
network is padding-invariant (``mbeann_jax.evaluation``), so trial k of a K-trial run equals a
1-trial run with ``seed = s + k`` exactly, whatever capacity bucket the batch needs.

Per trial, the host random stream is consumed in this order (deterministic):

1. start: ``population`` initial genomes, ``Genome.initial(I, O, rng)`` one after another;
2. every generation g:

   a. reset seeds: ``rng.integers(0, 2**32, size=population, dtype=uint32)``;
   b. record mask: ``rng.random(population) < calc_obstat_prob`` (drawn even when
      normalization is off, then ignored);
   c. (device evaluation; no host randomness)
   d. selection: ``selection.tournament`` for the ``population - elitism`` parents
      (``(population - elitism) * population`` uniforms);
   e. mutation: ``mutation.mutate_population`` of the parents in order; with SPLIT the first
      ``n_topology`` children get topology + parameter mutations, the rest parameters only.

Generation g's networks see the normalizer of generations ``< g`` (one generation of lag):
after the evaluation, the recorded, non-diverged episodes' observation sums are added.

Fitness is the episode return; a diverged episode gets fitness ``-inf`` (it never wins a
tournament against a finite one) and is left out of the history's fitness statistics
(``best``, ``mean``, ``std``, ``min`` are over the non-diverged individuals; NaN when all
diverged) and counted in the ``n_diverged`` column.

The generation's children are bred right after its evaluation (also after the last one), so a
checkpoint taken after generation g holds everything needed to evaluate generation g + 1.

Run directory (``out``): ``config.json``, ``history.csv``, ``champions/`` and
``checkpoints/`` as in ``docs/architecture.md``. ``history.csv`` has the documented columns and,
after them, ``n_diverged``, ``best_ever``, ``capacity`` and ``compiles`` (programs compiled by
the evaluator so far). The timing columns are those of the whole batched generation, repeated
on each trial's row.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import sys
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mbeann_jax import checkpoint as ckpt
from mbeann_jax.config import Config
from mbeann_jax.evaluation import EvalResult, Evaluator, get_evaluator
from mbeann_jax.genome import Genome
from mbeann_jax.history_io import HISTORY_COLUMNS as DOCUMENTED_COLUMNS
from mbeann_jax.mutation import mutate_population
from mbeann_jax.normalizer import RunningStat, usable_episodes
from mbeann_jax.phenotype import compile_population
from mbeann_jax.selection import clean_fitness, elites, tournament

HISTORY_COLUMNS: tuple[str, ...] = (
    *DOCUMENTED_COLUMNS,
    "n_diverged",
    "best_ever",
    "capacity",
    "compiles",
)
"""Columns of ``history.csv`` (the documented ones, then the extras)."""

TIMING_COLUMNS = ("time_eval", "time_host", "time_compile", "time_transfer", "compiles")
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
        with open(path, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=HISTORY_COLUMNS)
            w.writeheader()
            for r in self.rows:
                w.writerow(_csv_row(r))


def _csv_row(r: dict[str, Any]) -> dict[str, Any]:
    return {k: (repr(v) if isinstance(v, float) else v) for k, v in r.items()}


# ---------------------------------------------------------------------- state


@dataclasses.dataclass
class TrialState:
    """One trial's evolutionary state (host).

    Attributes:
        trial: trial index k.
        seed: its seed (run seed + k).
        rng: its random generator.
        population: the genomes to evaluate next.
        stat: its observation statistics.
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


@dataclasses.dataclass
class RunState:
    """The whole run state (what a checkpoint holds).

    Attributes:
        config: the configuration.
        seed: run seed (trial k uses seed + k).
        generation: the next generation to evaluate.
        trials: per-trial states.
        history: rows so far.
    """

    config: Config
    seed: int
    generation: int
    trials: list[TrialState]
    history: History


def initial_state(
    config: Config, trials: int, seed: int, n_inputs: int, n_outputs: int
) -> RunState:
    """The state before generation 0: initial populations from each trial's generator.

    Args:
        config: the configuration.
        trials: K.
        seed: run seed.
        n_inputs: observation size.
        n_outputs: action size.

    Returns:
        The run state.
    """
    states = []
    for k in range(trials):
        rng = np.random.default_rng(seed + k)
        population = [Genome.initial(n_inputs, n_outputs, rng) for _ in range(config.population)]
        states.append(
            TrialState(
                trial=k,
                seed=seed + k,
                rng=rng,
                population=population,
                stat=RunningStat.zeros(n_inputs),
                fitness=np.full(config.population, np.nan),
            )
        )
    return RunState(config, seed, 0, states, History())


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
        population: the evaluated genomes.
        fitness: (P,) their fitness (NaN / -inf lose).
        config: the configuration.
        rng: the trial's generator.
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


# ---------------------------------------------------------------------- one generation


def _stats(values: np.ndarray) -> tuple[float, float, float, float]:
    finite = values[np.isfinite(values)]
    if finite.size == 0:
        return math.nan, math.nan, math.nan, math.nan
    return float(finite.max()), float(finite.mean()), float(finite.std()), float(finite.min())


def run_generation(
    state: RunState, evaluator: Evaluator
) -> tuple[list[dict[str, Any]], EvalResult]:
    """Evaluate the current generation of every trial, update the state and breed.

    Args:
        state: the run state (modified in place; ``generation`` advances by one).
        evaluator: the evaluator.

    Returns:
        ``(rows, result)``: the history rows of this generation (one per trial) and the
        evaluation result of the whole batch.
    """
    t_start = time.perf_counter()
    config = state.config
    g = state.generation
    p = config.population
    seeds, records, means, stds = [], [], [], []
    for ts in state.trials:
        seeds.append(ts.rng.integers(0, 2**32, size=p, dtype=np.uint32))
        rec = ts.rng.random(p) < config.calc_obstat_prob
        records.append(rec if config.normalize else np.zeros(p, bool))
        if config.normalize:
            mean, std = ts.stat.mean, ts.stat.std
        else:
            mean, std = np.zeros(ts.stat.sum.shape), np.ones(ts.stat.sum.shape)
        means.append(np.broadcast_to(mean.astype(np.float32), (p, mean.shape[0])))
        stds.append(np.broadcast_to(std.astype(np.float32), (p, std.shape[0])))
    normalizers = [ts.stat.to_json() if config.normalize else None for ts in state.trials]

    t_bridge = time.perf_counter()
    genomes = [gnm for ts in state.trials for gnm in ts.population]
    population = compile_population(genomes)
    bridge_seconds = time.perf_counter() - t_bridge
    record_all = np.concatenate(records)
    result = evaluator.evaluate(
        population,
        np.concatenate(means),
        np.concatenate(stds),
        np.concatenate(seeds),
        record_all,
        config.episode_steps,
    )

    rows = []
    for k, ts in enumerate(state.trials):
        sl = slice(k * p, (k + 1) * p)
        returns, diverged = result.returns[sl], result.diverged[sl]
        fitness = np.where(diverged | ~np.isfinite(returns), -np.inf, returns)
        ts.fitness = fitness
        if config.normalize:
            use = usable_episodes(
                record_all[sl], diverged, result.obs_sum[sl], result.obs_sumsq[sl]
            )
            ts.stat.increment(
                result.obs_sum[sl][use].sum(axis=0),
                result.obs_sumsq[sl][use].sum(axis=0),
                float(result.obs_count[sl][use].sum()),
            )
        best_i = int(np.argmax(clean_fitness(fitness)))
        best_genome = ts.population[best_i]
        best_f = float(fitness[best_i])
        if math.isfinite(best_f) and best_f > ts.best_fitness:
            ts.best_fitness = best_f
            ts.best_generation = g
            ts.best_genome = best_genome
            ts.best_normalizer = normalizers[k]
        fbest, fmean, fstd, fmin = _stats(fitness)
        pop = ts.population
        rows.append(
            {
                "generation": g,
                "trial": ts.trial,
                "seed": ts.seed,
                "best": fbest,
                "mean": fmean,
                "std": fstd,
                "min": fmin,
                "best_hidden": best_genome.n_hidden,
                "best_links": best_genome.n_links,
                "best_operons": best_genome.n_operons,
                "mean_hidden": float(np.mean([x.n_hidden for x in pop])),
                "mean_links": float(np.mean([x.n_links for x in pop])),
                "mean_operons": float(np.mean([x.n_operons for x in pop])),
                "env_steps": int(result.lengths[sl].sum()),
                "n_diverged": int(diverged.sum()),
                "best_ever": float(ts.best_fitness) if math.isfinite(ts.best_fitness) else math.nan,
                "capacity": int(population.capacity),
                "_best_index": best_i,
                "_normalizer": normalizers[k],
            }
        )
        ts.population = breed(pop, fitness, config, ts.rng)[0]
    state.generation = g + 1
    total = time.perf_counter() - t_start
    transfer = result.transfer_seconds + bridge_seconds
    host = total - result.eval_seconds - result.compile_seconds - transfer
    for r in rows:
        r.update(
            time_eval=result.eval_seconds,
            time_host=host,
            time_compile=result.compile_seconds,
            time_transfer=transfer,
            compiles=int(getattr(evaluator, "n_compiles", 0)),
        )
    return rows, result


# ---------------------------------------------------------------------- run directory


def _versions() -> dict[str, str]:
    import jax

    from mbeann_jax import __version__

    out = {"mbeann_jax": __version__, "jax": jax.__version__, "numpy": np.__version__}
    for mod in ("mujoco", "brax", "orbax.checkpoint"):
        try:
            m = __import__(mod, fromlist=["__version__"])
            out[mod] = str(getattr(m, "__version__", "?"))
        except ImportError:  # pragma: no cover
            pass
    out["python"] = sys.version.split()[0]
    return out


def _write_json(path: Path, data: Any) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    with open(tmp, "w") as f:
        json.dump(data, f, indent=1, allow_nan=False)
    os.replace(tmp, path)


def _finite_or_none(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def champion_json(
    config: Config,
    trial: int,
    generation: int,
    fitness: float,
    genome: Genome,
    normalizer: dict[str, Any] | None,
) -> dict[str, Any]:
    """A champion file's content (format in ``docs/architecture.md``).

    Args:
        config: the configuration.
        trial: trial index.
        generation: generation of the individual.
        fitness: its fitness (None in the file if not finite).
        genome: the genome.
        normalizer: the normalizer it was evaluated with (JSON form) or None.

    Returns:
        The JSON dict.
    """
    return {
        "task": config.task,
        "algorithm": config.algorithm,
        "trial": int(trial),
        "generation": int(generation),
        "fitness": _finite_or_none(fitness),
        "genome": genome.to_json(),
        "normalizer": normalizer,
        "obs_clip": config.obs_clip if config.normalize else None,
    }


def read_run_config(out: str | os.PathLike[str]) -> tuple[Config, int, int]:
    """Read ``config.json`` of a run directory.

    Args:
        out: the run directory.

    Returns:
        ``(config, trials, seed)``.
    """
    path = Path(out) / "config.json"
    if not path.is_file():
        raise ValueError(f"{out} is not a run directory (no config.json)")
    with open(path) as f:
        data = json.load(f)
    try:
        return Config.from_json(data["config"]), int(data["trials"]), int(data["seed"])
    except KeyError as e:
        raise ValueError(f"{path} lacks {e.args[0]!r}") from None


class _RunDir:
    """Writes the run directory's files."""

    def __init__(self, out: str | os.PathLike[str], config: Config, trials: int, seed: int):
        self.path = Path(out)
        self.config = config
        self.champions = self.path / "champions"
        self.checkpoints = self.path / "checkpoints"
        self.history = self.path / "history.csv"
        self.trials, self.seed = trials, seed

    def start(self, history: History) -> None:
        self.champions.mkdir(parents=True, exist_ok=True)
        _write_json(
            self.path / "config.json",
            {
                "format": "mbeann_jax.run",
                "config": self.config.to_json(),
                "trials": self.trials,
                "seed": self.seed,
                "versions": _versions(),
            },
        )
        history.to_csv(self.history)

    def append(self, rows: list[dict[str, Any]]) -> None:
        with open(self.history, "a", newline="") as f:
            w = csv.DictWriter(f, fieldnames=HISTORY_COLUMNS)
            for r in rows:
                w.writerow(_csv_row(r))

    def champions_of(self, state: RunState, rows: list[dict[str, Any]], parents) -> None:
        for ts, r, pop in zip(state.trials, rows, parents, strict=True):
            k, g = ts.trial, r["generation"]
            if self.config.save_generation_champions:
                i = r["_best_index"]
                fit = float(ts.fitness[i])
                data = champion_json(self.config, k, g, fit, pop[i], r["_normalizer"])
                _write_json(self.champions / f"trial{k:02d}_gen{g:04d}.json", data)
            if ts.best_generation == g and ts.best_genome is not None:
                data = champion_json(
                    self.config, k, g, ts.best_fitness, ts.best_genome, ts.best_normalizer
                )
                _write_json(self.champions / f"trial{k:02d}_best.json", data)


# ---------------------------------------------------------------------- checkpoints


def state_to_checkpoint(state: RunState) -> tuple[dict[str, Any], dict[str, Any]]:
    """Split a run state into orbax items: arrays and JSON metadata.

    Args:
        state: the run state.

    Returns:
        ``(arrays, meta)``.
    """
    arrays: dict[str, Any] = {}
    trials_meta = []
    for ts in state.trials:
        arrays[f"trial{ts.trial:02d}"] = {
            "population": ckpt.pack_genomes(ts.population),
            "stat_sum": ts.stat.sum,
            "stat_sumsq": ts.stat.sumsq,
            "stat_count": np.asarray(ts.stat.count, np.float64),
            "fitness": np.asarray(ts.fitness, np.float64),
        }
        trials_meta.append(
            {
                "trial": ts.trial,
                "seed": ts.seed,
                "rng": ckpt.rng_state_to_json(ts.rng),
                "best_fitness": _finite_or_none(ts.best_fitness),
                "best_generation": ts.best_generation,
                "best_genome": None if ts.best_genome is None else ts.best_genome.to_json(),
                "best_normalizer": ts.best_normalizer,
            }
        )
    meta = {
        "config": state.config.to_json(),
        "seed": state.seed,
        "n_trials": len(state.trials),
        "generation": state.generation,
        "trials": trials_meta,
        "history": [_json_row(r) for r in state.history.rows],
    }
    return arrays, meta


def _json_row(r: dict[str, Any]) -> dict[str, Any]:
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in r.items()}


def _row_from_json(r: dict[str, Any]) -> dict[str, Any]:
    return {k: (math.nan if v is None else v) for k, v in r.items()}


def state_from_checkpoint(
    arrays: dict[str, Any], meta: dict[str, Any], config: Config, trials: int, seed: int
) -> RunState:
    """Rebuild a run state, checking that it belongs to this configuration.

    Args:
        arrays: restored arrays.
        meta: restored metadata.
        config: the configuration of the run being resumed.
        trials: its number of trials.
        seed: its seed.

    Returns:
        The run state.

    Raises:
        CheckpointError: on any mismatch.
    """
    saved = meta.get("config")
    if saved != config.to_json():
        if isinstance(saved, dict):
            mine = config.to_json()
            diff = sorted(k for k in set(saved) | set(mine) if saved.get(k) != mine.get(k))
            detail = ", ".join(f"{k}: {saved.get(k)!r} vs {mine.get(k)!r}" for k in diff)
        else:
            detail = "no configuration stored"
        raise ckpt.CheckpointError(
            f"the checkpoint belongs to another configuration (checkpoint vs this run: {detail})"
        )
    if meta.get("n_trials") != trials or meta.get("seed") != seed:
        raise ckpt.CheckpointError(
            f"the checkpoint has {meta.get('n_trials')} trials with seed {meta.get('seed')}, "
            f"this run has {trials} trials with seed {seed}"
        )
    states = []
    try:
        for tm in meta["trials"]:
            k = int(tm["trial"])
            a = arrays[f"trial{k:02d}"]
            population = ckpt.unpack_genomes(a["population"])
            if len(population) != config.population:
                raise ckpt.CheckpointError(
                    f"trial {k} holds {len(population)} genomes, the config says "
                    f"{config.population}"
                )
            best = tm["best_fitness"]
            states.append(
                TrialState(
                    trial=k,
                    seed=int(tm["seed"]),
                    rng=ckpt.rng_from_json(tm["rng"]),
                    population=population,
                    stat=RunningStat(
                        np.asarray(a["stat_sum"], np.float64),
                        np.asarray(a["stat_sumsq"], np.float64),
                        float(np.asarray(a["stat_count"])),
                    ),
                    fitness=np.asarray(a["fitness"], np.float64),
                    best_fitness=-math.inf if best is None else float(best),
                    best_generation=int(tm["best_generation"]),
                    best_genome=None
                    if tm["best_genome"] is None
                    else Genome.from_json(tm["best_genome"]),
                    best_normalizer=tm["best_normalizer"],
                )
            )
        history = History([_row_from_json(r) for r in meta["history"]])
        generation = int(meta["generation"])
    except (KeyError, TypeError) as e:
        raise ckpt.CheckpointError(f"the checkpoint is incomplete: missing {e}") from None
    return RunState(config, seed, generation, states, history)


# ---------------------------------------------------------------------- run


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
) -> History:
    """Run ``trials`` independent evolutionary runs of ``config`` (batched on the device).

    Args:
        config: the configuration (e.g. ``presets.paper("HalfCheetah-v5", "split-mbeann")``).
        trials: K, the number of independent trials; trial k has seed ``seed + k``.
        seed: the run seed.
        out: run directory (config.json, history.csv, champions/, checkpoints/); None keeps
            everything in memory.
        resume: continue from the latest checkpoint in ``out`` (its configuration, trials and
            seed must equal these).
        progress: show a progress bar (default: when stderr is a terminal).
        evaluator: an evaluator to use (default: the cached one of the config's backend).
        stop_after: stop after this many generations in this call without a final
            checkpoint (simulates an interruption; for tests).

    Returns:
        The :class:`History` (all generations, including those before a resume).

    Raises:
        ValueError: on bad arguments, or a run directory that already holds a run when
            ``resume`` is False.
        mbeann_jax.checkpoint.CheckpointError: when resuming from a damaged checkpoint or
            one of another configuration.

    Example:
        >>> from mbeann_jax import presets
        >>> h = run(presets.paper("PointReach-v0", "split-mbeann"), trials=2)  # doctest: +SKIP
    """
    if not isinstance(config, Config):
        raise ValueError(f"config must be a mbeann_jax Config, got {type(config).__name__}")
    config.validate()
    if isinstance(trials, bool) or not isinstance(trials, int) or trials < 1:
        raise ValueError(f"trials must be an integer >= 1, got {trials!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    if resume and out is None:
        raise ValueError("resume=True needs the run directory `out`")
    if evaluator is None:
        evaluator = get_evaluator(config.task, config)

    run_dir = None if out is None else _RunDir(out, config, trials, seed)
    state = None
    if run_dir is not None:
        has_run = (run_dir.path / "config.json").exists()
        if has_run and not resume:
            raise ValueError(
                f"{run_dir.path} already holds a run; resume it (mbeann-jax resume "
                f"{run_dir.path}) or choose another output directory"
            )
        if resume:
            if not has_run:
                raise ValueError(f"{run_dir.path} holds no run to resume (no config.json)")
            saved_config, saved_trials, saved_seed = read_run_config(run_dir.path)
            if saved_config != config or saved_trials != trials or saved_seed != seed:
                raise ckpt.CheckpointError(
                    f"{run_dir.path}/config.json describes another run than the one requested"
                )
            step = ckpt.latest_step(run_dir.checkpoints)
            if step is not None:
                arrays, meta, _ = ckpt.restore_checkpoint(run_dir.checkpoints, step)
                state = state_from_checkpoint(arrays, meta, config, trials, seed)
            elif run_dir.checkpoints.exists() and any(run_dir.checkpoints.iterdir()):
                raise ckpt.CheckpointError(
                    f"{run_dir.checkpoints} holds no complete checkpoint (damaged or partial)"
                )
    if state is None:
        state = initial_state(
            config, trials, seed, evaluator.observation_size, evaluator.action_size
        )
    if run_dir is not None:
        run_dir.start(state.history)

    if progress is None:
        progress = sys.stderr.isatty()
    from tqdm.auto import tqdm

    bar = tqdm(
        total=config.generations,
        initial=state.generation,
        disable=not progress,
        desc=f"{config.algorithm} {config.task}",
        unit="gen",
    )
    done_here = 0
    try:
        while state.generation < config.generations:
            if stop_after is not None and done_here >= stop_after:
                return state.history
            t0 = time.perf_counter()
            parents = [ts.population for ts in state.trials]
            rows, _ = run_generation(state, evaluator)
            if run_dir is not None:
                run_dir.champions_of(state, rows, parents)
            for r in rows:
                r.pop("_best_index")
                r.pop("_normalizer")
            state.history.rows.extend(rows)
            if run_dir is not None:
                run_dir.append(rows)
                every = config.checkpoint_every
                last = state.generation == config.generations
                if last or (every > 0 and state.generation % every == 0):
                    arrays, meta = state_to_checkpoint(state)
                    ckpt.save_checkpoint(
                        run_dir.checkpoints, state.generation, arrays, meta, config.keep_checkpoints
                    )
            done_here += 1
            best = max((r["best_ever"] for r in rows), default=math.nan)
            bar.set_postfix(best=f"{best:.2f}", s_per_gen=f"{time.perf_counter() - t0:.2f}")
            bar.update(1)
    finally:
        bar.close()
    return state.history


def resume(
    out: str | os.PathLike[str],
    *,
    progress: bool | None = None,
    evaluator: Evaluator | None = None,
) -> History:
    """Continue the run in ``out`` from its latest checkpoint, to its configured end.

    Args:
        out: the run directory.
        progress: show a progress bar (default: when stderr is a terminal).
        evaluator: an evaluator to use (default: the cached one of the config's backend).

    Returns:
        The full :class:`History`.
    """
    config, trials, seed = read_run_config(out)
    return run(config, trials, seed, out, resume=True, progress=progress, evaluator=evaluator)
