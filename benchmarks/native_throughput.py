"""Env-steps/s of the native MuJoCo evaluator vs the pyMBEANN way vs MJX, on the CPU.

For each task one population of grown genomes and one set of reset seeds is evaluated, one
episode per genome, by ``native[<threads>t]`` (``NativeEvaluator``, ``backend="mujoco"``, on
one thread and on all cores), ``reference[1p]`` / ``reference[<n>p]`` (the pyMBEANN way of
``benchmarks/reference_way.py``, in this process and over a ``multiprocessing.Pool``, pool
start-up apart) and ``mjx[B]`` (the MJX evaluator on the CPU at a small batch, compile
excluded). Throughput is the env steps taken over the wall time of the call, and per
CPU-second (this process's threads and the pool workers); the methods are timed round-robin
``repeats`` times, each one's best kept, with the load average recorded. Results go to a table
on stdout and to ``benchmarks/results/native_throughput_cpu.json``; every row names the
physics it stepped (``machine_info.physics_of``).

Run: ``python benchmarks/native_throughput.py [--population 64] [--max-steps 1000]``.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import json
import os
import platform
import sys
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import reference_way  # noqa: E402
from machine_info import cpu_model, physics_of  # noqa: E402

RESULTS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results")
TASKS: tuple[str, ...] = ("HalfCheetah-v5", "Hopper-v5", "Walker2d-v5")


def grown_population(
    task: str, size: int, seed: int = 0, rounds: int = 6, step_size: float = 0.02
) -> list[Any]:
    """Genomes of a task grown by strong topology mutations (sizes differ from genome to genome).

    Genome ``i`` gets ``i % (rounds + 1)`` rounds of parameter, add-node and add-link mutation
    (p_node 0.5, p_link 0.9) from the paper's initial genome (weights N(0, 0.01)). The small
    parameter step keeps the weights of an early generation, so Hopper and Walker2d episodes
    last about 100-200 steps rather than falling at once.

    Args:
        task: the Gymnasium id.
        size: number of genomes.
        seed: generator seed.
        rounds: most mutation rounds.
        step_size: parameter mutation step.

    Returns:
        The genomes.
    """
    from mbeann_jax.envs.tasks import task_spec
    from mbeann_jax.genomes.genome import Genome
    from mbeann_jax.genomes.mutation import MutationConfig, mutate

    spec = task_spec(task)
    rng = np.random.default_rng(seed)
    config = MutationConfig(p_param=1.0, step_size=step_size, p_node=0.5, p_link=0.9)
    out = []
    for i in range(size):
        g = Genome.initial(spec.observation_size, spec.action_size, rng)
        for _ in range(i % (rounds + 1)):
            g = mutate(g, config, rng)
        out.append(g)
    return out


def _best(repeats: int, fn: Any, *args: Any) -> tuple[float, Any]:
    best, out = float("inf"), None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn(*args)
        best = min(best, time.perf_counter() - t0)
    return best, out


def _native_steps(ev: Any, batch: Any, max_steps: int) -> int:
    return ev.evaluate(batch, max_steps).env_steps


def _pool_evaluate(pool: Any, genomes: Any, seeds: Any, max_steps: int, *_: Any) -> Any:
    out = pool.evaluate(genomes, seeds, max_steps)
    _POOL_CPU.append(pool.last_cpu_seconds)
    return out


_POOL_CPU: list[float] = []  # worker CPU seconds of the pool calls (not in this process's)


def _reference_steps(
    fn: Any, first: Any, genomes: Any, seeds: Any, max_steps: int, env: Any
) -> int:
    if env is None:
        _, lengths = fn(first, genomes, seeds, max_steps)
    else:
        _, lengths = fn(first, genomes, seeds, max_steps, None, None, env)
    return int(lengths.sum())


def network_step_micro(pop: Any, steps: int = 200, repeats: int = 3) -> dict[str, float]:
    """Microseconds per batched host network step (input normalization included), no physics.

    Times ``phenotype.HostNetwork`` (the native evaluator's network) on the whole population.

    Args:
        pop: a compiled population.
        steps: network steps per timing.
        repeats: timings (the best is kept).

    Returns:
        ``{"host": us}``.
    """
    from mbeann_jax.bridge.phenotype import HostNetwork, network_inputs

    net = HostNetwork(pop)
    b, d = net.batch_size, net.n_inputs
    obs = np.random.default_rng(0).normal(size=(b, d))
    mean, std = np.zeros((b, d)), np.ones((b, d))
    values = net.initial_values()
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(steps):
            values, _ = net.step(values, network_inputs(obs, mean, std, 5.0))
        best = min(best, time.perf_counter() - t0)
    return {"host": best / steps * 1e6}


def _machine() -> dict[str, Any]:
    import gymnasium
    import jax
    import mujoco

    cpu = cpu_model()
    return {
        "cpu": cpu,
        "cores": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "platform": platform.platform(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "mujoco": mujoco.__version__,
        "gymnasium": gymnasium.__version__,
        "jax": jax.__version__,
        "jax_backend": jax.default_backend(),
        "load_average_1_5_15min": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
    }


def run(
    tasks: Sequence[str] = TASKS,
    population: int = 64,
    max_steps: int = 1000,
    threads: Sequence[int] | None = None,
    reference: bool = True,
    processes: int | None = None,
    mjx_batch: int = 16,
    mjx_steps: int = 100,
    repeats: int = 3,
    network_micro: bool = True,
    seed: int = 0,
    out: str | None = os.path.join(RESULTS, "native_throughput_cpu.json"),
    verbose: bool = True,
) -> dict[str, Any]:
    """Measure env-steps/s of every method on every task.

    Args:
        tasks: Gymnasium ids.
        population: genomes (episodes) per evaluation.
        max_steps: episode length limit.
        threads: thread counts of the native evaluator; None for (1, all cores).
        reference: whether to time the pyMBEANN way (serial and pool).
        processes: pool workers of the reference; None for all cores.
        mjx_batch: episodes of the MJX measurement; 0 skips MJX.
        mjx_steps: episode length limit of the MJX measurement.
        repeats: timed repeats per method (the best is kept).
        network_micro: also time the host network step alone (``network_step_micro``).
        seed: seed of the genomes and reset seeds.
        out: JSON path to write, or None.
        verbose: print the table.

    Returns:
        ``{"machine", "settings", "rows": [{task, method, env_steps, seconds, steps_per_s}],
        "speedups": {task: {...}}}``.
    """
    from mbeann_jax.bridge.phenotype import transform
    from mbeann_jax.envs.native import default_threads
    from mbeann_jax.evaluation.native import NativeEvaluator
    from mbeann_jax.evaluation.types import EvalBatch

    load_at_start = list(os.getloadavg()) if hasattr(os, "getloadavg") else None
    cores = default_threads()
    threads = tuple(sorted({1, cores})) if threads is None else tuple(threads)
    processes = cores if processes is None else int(processes)
    rows: list[dict[str, Any]] = []
    speedups: dict[str, dict[str, float]] = {}
    micro: dict[str, dict[str, float]] = {}

    def add(
        task: str, method: str, steps: int, seconds: float, cpu_seconds: float, **extra: Any
    ) -> float:
        rate = steps / seconds if seconds > 0 else float("nan")
        per_cpu = steps / cpu_seconds if cpu_seconds > 0 else float("nan")
        rows.append(
            {
                "task": task,
                "method": method,
                "env_steps": int(steps),
                "seconds": seconds,
                "steps_per_s": rate,
                "cpu_seconds": cpu_seconds,
                "steps_per_cpu_s": per_cpu,
                **extra,
            }
        )
        if verbose:
            print(
                f"{task:15s} {method:22s} {steps:8d} steps {seconds:8.3f} s {rate:9.0f} /s"
                f"   {per_cpu:9.0f} /cpu-s"
            )
        return rate

    for task in tasks:
        genomes = grown_population(task, population, seed)
        pop = transform(genomes)
        seeds = np.arange(population, dtype=np.int64) + 1000 * seed
        record = np.zeros(population, bool)
        record[::10] = True
        # Every method as a callable returning its env-step count; timed round-robin, so that
        # a change of the machine's load hits every method alike; the best time is kept.
        methods: dict[str, Any] = {}
        extra: dict[str, dict[str, Any]] = {}
        for n_threads in threads:
            ev = NativeEvaluator(task, threads=n_threads, obs_clip=None)
            batch = EvalBatch.of(pop, seeds, record_mask=record)
            ev.evaluate(batch, min(max_steps, 5))  # warm up
            name = f"native[{n_threads}t]"
            methods[name] = functools.partial(_native_steps, ev, batch, max_steps)
            extra[name] = {"capacity": int(pop.capacity), **physics_of(ev)}
        stack = contextlib.ExitStack()
        if reference:
            import gymnasium

            env = gymnasium.make(task)
            stack.callback(env.close)
            reference_physics = physics_of(env)  # the pool's workers run the same gymnasium.make
            extra["reference[1p]"] = dict(reference_physics)
            methods["reference[1p]"] = functools.partial(
                _reference_steps,
                reference_way.evaluate_serial,
                task,
                genomes,
                seeds,
                max_steps,
                env,
            )
            t0 = time.perf_counter()
            pool = stack.enter_context(reference_way.ReferencePool(task, processes))
            pool.warm_up()
            name = f"reference[{processes}p]"
            methods[name] = functools.partial(
                _reference_steps, _pool_evaluate, pool, genomes, seeds, max_steps, None
            )
            extra[name] = {"pool_startup_seconds": time.perf_counter() - t0, **reference_physics}
        best = {name: (float("inf"), 0, float("inf")) for name in methods}
        with stack:
            for _ in range(repeats):
                for name, fn in methods.items():
                    _POOL_CPU.clear()
                    c0, t0 = time.process_time(), time.perf_counter()
                    steps = fn()
                    seconds = time.perf_counter() - t0
                    cpu = time.process_time() - c0 + sum(_POOL_CPU)
                    if seconds < best[name][0]:
                        best[name] = (seconds, steps, best[name][2])
                    best[name] = (best[name][0], steps, min(best[name][2], cpu))
        rates: dict[str, float] = {}
        for name, (seconds, steps, cpu) in best.items():
            rates[name] = add(task, name, steps, seconds, cpu_seconds=cpu, **extra.get(name, {}))
        if network_micro:
            micro[task] = network_step_micro(pop)
            if verbose:
                print(
                    f"  network step only (B={population}, N={pop.capacity}): "
                    + ", ".join(f"{k} {v:.0f} us" for k, v in micro[task].items())
                )
        if mjx_batch > 0:
            rates[f"mjx[{mjx_batch}]"] = _mjx(task, genomes[:mjx_batch], mjx_steps, repeats, add)
        best_native = max((v for k, v in rates.items() if k.startswith("native")), default=0.0)
        per_cpu = {r["method"]: r["steps_per_cpu_s"] for r in rows if r["task"] == task}
        best_native_cpu = max(v for k, v in per_cpu.items() if k.startswith("native"))
        ratio = {}
        for k, v in rates.items():
            if not k.startswith("native") and v > 0:
                ratio[f"best_native/{k}"] = best_native / v
                ratio[f"per_cpu_s:best_native/{k}"] = best_native_cpu / per_cpu[k]
        speedups[task] = ratio
        if verbose:
            print("  " + ", ".join(f"{k} = {v:.2f}x" for k, v in ratio.items()))

    result = {
        "benchmark": "native_throughput",
        "machine": {**_machine(), "load_average_at_start": load_at_start},
        "settings": {
            "population": population,
            "max_steps": max_steps,
            "threads": list(threads),
            "processes": processes,
            "mjx_batch": mjx_batch,
            "mjx_steps": mjx_steps,
            "repeats": repeats,
            "seed": seed,
            "precision": {"native": "float64", "reference": "float64", "mjx": "float32"},
            "normalization": "none (raw observations)",
        },
        "rows": rows,
        "speedups": speedups,
        "network_step_us": micro,
    }
    if out is not None:
        os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
        with open(out, "w") as f:
            json.dump(result, f, indent=2)
    return result


def _mjx(task: str, genomes: list[Any], max_steps: int, repeats: int, add: Any) -> float:
    """Time the engine's MJX evaluator on the CPU (compile excluded)."""
    import jax

    from mbeann_jax.bridge.phenotype import transform
    from mbeann_jax.evaluation.registry import make_evaluator
    from mbeann_jax.evaluation.types import EvalBatch
    from mbeann_jax.settings.config import Config

    b = len(genomes)
    config = Config(
        task=task,
        algorithm="mbeann",
        population=max(b, 2),
        generations=1,
        tournament_size=1,
        normalize=False,
        backend="mjx",
    )
    ev = make_evaluator(config.eval_spec(backend="mjx"))
    pop = transform(genomes)
    unit = np.zeros(pop.n_inputs), np.ones(pop.n_inputs)
    args = (EvalBatch.of(pop, np.arange(b), unit), max_steps)
    t0 = time.perf_counter()
    first = ev.evaluate(*args)
    compile_seconds = first.compile_seconds or (time.perf_counter() - t0)
    c0 = time.process_time()
    seconds, res = _best(repeats, ev.evaluate, *args)
    cpu = (time.process_time() - c0) / repeats
    return add(
        task,
        f"mjx[{b}]",
        res.env_steps,
        seconds,
        cpu,
        compile_seconds=compile_seconds,
        device=str(jax.devices()[0]),
        **physics_of(ev),
    )


def main(argv: Sequence[str] | None = None) -> None:
    """Command-line entry point (see the module docstring)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=list(TASKS))
    parser.add_argument("--population", type=int, default=64)
    parser.add_argument("--max-steps", type=int, default=1000)
    parser.add_argument("--mjx-batch", type=int, default=16)
    parser.add_argument("--mjx-steps", type=int, default=100)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--no-reference", action="store_true")
    parser.add_argument("--out", default=os.path.join(RESULTS, "native_throughput_cpu.json"))
    args = parser.parse_args(argv)
    run(
        tasks=args.tasks,
        population=args.population,
        max_steps=args.max_steps,
        reference=not args.no_reference,
        mjx_batch=args.mjx_batch,
        mjx_steps=args.mjx_steps,
        repeats=args.repeats,
        out=args.out,
    )


if __name__ == "__main__":
    main()
