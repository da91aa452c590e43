"""Throughput of mbeann_jax against what a user runs today, measured side by side.

For each task at the paper's settings (``presets.paper``, SPLIT-MBEANN) ``distinct_genomes``
genomes are grown by ``grow_generations`` rounds of the paper's mutations and tiled over the
population and K trials. Then, on the same machine:

1. ``mjx``: one generation of ``evolution.run_generation`` with the MJX evaluator for every K of
   ``trials`` (a lockstep batch of K x population), compiled ahead of time: genome-episodes/s,
   env-steps/s and the end-to-end seconds of the generation;
2. ``ceiling``: a bare MJX rollout of the same batch with a zero-cost open-loop policy, for the
   same number of loop steps; our fraction of it;
3. ``reference[1p]`` / ``reference[<n>p]``: the pyMBEANN way (``benchmarks/reference_way.py``)
   in one process and over a pool, on a subset of genomes, extrapolated per env step;
4. ``native``: ``backend="mujoco"`` on every core at the smallest K of ``native_trials``;
5. projections of the paper's experiments (``measured`` and ``full``-length episodes).

``benchmarks/README.md`` ("throughput.py") defines every figure. Everything is written to
``benchmarks/results/throughput_<tag>.json`` (after every measurement, so an interrupted run
keeps its results) and ``throughput_<tag>.md``, with the device, CPU, versions, load average,
the exact command and, per task, the physics each way stepped (``machine_info.physics_of``).

Run (GPU, paper sizes)::

    python benchmarks/throughput.py --trials 1,10,30 --steps 1000 --population paper

Run (a CPU, reduced sizes)::

    python benchmarks/throughput.py --population 20 --steps 200 --trials 1,2
"""

from __future__ import annotations

import argparse
import concurrent.futures
import dataclasses
import json
import math
import os
import shlex
import statistics
import sys
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import host_ops  # noqa: E402
import native_throughput  # noqa: E402
import reference_way  # noqa: E402
from machine_info import physics_of  # noqa: E402

RESULTS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results")
TASKS: tuple[str, ...] = ("HalfCheetah-v5", "Hopper-v5", "Walker2d-v5")
PAPER_TRIALS = 30
PAPER_ALGORITHMS = 4
PAPER_STEPS = 1000
ACTION_TABLE = 16
"""Open-loop actions per episode cycled by the ceiling's zero-cost policy."""
TERMINATING: tuple[str, ...] = ("Hopper-v5", "Walker2d-v5")
"""Tasks that end episodes early (``terminate_when_unhealthy``)."""
CEILING_POLICIES: tuple[str, ...] = ("zero", "random")
"""The ceiling's zero-cost policies: zero actions, a cycled table of uniform random actions."""


# ---------------------------------------------------------------------- machine


def machine_info() -> dict[str, Any]:
    """The machine, the JAX device and the versions (``native_throughput._machine`` plus JAX).

    Returns:
        A JSON-serialisable dict.
    """
    import jax

    info = native_throughput._machine()
    dev = jax.devices()[0]
    info.update(
        device=str(dev),
        device_kind=str(dev.device_kind),
        device_count=jax.device_count(),
        matmul_precision=str(jax.config.jax_default_matmul_precision),
        x64=bool(jax.config.jax_enable_x64),
    )
    try:
        from importlib.metadata import version

        info["mujoco_mjx"] = version("mujoco-mjx")
        info["brax"] = version("brax")
    except Exception:  # pragma: no cover - metadata missing
        pass
    return info


def _load() -> list[float] | None:
    return [round(x, 2) for x in os.getloadavg()] if hasattr(os, "getloadavg") else None


# ---------------------------------------------------------------------- ceiling


def build_ceiling(env: Any):
    """The bare MJX rollout: reset, then ``n_steps`` vmapped env steps of a zero-cost policy.

    The policy is open loop: step ``t`` plays ``actions[t % T]``, a precomputed table, so no
    network, normalization, masking or statistics run; only the physics, reward and done of
    ``env.step``.

    Args:
        env: a brax-style env.

    Returns:
        ``ceiling(seeds (B,) uint32, actions (T, B, A) float32, n_steps () int32)`` returning
        the final observations and rewards (device arrays).
    """
    import jax

    from mbeann_jax.evaluation.rollout import build_reset

    reset = build_reset(env)
    v_step = jax.vmap(env.step)

    def ceiling(seeds, actions, n_steps):
        table = actions.shape[0]

        def body(t, state):
            return v_step(state, actions[t % table])

        state = jax.lax.fori_loop(0, n_steps, body, reset(seeds))
        return state.obs, state.reward

    return ceiling


def compile_ceiling(env: Any, batch: int) -> Any:
    """Compile :func:`build_ceiling` for a batch size (ahead of time).

    Args:
        env: the env.
        batch: B.

    Returns:
        The compiled function.
    """
    import jax
    import jax.numpy as jnp

    sds = jax.ShapeDtypeStruct
    args = (
        sds((batch,), jnp.uint32),
        sds((ACTION_TABLE, batch, int(env.action_size)), jnp.float32),
        sds((), jnp.int32),
    )
    return jax.jit(build_ceiling(env)).lower(*args).compile()


# ---------------------------------------------------------------------- helpers


def _median(xs: Sequence[float]) -> float:
    return float(statistics.median(xs)) if xs else math.nan


def _rate(n: float, s: float) -> float:
    return n / s if s > 0 else math.nan


class _Writer:
    """Holds the result dict and rewrites the JSON and markdown files after every change."""

    def __init__(self, result: dict[str, Any], json_path: str | None, md_path: str | None):
        self.result, self.json_path, self.md_path = result, json_path, md_path

    def flush(self) -> None:
        if self.json_path:
            os.makedirs(os.path.dirname(os.path.abspath(self.json_path)), exist_ok=True)
            tmp = self.json_path + ".tmp"
            with open(tmp, "w") as f:
                json.dump(self.result, f, indent=2, default=_json_default)
            os.replace(tmp, self.json_path)
        if self.md_path:
            with open(self.md_path, "w") as f:
                f.write(markdown(self.result))


def _json_default(x: Any) -> Any:
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.floating):
        return float(x)
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")


def _say(verbose: bool, msg: str) -> None:
    if verbose:
        print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


def _state_with(config: Any, genomes: list[Any], trials: int, seed: int, n_in: int, n_out: int):
    """A run state of K trials whose populations are all ``genomes`` (reset seeds differ)."""
    from mbeann_jax.algorithms.mbeann import MBEANN

    return _with_population(MBEANN.init(config, seed, sizes=(n_in, n_out), trials=trials), genomes)


def _with_population(state: Any, genomes: list[Any]) -> Any:
    """The run state with every trial's population replaced by ``genomes``."""
    trials = [dataclasses.replace(ts, population=list(genomes)) for ts in state.trials]
    return dataclasses.replace(state, trials=trials)


def _paper_mean_length(lengths: np.ndarray, limit: int) -> float:
    """Mean episode length at the paper's limit, if episodes that hit ``limit`` ran to 1000."""
    lengths = np.asarray(lengths)
    return float(np.mean(np.where(lengths >= int(limit), max(PAPER_STEPS, int(limit)), lengths)))


def _timed_generation(state: Any, genomes: list[Any], evaluator: Any) -> tuple[dict[str, Any], Any]:
    """One ``run_generation`` from the benchmark genomes: its timings and episode lengths,
    and the state after it."""
    from mbeann_jax.runs.evolution import run_generation

    state = _with_population(state, genomes)
    t0 = time.perf_counter()
    told, res, rows = run_generation(state, evaluator)
    wall = time.perf_counter() - t0
    lengths = res.lengths
    return {
        "generation_seconds": wall,
        "eval_seconds": float(res.eval_seconds),
        "transfer_seconds": float(res.transfer_seconds),
        "compile_seconds": float(res.compile_seconds),
        "host_seconds": float(rows[0]["time_host"]),
        "env_steps": int(lengths.sum()),
        "steps_run": None if res.steps_run is None else int(res.steps_run),
        "mean_length": float(lengths.mean()),
        "mean_length_paper_limit": _paper_mean_length(lengths, state.config.episode_steps),
        "max_length": int(lengths.max()),
        "diverged": int(res.diverged.sum()),
        "mean_return": float(np.mean(res.returns)),
    }, told


def _summarise(reps: list[dict[str, Any]], batch: int) -> dict[str, Any]:
    """Best-of-repeats rates (and medians) of timed generations."""

    # The repeats draw different reset seeds: with early termination they can run different
    # numbers of steps, so the best repeat is the one with the lowest cost per step executed.
    def cost(r: dict[str, Any]) -> float:
        steps = r["env_steps"] if r["steps_run"] is None else batch * r["steps_run"]
        return (r["eval_seconds"] + r["transfer_seconds"]) / max(1, steps)

    best = min(reps, key=cost)
    eval_s = best["eval_seconds"] + best["transfer_seconds"]
    out = {
        "batch": batch,
        "repeats": len(reps),
        "eval_plus_transfer_seconds": eval_s,
        "eval_plus_transfer_seconds_median": _median(
            [r["eval_seconds"] + r["transfer_seconds"] for r in reps]
        ),
        "genome_episodes_per_s": _rate(batch, eval_s),
        "env_steps_per_s": _rate(best["env_steps"], eval_s),
        "generation_seconds": min(r["generation_seconds"] for r in reps),
        "generation_seconds_median": _median([r["generation_seconds"] for r in reps]),
        "host_seconds": _median([r["host_seconds"] for r in reps]),
        "mean_length_all_repeats": float(np.mean([r["mean_length"] for r in reps])),
        "mean_length_paper_limit_all_repeats": float(
            np.mean([r["mean_length_paper_limit"] for r in reps])
        ),
        "best": best,
        "all": reps,
    }
    if best["steps_run"] is not None:
        out["executed_env_steps"] = batch * best["steps_run"]
        out["executed_env_steps_per_s"] = _rate(batch * best["steps_run"], best["eval_seconds"])
        out["steps_run_max"] = max(int(r["steps_run"]) for r in reps)
    return out


# ---------------------------------------------------------------------- measurements


@dataclasses.dataclass
class _Context:
    """What every measurement of one task needs."""

    task: str
    config: Any
    genomes: list[Any]
    n_in: int
    n_out: int
    seed: int
    repeats: int
    writer: _Writer
    verbose: bool
    ceiling_policies: tuple[str, ...] = CEILING_POLICIES


def _warm_up(evaluator: Any, genomes: list[Any], trials: int, steps: int) -> None:
    """Execute a compiled evaluation once with a tiny step limit (first-run costs)."""
    from mbeann_jax.bridge.phenotype import transform
    from mbeann_jax.evaluation.types import EvalBatch

    pop = transform([g for _ in range(trials) for g in genomes])
    d = pop.n_inputs
    unit = np.zeros(d, np.float32), np.ones(d, np.float32)
    evaluator.evaluate(EvalBatch.of(pop, np.arange(pop.weights.shape[0]), unit), steps)


def _generations(ctx: _Context, evaluator: Any, trials: int) -> dict[str, Any]:
    """``repeats`` timed generations of K trials, summarised (with the load average)."""
    state = _state_with(ctx.config, ctx.genomes, trials, ctx.seed, ctx.n_in, ctx.n_out)
    load0 = _load()
    reps = []
    for _ in range(ctx.repeats):  # each from the state the previous one left (new reset seeds)
        rep, state = _timed_generation(state, ctx.genomes, evaluator)
        reps.append(rep)
    m = _summarise(reps, trials * len(ctx.genomes))
    m.update(load_average_before=load0, load_average_after=_load())
    return m


def _measure_mjx(
    ctx: _Context, entry: dict[str, Any], ev: Any, trials: Sequence[int], ceiling: bool
) -> None:
    """Ours on MJX for every K, and the bare ceiling of the same batch and executed steps."""
    import jax

    p, capacity = len(ctx.genomes), entry["genomes"]["capacity"]
    entry["mjx"] = {}
    entry.setdefault("physics", {})["mjx"] = physics_of(ev)  # the ceiling steps the same env
    jobs: list[tuple[str, int]] = [("mjx", k) for k in trials]
    if ceiling:
        jobs += [("ceiling", k) for k in trials]

    def one(job: tuple[str, int]) -> tuple[str, int, Any, float]:
        kind, k = job
        s0 = time.perf_counter()
        value = ev.compiled(capacity, k * p) if kind == "mjx" else compile_ceiling(ev.env, k * p)
        return kind, k, value, time.perf_counter() - s0

    t0 = time.perf_counter()
    ceilings: dict[int, Any] = {}
    own: dict[str, float] = {}
    with concurrent.futures.ThreadPoolExecutor(len(jobs)) as pool:
        for kind, k, value, secs in pool.map(one, jobs):
            own[f"{kind}[K={k}]"] = secs
            if kind == "ceiling":
                ceilings[k] = value
    entry["compile"] = {
        "wall_seconds_all_concurrent": time.perf_counter() - t0,
        "per_program_seconds": own,
        "note": "mjx[K] = the reset and the rollout of batch K x population",
    }
    _say(ctx.verbose, f"{ctx.task}: compiled {entry['compile']}")
    ctx.writer.flush()
    for k in trials:
        b = k * p
        _warm_up(ev, ctx.genomes, k, 1)
        m = _generations(ctx, ev, k)
        entry["mjx"][str(k)] = m
        best = m["best"]
        _say(
            ctx.verbose,
            f"{ctx.task} mjx K={k} B={b}: {m['genome_episodes_per_s']:.1f} genome-ep/s, "
            f"{m['env_steps_per_s']:.0f} env-steps/s, gen {m['generation_seconds']:.2f} s, "
            f"steps_run {best['steps_run']}, mean length {best['mean_length']:.1f}",
        )
        ctx.writer.flush()
        if not ceiling:
            continue
        fn, n_steps = ceilings[k], int(best["steps_run"])
        rng = np.random.default_rng(ctx.seed)
        tables = {}
        for policy in ctx.ceiling_policies:
            if policy == "zero":
                tables[policy] = np.zeros((ACTION_TABLE, b, ctx.n_out), np.float32)
            else:
                tables[policy] = rng.uniform(-1, 1, (ACTION_TABLE, b, ctx.n_out)).astype(np.float32)
        seeds = jax.device_put(np.arange(b, dtype=np.uint32))
        per_policy = {}
        for policy, table in tables.items():
            actions = jax.device_put(table)
            jax.block_until_ready(fn(seeds, actions, np.int32(1)))  # warm-up
            times = []
            for _ in range(ctx.repeats):
                s0 = time.perf_counter()
                jax.block_until_ready(fn(seeds, actions, np.int32(n_steps)))
                times.append(time.perf_counter() - s0)
            per_policy[policy] = {"seconds": min(times), "seconds_median": _median(times)}
        policy = min(per_policy, key=lambda q: per_policy[q]["seconds"])
        secs, ours = per_policy[policy]["seconds"], best["eval_seconds"]
        entry.setdefault("ceiling", {})[str(k)] = {
            "batch": b,
            "steps": n_steps,
            "executed_env_steps": b * n_steps,
            "policy": policy,
            "seconds": secs,
            "per_policy": per_policy,
            "executed_env_steps_per_s": _rate(b * n_steps, secs),
            "ours_rollout_seconds": ours,
            "fraction_of_ceiling": secs / ours if ours > 0 else math.nan,
            "load_average": _load(),
        }
        _say(
            ctx.verbose,
            f"{ctx.task} ceiling K={k}: {secs:.3f} s ({policy} actions; "
            + ", ".join(f"{q} {v['seconds']:.3f} s" for q, v in per_policy.items())
            + f") vs ours {ours:.3f} s -> "
            f"{100 * secs / ours:.1f}% of the ceiling",
        )
        ctx.writer.flush()


def _reference_row(
    processes: int, n: int, lengths: np.ndarray, times: list[float], steps: int
) -> dict[str, Any]:
    secs, env_steps = min(times), int(np.sum(lengths))
    return {
        "processes": processes,
        "genomes": n,
        "env_steps": env_steps,
        "seconds": secs,
        "seconds_median": _median(times),
        "env_steps_per_s": _rate(env_steps, secs),
        "seconds_per_genome_episode": secs / n,
        "mean_length": float(np.mean(lengths)),
        "mean_length_paper_limit": _paper_mean_length(lengths, steps),
        "load_average": _load(),
    }


def _measure_reference(
    ctx: _Context, entry: dict[str, Any], n_ref: int, processes: int, steps: int
) -> None:
    """The pyMBEANN way on an even subset of the genomes: one process, then a pool."""
    import gymnasium

    p = len(ctx.genomes)
    idx = np.unique(np.linspace(0, p - 1, min(n_ref, p)).round().astype(int))
    subset = [ctx.genomes[i] for i in idx]
    seeds = np.arange(len(subset), dtype=np.int64) + 1000 * ctx.seed
    mean, std = np.zeros(ctx.n_in), np.ones(ctx.n_in)  # the normalizer at generation 0
    options = dict(ctx.config.env_options)
    env = gymnasium.make(ctx.task, **options)
    entry.setdefault("physics", {})["reference"] = physics_of(env)  # the pool's workers alike
    reference_way.evaluate_serial(ctx.task, subset[:1], seeds[:1], 5, mean, std, env)
    t0 = time.perf_counter()
    _, lengths = reference_way.evaluate_serial(ctx.task, subset, seeds, steps, mean, std, env)
    serial = time.perf_counter() - t0
    env.close()
    ref = {"1p": _reference_row(1, len(subset), lengths, [serial], steps)}
    entry["reference"] = ref
    _say(ctx.verbose, f"{ctx.task} reference[1p]: {ref['1p']['env_steps_per_s']:.0f} env-steps/s")
    ctx.writer.flush()
    t0 = time.perf_counter()
    with reference_way.ReferencePool(ctx.task, processes, options) as pool:
        pool.warm_up()
        startup = time.perf_counter() - t0
        times = []
        for _ in range(ctx.repeats):
            s0 = time.perf_counter()
            _, lengths = pool.evaluate(subset, seeds, steps, mean, std)
            times.append(time.perf_counter() - s0)
        worker_cpu = getattr(pool, "last_cpu_seconds", None)
    row = _reference_row(processes, len(subset), lengths, times, steps)
    row["pool_startup_seconds"] = startup
    row["worker_cpu_seconds_last_repeat"] = worker_cpu
    ref[f"{processes}p"] = row
    _say(
        ctx.verbose, f"{ctx.task} reference[{processes}p]: {row['env_steps_per_s']:.0f} env-steps/s"
    )
    ctx.writer.flush()


def _measure_native(
    ctx: _Context, entry: dict[str, Any], native_trials: Sequence[int], cores: int
) -> None:
    """The native MuJoCo backend (every core), one generation of ``run_generation`` per K."""
    from mbeann_jax.evaluation.registry import make_evaluator

    nev = make_evaluator(ctx.config.eval_spec(backend="mujoco"))
    entry["native"] = {"threads": int(getattr(nev, "threads", cores)), "network": "numpy"}
    entry.setdefault("physics", {})["native"] = physics_of(nev)
    for k in native_trials:
        _warm_up(nev, ctx.genomes, k, 2)
        m = _generations(ctx, nev, k)
        entry["native"][str(k)] = m
        _say(
            ctx.verbose,
            f"{ctx.task} native K={k}: {m['env_steps_per_s']:.0f} env-steps/s, "
            f"gen {m['generation_seconds']:.2f} s",
        )
        ctx.writer.flush()


# ---------------------------------------------------------------------- the run


def run(
    tasks: Sequence[str] = TASKS,
    trials: Sequence[int] = (1, 10, 30),
    population: int | str = "paper",
    steps: int = PAPER_STEPS,
    algorithm: str = "split-mbeann",
    repeats: int = 2,
    grow_generations: int = 150,
    distinct_genomes: int | None = 100,
    mjx: bool = True,
    ceiling: bool = True,
    ceiling_policies: Sequence[str] = CEILING_POLICIES,
    solver_iterations: int | None = None,
    ls_iterations: int | None = None,
    reference: bool = True,
    reference_genomes: int | None = None,
    processes: int | None = None,
    native: bool = True,
    full_episodes: bool = False,
    native_trials: Sequence[int] | None = None,
    seed: int = 0,
    tag: str | None = None,
    out_dir: str | None = RESULTS,
    command: str | None = None,
    verbose: bool = True,
) -> dict[str, Any]:
    """Measure every way on every task; write JSON and markdown after each measurement.

    Args:
        tasks: task names (Gymnasium ids; ``"PointReach-v0"`` runs only the MJX parts).
        trials: the K values of the MJX measurement (batch K x population).
        population: individuals per trial, or ``"paper"`` for the paper's (200 / 500).
        steps: episode length limit (1000 in the paper).
        algorithm: preset algorithm (``presets.paper``).
        repeats: timed repeats per measurement (best and median reported).
        grow_generations: mutation rounds that grow the benchmark genomes.
        distinct_genomes: distinct grown genomes, tiled to the population (growing is host
            work unrelated to what is measured); None grows every individual.
        mjx: measure ours (MJX) and the ceiling.
        ceiling: measure the bare MJX ceiling.
        ceiling_policies: zero-cost policies timed for the ceiling (the fastest counts).
        solver_iterations: override of the solver iterations of MJX and the native backend
            (None: each way's default, MJX's 4 and the native backend's 100, Gymnasium's); the
            reference always runs ``gymnasium.make``'s model. What each way ran is recorded
            per task (``physics``).
        ls_iterations: override of the line-search iterations (None: MJX's 8, the native
            backend's 50).
        reference: measure the pyMBEANN way.
        reference_genomes: genomes of the reference subset; None for 2 x cores (at least 8).
        processes: reference pool workers; None for every core.
        native: measure the native MuJoCo backend.
        full_episodes: Hopper and Walker2d without early termination
            (``terminate_when_unhealthy=False`` for every way): measures the cost of 1000-step
            episodes directly (their returns are not the task's).
        native_trials: K values measured natively; None for the smallest of ``trials``.
        seed: seed of the genomes and the runs.
        tag: file tag (``throughput_<tag>``); None for the JAX platform (``cpu`` / ``gpu``).
        out_dir: results folder, or None to write nothing.
        command: the command line to record (``main`` passes the script's own).
        verbose: print progress and the table.

    Returns:
        The result dict (``machine``, ``settings``, ``tasks`` {task: measurements, with
        ``physics`` {way: ``machine_info.physics_of`` of what that way stepped}},
        ``projections``).
    """
    import jax

    from mbeann_jax import presets
    from mbeann_jax.bridge.phenotype import transform
    from mbeann_jax.envs.native import default_threads
    from mbeann_jax.evaluation.registry import make_evaluator

    trials = sorted({int(k) for k in trials})
    if not trials or trials[0] < 1:
        raise ValueError(f"trials must be positive integers, got {trials}")
    if int(steps) < 1 or int(repeats) < 1:
        raise ValueError(f"steps and repeats must be >= 1, got {steps} and {repeats}")
    if population != "paper" and (isinstance(population, str) or int(population) < 2):
        raise ValueError(f"population must be 'paper' or an integer >= 2, got {population!r}")
    ceiling_policies = tuple(ceiling_policies)
    bad = sorted(set(ceiling_policies) - set(CEILING_POLICIES))
    if bad or not ceiling_policies:
        raise ValueError(f"ceiling_policies must be among {CEILING_POLICIES}, got {bad or '()'}")
    physics: dict[str, Any] = {
        "solver_iterations": solver_iterations,
        "ls_iterations": ls_iterations,
    }
    cores = default_threads()
    processes = cores if processes is None else int(processes)
    n_ref = max(8, 2 * cores) if reference_genomes is None else int(reference_genomes)
    native_trials = (
        [trials[0]] if native_trials is None else sorted({int(k) for k in native_trials})
    )
    if tag is None:
        tag = jax.default_backend()
    json_path = md_path = None
    if out_dir is not None:
        json_path = os.path.join(out_dir, f"throughput_{tag}.json")
        md_path = os.path.join(out_dir, f"throughput_{tag}.md")

    result: dict[str, Any] = {
        "benchmark": "throughput",
        "command": command,
        "started": time.strftime("%Y-%m-%d %H:%M:%S %Z"),
        "machine": machine_info(),
        "settings": {
            "tasks": list(tasks),
            "trials": trials,
            "population": population,
            "steps": int(steps),
            "algorithm": algorithm,
            "repeats": int(repeats),
            "grow_generations": int(grow_generations),
            "distinct_genomes": distinct_genomes,
            "reference_genomes": n_ref,
            "processes": processes,
            "native_trials": native_trials,
            "seed": seed,
            "precision": {"mjx": "float32", "native": "float64", "reference": "float64"},
            "ceiling_policies": list(ceiling_policies),
            "ceiling_policy": "the fastest of zero actions and an open-loop table of "
            f"{ACTION_TABLE} uniform(-1, 1) actions per episode, cycled (those timed)",
            "solver_iterations": solver_iterations,
            "ls_iterations": ls_iterations,
            "full_episodes": bool(full_episodes),
            "physics": (
                "the tasks' defaults: MJX with envs' default 4 solver / 8 line-search "
                "iterations (parity-tested against 100 / 50), native MuJoCo and the reference "
                "with the XML's Newton 100 / 50"
            )
            if solver_iterations is None and ls_iterations is None
            else "CHANGED solver settings (not the paper's exact physics) for mjx and native; "
            "the reference keeps gymnasium.make's defaults",
        },
        "definitions": DEFINITIONS,
        "tasks": {},
    }
    writer = _Writer(result, json_path, md_path)
    writer.flush()

    for task in tasks:
        physics["env_options"] = (
            {"terminate_when_unhealthy": False} if full_episodes and task in TERMINATING else None
        )
        if population == "paper":
            config = presets.paper(task, algorithm, episode_steps=int(steps), **physics)
        else:
            config = presets.paper(
                task, algorithm, population=int(population), episode_steps=steps, **physics
            )
        p = config.population
        paper_cfg = presets.paper(task, algorithm)
        entry: dict[str, Any] = {
            "population": p,
            "paper_population": paper_cfg.population,
            "paper_generations": paper_cfg.generations,
            "reduced": bool(p != paper_cfg.population or int(steps) != PAPER_STEPS),
            "steps_limit": int(steps),
            "early_termination": task in TERMINATING and not config.env_options,
        }
        result["tasks"][task] = entry
        gym_task = task in TASKS

        # --- genomes
        t0 = time.perf_counter()
        # The lockstep batch (slots >= every batch of the sweep): the ceiling below executes
        # B x steps_run env steps, which is what lockstep executes; the episode queue is
        # measured against it in benchmarks/mixed_lengths.py.
        lockstep = config.eval_spec(backend="mjx", slots=max(trials) * p)
        probe = make_evaluator(lockstep) if mjx or not gym_task else None
        if probe is not None:
            n_in, n_out = probe.observation_size, probe.action_size
        else:
            from mbeann_jax.envs.tasks import task_spec

            spec = task_spec(task)
            n_in, n_out = spec.observation_size, spec.action_size
        n_distinct = p if distinct_genomes is None else max(1, min(p, int(distinct_genomes)))
        base = host_ops.grow_population(
            n_distinct, grow_generations, config.mutation_config(), seed, n_in, n_out
        )
        genomes = [base[i % n_distinct] for i in range(p)]
        capacity = transform(genomes).capacity
        entry["genomes"] = {
            "grow_seconds": time.perf_counter() - t0,
            "mean_hidden": float(np.mean([g.n_hidden for g in genomes])),
            "mean_links": float(np.mean([g.n_links for g in genomes])),
            "mean_operons": float(np.mean([g.n_operons for g in genomes])),
            "max_nodes": int(max(g.n_nodes for g in genomes)),
            "capacity": int(capacity),
            "distinct": n_distinct,
        }
        _say(verbose, f"{task}: {p} genomes grown, {entry['genomes']}")
        writer.flush()

        ctx = _Context(
            task, config, genomes, n_in, n_out, seed, repeats, writer, verbose, ceiling_policies
        )
        if mjx:
            _measure_mjx(ctx, entry, probe, trials, ceiling)
        if reference and gym_task:
            _measure_reference(ctx, entry, n_ref, processes, int(steps))
        if native and gym_task:
            _measure_native(ctx, entry, native_trials, cores)
        entry["projections"] = project(entry, task)
        writer.flush()

    result["finished"] = time.strftime("%Y-%m-%d %H:%M:%S %Z")
    writer.flush()
    if verbose:
        print(markdown(result), flush=True)
    return result


# ---------------------------------------------------------------------- projections

DEFINITIONS = {
    "genome_episodes_per_s": "episodes (one per genome) / (rollout + host<->device transfer s)",
    "env_steps_per_s": "env steps the episodes took (ended at termination or the step limit) "
    "/ the same seconds",
    "executed_env_steps": "MJX only: B x steps_run, every lane stepped until the early-exit "
    "loop stops (the longest episode, rounded up to a 50-step chunk)",
    "fraction_of_ceiling": "ceiling seconds / our rollout seconds for the same B and the same "
    "B x steps_run executed env steps (reset included, transfers excluded, in both); the "
    "ceiling is the faster of two zero-cost policies (zero actions, a cycled random table): "
    "the solver's work depends on the actions",
    "generation_seconds": "measured wall time of evolution.run_generation: normalizer and seeds, "
    "transform, evaluation, selection and mutation of the next generation",
    "reference_generation_seconds": "extrapolated: (seconds per env step of the reference "
    "subset) x (env steps of the full batch), host-side mutation cost of pyMBEANN not included",
    "projection_measured": "paper experiment with the episode lengths measured here",
    "projection_full": "paper experiment with every episode 1000 steps (upper bound); MJX from "
    "its cost per executed step; the reference and native from their cost per env step of the "
    "benchmark's short episodes, which includes per-episode reset costs and so overstates "
    "theirs (--full-episodes measures 1000-step episodes directly)",
}


def project(entry: dict[str, Any], task: str) -> dict[str, Any]:
    """Projected seconds per generation and total hours of the paper's experiment, per way.

    The paper's batch is ``30 x paper_population`` genomes of 1000-step episodes. Evaluation
    cost is scaled linearly in genomes and in steps (per executed step for MJX, whose batch
    runs until its longest episode ends; per env step taken for the others), host cost
    linearly in genomes. Episodes that reached a reduced step limit are assumed to run on to
    1000 steps. Anything not measured at the paper's size is marked ``scaled``.

    Args:
        entry: one task's measurements (as :func:`run` stores them).
        task: the task name.

    Returns:
        ``{"experiment": str, way: {scenario: {seconds_per_generation, hours, scaled,
        mean_length}}, "speedups": {...}}``.
    """
    p_paper, gens = entry["paper_population"], entry["paper_generations"]
    limit = int(entry["steps_limit"])
    genomes_paper = PAPER_TRIALS * p_paper
    runs = PAPER_ALGORITHMS * gens
    scenarios = ["measured", "full"] if entry.get("early_termination") else ["measured"]
    out: dict[str, Any] = {
        "experiment": f"{PAPER_ALGORITHMS} algorithms x {PAPER_TRIALS} trials x {gens} "
        f"generations x {p_paper} individuals x {PAPER_STEPS}-step episodes",
    }
    batch_mean: float | None = None
    mjx = entry.get("mjx") or {}
    if mjx:
        kmax = max(int(k) for k in mjx)
        m = mjx[str(kmax)]
        b, best = m["batch"], m["best"]
        run_steps = max(1, int(best["steps_run"]))
        hit_limit = max(r["max_length"] for r in m["all"]) >= limit
        eval_s = best["generation_seconds"] - best["host_seconds"]
        host = m["host_seconds"] / b * genomes_paper
        batch_mean = m["mean_length_paper_limit_all_repeats"]
        res = {}
        for sc in scenarios:
            # cost per executed step x the steps executed: the longest batch of the repeats
            # ("measured"; all of 1000 if an episode reached the limit) or 1000 ("full")
            steps_exec = m.get("steps_run_max", run_steps)
            if sc == "full" or hit_limit:
                steps_exec = PAPER_STEPS
            factor = steps_exec / run_steps
            sec = eval_s / b * genomes_paper * factor + host
            length = batch_mean if sc == "measured" else PAPER_STEPS
            res[sc] = _proj(sec, runs, b != genomes_paper or factor != 1.0, length)
        out[f"mjx[K={kmax}]"] = res
    for name, r in (entry.get("reference") or {}).items():
        per_step = r["seconds"] / max(1, r["env_steps"])
        mean_len = r["mean_length_paper_limit"] if batch_mean is None else batch_mean
        res = {}
        for sc in scenarios:
            length = mean_len if sc == "measured" else PAPER_STEPS
            res[sc] = _proj(per_step * genomes_paper * length, runs, True, length)
        out[f"reference[{name}]"] = res
    nat = {k: v for k, v in (entry.get("native") or {}).items() if k.isdigit()}
    if nat:
        kmax = max(int(k) for k in nat)
        m = nat[str(kmax)]
        b, best = m["batch"], m["best"]
        per_step = (m["generation_seconds"] - m["host_seconds"]) / max(1, best["env_steps"])
        host = m["host_seconds"] / b * genomes_paper
        mean_len = best["mean_length_paper_limit"]
        res = {}
        for sc in scenarios:
            length = mean_len if sc == "measured" else PAPER_STEPS
            sec = per_step * genomes_paper * length + host
            scaled = b != genomes_paper or length != best["mean_length"]
            res[sc] = _proj(sec, runs, scaled, length)
        out[f"native[K={kmax}]"] = res
    speed: dict[str, float] = {}
    ours = [k for k in out if k.startswith("mjx")]
    if ours:
        for k, v in out.items():
            if k.startswith(("reference", "native")):
                for sc in scenarios:
                    mine = out[ours[0]][sc]["seconds_per_generation"]
                    speed[f"{ours[0]} vs {k} ({sc})"] = v[sc]["seconds_per_generation"] / mine
    out["speedups"] = speed
    return out


def _proj(sec: float, runs: int, scaled: bool, mean_length: float) -> dict[str, Any]:
    return {
        "seconds_per_generation": sec,
        "hours": sec * runs / 3600.0,
        "scaled": bool(scaled),
        "mean_length": mean_length,
    }


# ---------------------------------------------------------------------- markdown


def _f(x: Any, fmt: str = ".0f") -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    return format(x, fmt)


def _physics_lines(physics: dict[str, dict[str, Any]]) -> list[str]:
    """One line naming what each way stepped (physics, solver settings, precision), or none."""
    if not physics:
        return []
    ways = "; ".join(
        f"{way} {p.get('physics')} {p.get('solver_iterations')}/{p.get('ls_iterations')} "
        f"{p.get('precision')}"
        for way, p in physics.items()
    )
    return [f"physics (solver / line-search iterations, precision): {ways}", ""]


def markdown(result: dict[str, Any]) -> str:
    """The result as markdown tables (machine, per-K throughput, projections).

    Args:
        result: the dict :func:`run` returns.

    Returns:
        Markdown text.
    """
    mach, st = result["machine"], result["settings"]
    lines = [
        f"# Throughput ({mach.get('device_kind')}, {mach.get('cpu')}, {mach.get('cores')} cores)",
        "",
        f"- command: `{result.get('command')}`",
        f"- started {result.get('started')}, finished {result.get('finished', '(running)')}",
        f"- device {mach.get('device')} ({mach.get('device_kind')}), JAX {mach.get('jax')} "
        f"({mach.get('jax_backend')}), mujoco {mach.get('mujoco')}, mujoco-mjx "
        f"{mach.get('mujoco_mjx')}, brax {mach.get('brax')}, gymnasium {mach.get('gymnasium')}, "
        f"numpy {mach.get('numpy')}, Python {mach.get('python')}, matmul precision "
        f"{mach.get('matmul_precision')}",
        f"- load average at start {mach.get('load_average_1_5_15min')}",
        f"- settings: algorithm {st['algorithm']}, trials {st['trials']}, population "
        f"{st['population']}, steps {st['steps']}, repeats {st['repeats']} (best shown), genomes "
        f"grown {st['grow_generations']} generations, reference subset "
        f"{st['reference_genomes']} genomes, pool {st['processes']} processes",
        f"- physics: {st.get('physics')}; solver iterations {st.get('solver_iterations')}, "
        f"line search {st.get('ls_iterations')} (None = each way's default; what each way ran "
        "is named per task)",
        "",
        "Definitions: " + "; ".join(f"**{k}**: {v}" for k, v in result["definitions"].items()),
        "",
    ]
    for task, e in result["tasks"].items():
        g = e.get("genomes", {})
        lines += [
            f"## {task}"
            + (" (REDUCED size)" if e.get("reduced") else "")
            + (
                " (FULL 1000-step episodes: no early termination)"
                if st.get("full_episodes") and task in TERMINATING
                else ""
            ),
            "",
            f"population {e['population']} (paper {e['paper_population']}); genomes: "
            f"{_f(g.get('mean_hidden'), '.1f')} hidden, {_f(g.get('mean_links'), '.0f')} links, "
            f"{_f(g.get('mean_operons'), '.1f')} operons on average, capacity {g.get('capacity')}",
            "",
            *_physics_lines(e.get("physics") or {}),
            "| way | K | genomes | genome-episodes/s | env-steps/s | mean length | steps run | "
            "executed env-steps/s | % of ceiling | s / generation | load |",
            "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
        ]
        for k, m in (e.get("mjx") or {}).items():
            c = (e.get("ceiling") or {}).get(k, {})
            lines.append(
                f"| mbeann_jax mjx | {k} | {m['batch']} | {_f(m['genome_episodes_per_s'], '.1f')} "
                f"| {_f(m['env_steps_per_s'])} | {_f(m['best']['mean_length'], '.1f')} | "
                f"{m['best']['steps_run']} | {_f(m.get('executed_env_steps_per_s'))} | "
                f"{_f(100 * c['fraction_of_ceiling'], '.1f') if c else '-'} | "
                f"{_f(m['generation_seconds'], '.2f')} (measured) | {m['load_average_after']} |"
            )
            if c:
                lines.append(
                    f"| bare MJX ceiling ({c.get('policy', 'random')} actions) | {k} | "
                    f"{c['batch']} | - | - | - | {c['steps']} | "
                    f"{_f(c['executed_env_steps_per_s'])} | 100 | - | {c['load_average']} |"
                )
        for name, r in (e.get("reference") or {}).items():
            lines.append(
                f"| reference [{name}] | - | {r['genomes']} (subset) | "
                f"{_f(1 / r['seconds_per_genome_episode'], '.1f')} | {_f(r['env_steps_per_s'])} "
                f"| {_f(r['mean_length'], '.1f')} | - | - | - | extrapolated below | "
                f"{r['load_average']} |"
            )
        nat = e.get("native") or {}
        for k, m in nat.items():
            if not k.isdigit():
                continue
            lines.append(
                f"| native mujoco [{nat['threads']}t] | {k} | {m['batch']} | "
                f"{_f(m['genome_episodes_per_s'], '.1f')} | {_f(m['env_steps_per_s'])} | "
                f"{_f(m['best']['mean_length'], '.1f')} | - | - | - | "
                f"{_f(m['generation_seconds'], '.2f')} (measured) | {m['load_average_after']} |"
            )
        comp = e.get("compile")
        if comp:
            lines += [
                "",
                f"Compile (ahead of time, all programs of the task concurrently): "
                f"{comp['wall_seconds_all_concurrent']:.1f} s wall.",
            ]
        pr = e.get("projections")
        if pr:
            lines += [
                "",
                f"Projection of the paper's experiment ({pr['experiment']}):",
                "",
                "| way | scenario | s / generation (30 trials) | hours | scaled | mean length |",
                "| --- | --- | --- | --- | --- | --- |",
            ]
            for way, v in pr.items():
                if way in ("experiment", "speedups"):
                    continue
                for sc, x in v.items():
                    lines.append(
                        f"| {way} | {sc} | {_f(x['seconds_per_generation'], '.1f')} | "
                        f"{_f(x['hours'], '.2f')} | {'yes' if x['scaled'] else 'no'} | "
                        f"{_f(x.get('mean_length'), '.0f')} |"
                    )
            if pr.get("speedups"):
                lines += [""] + [f"- {k}: **{v:.2f}x**" for k, v in pr["speedups"].items()]
        lines.append("")
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------- CLI


def _ints(text: str) -> list[int]:
    try:
        return [int(x) for x in text.replace(" ", "").split(",") if x]
    except ValueError as e:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from e


def main(argv: Sequence[str] | None = None) -> None:
    """Command-line entry point (see the module docstring)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--tasks", nargs="+", default=list(TASKS), help="names, space/comma separated"
    )
    parser.add_argument("--trials", type=_ints, default=[1, 10, 30])
    parser.add_argument("--population", default="paper", help="'paper' or an integer")
    parser.add_argument("--steps", type=int, default=PAPER_STEPS)
    parser.add_argument("--algorithm", default="split-mbeann")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--grow-generations", type=int, default=150)
    parser.add_argument("--distinct-genomes", type=int, default=100)
    parser.add_argument("--skip-mjx", action="store_true")
    parser.add_argument("--skip-ceiling", action="store_true")
    parser.add_argument("--ceiling-policies", default="zero,random", help="zero and/or random")
    parser.add_argument("--solver-iterations", type=int, default=None)
    parser.add_argument("--ls-iterations", type=int, default=None)
    parser.add_argument("--skip-reference", action="store_true")
    parser.add_argument("--reference-genomes", type=int, default=None)
    parser.add_argument("--processes", type=int, default=None)
    parser.add_argument("--skip-native", action="store_true")
    parser.add_argument("--full-episodes", action="store_true")
    parser.add_argument("--native-trials", type=_ints, default=None)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--tag", default=None, help="results file tag (default: cpu / gpu)")
    parser.add_argument("--out-dir", default=RESULTS)
    args = parser.parse_args(argv)
    tasks = [t for arg in args.tasks for t in arg.split(",") if t]
    population: int | str = args.population if args.population == "paper" else int(args.population)
    argv_list = sys.argv[1:] if argv is None else list(argv)
    command = "python benchmarks/throughput.py " + " ".join(shlex.quote(a) for a in argv_list)
    run(
        tasks=tasks,
        trials=args.trials,
        population=population,
        steps=args.steps,
        algorithm=args.algorithm,
        repeats=args.repeats,
        grow_generations=args.grow_generations,
        distinct_genomes=args.distinct_genomes,
        mjx=not args.skip_mjx,
        ceiling=not args.skip_ceiling,
        ceiling_policies=[q for q in args.ceiling_policies.split(",") if q],
        solver_iterations=args.solver_iterations,
        ls_iterations=args.ls_iterations,
        reference=not args.skip_reference,
        reference_genomes=args.reference_genomes,
        processes=args.processes,
        native=not args.skip_native,
        full_episodes=args.full_episodes,
        native_trials=args.native_trials,
        seed=args.seed,
        tag=args.tag,
        out_dir=args.out_dir,
        command=command,
    )


if __name__ == "__main__":
    main()
