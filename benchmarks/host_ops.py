"""Host-side cost per generation: mutating genomes and compiling them into a Population.

Genomes are grown by ``generations`` rounds of the paper's mutations to the sizes of the paper's
runs and tiled to each measured population size; then ``mutate_population`` (all with topology
mutations, and with SPLIT-MBEANN's half mask), ``transform`` and ``jax.device_put`` of the
compiled population are timed on one core, several repeats (median and best), in wall-clock and
process CPU time (the better measure on a loaded machine; the load average is recorded). No
environment is stepped: the record's physics fields (``machine_info.NO_PHYSICS``) are null.

Usage::

    python benchmarks/host_ops.py            # 200 and 6000 genomes, writes results/host_ops.json
"""

from __future__ import annotations

import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import jax
import numpy as np

from mbeann_jax.bridge.phenotype import transform
from mbeann_jax.genomes.genome import Genome
from mbeann_jax.genomes.mutation import MutationConfig, mutate_population

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from machine_info import NO_PHYSICS, cpu_model  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results" / "host_ops.json"


def grow_population(
    size: int, generations: int, config: MutationConfig, seed: int, n_inputs: int, n_outputs: int
) -> list[Genome]:
    """``size`` genomes grown from the initial genome by ``generations`` rounds of mutation.

    Args:
      size: number of genomes.
      generations: mutation rounds.
      config: the mutation rules.
      seed: generator seed.
      n_inputs: inputs per genome.
      n_outputs: outputs per genome.

    Returns:
      The grown genomes.
    """
    rng = np.random.default_rng(seed)
    pop = [Genome.initial(n_inputs, n_outputs, rng) for _ in range(size)]
    for _ in range(generations):
        pop = mutate_population(pop, config, rng)
    return pop


def _timed(fn, repeats: int) -> tuple[list[float], list[float], Any]:
    wall, cpu, out = [], [], None
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return wall, cpu, out


def run(
    population_sizes: tuple[int, ...] = (200, 6000),
    generations: int = 150,
    repeats: int = 5,
    base_size: int = 200,
    seed: int = 0,
    n_inputs: int = 17,
    n_outputs: int = 6,
    out: str | os.PathLike | None = RESULTS,
    verbose: bool = True,
) -> dict[str, Any]:
    """Measure mutation and compile throughput; print a table and write JSON.

    Args:
      population_sizes: numbers of genomes per measured generation.
      generations: growth rounds before measuring (150 gives ~15 hidden nodes, ~230 links).
      repeats: timed repeats per measurement (median and min reported).
      base_size: number of distinct grown genomes (tiled to each population size).
      seed: generator seed.
      n_inputs: inputs (17 = HalfCheetah).
      n_outputs: outputs (6 = HalfCheetah).
      out: JSON path, or None to write nothing.
      verbose: print the table.

    Returns:
      A dict with ``machine``, ``genomes`` (sizes) and ``rows`` (one per population size).
    """
    config = MutationConfig()
    base = grow_population(
        min(base_size, max(population_sizes)), generations, config, seed, n_inputs, n_outputs
    )
    sizes = {
        "generations_grown": generations,
        "mean_hidden": float(np.mean([g.n_hidden for g in base])),
        "mean_links": float(np.mean([g.n_links for g in base])),
        "mean_operons": float(np.mean([g.n_operons for g in base])),
        "max_nodes": int(max(g.n_nodes for g in base)),
    }
    rows = []
    rng = np.random.default_rng(seed + 1)
    for size in population_sizes:
        parents = [base[i % len(base)] for i in range(size)]
        split = np.arange(size) < size // 2
        wall_m, cpu_m, children = _timed(
            lambda p=parents: mutate_population(p, config, rng, True), repeats
        )
        wall_s, _, _ = _timed(
            lambda p=parents, m=split: mutate_population(p, config, rng, m), repeats
        )
        wall_c, cpu_c, pop = _timed(lambda c=children: transform(c), repeats)
        wall_d, _, _ = _timed(lambda p=pop: jax.block_until_ready(jax.device_put(p)), repeats)
        m, c = statistics.median(wall_m), statistics.median(wall_c)
        rows.append(
            {
                "population": size,
                "capacity": pop.capacity,
                "mutate_s": m,
                "mutate_s_min": min(wall_m),
                "mutate_cpu_s": statistics.median(cpu_m),
                "mutate_per_s": size / m,
                "mutate_us_per_genome": 1e6 * m / size,
                "mutate_split_s": statistics.median(wall_s),
                "compile_s": c,
                "compile_s_min": min(wall_c),
                "compile_cpu_s": statistics.median(cpu_c),
                "compile_s_per_genome": c / size,
                "device_put_s": statistics.median(wall_d),
                "total_s": m + c,
            }
        )
    result = {
        "benchmark": "host_ops",
        "machine": {
            "cpu": cpu_model(),
            "cores": os.cpu_count(),
            "load_average": list(os.getloadavg()),
            "python": sys.version.split()[0],
            "numpy": np.__version__,
            "jax": jax.__version__,
            "jax_device": str(jax.devices()[0]),
            "platform": platform.platform(),
        },
        **NO_PHYSICS,
        "genomes": sizes,
        "repeats": repeats,
        "rows": rows,
    }
    if verbose:
        print(
            f"genomes after {generations} generations: {sizes['mean_hidden']:.1f} hidden, "
            f"{sizes['mean_links']:.0f} links, {sizes['mean_operons']:.1f} operons (mean), "
            f"max {sizes['max_nodes']} nodes; load average {os.getloadavg()[0]:.2f}"
        )
        head = (
            f"{'P':>6} {'N':>4} {'mutate s':>9} {'cpu s':>7} {'us/genome':>9} {'split s':>8} "
            f"{'compile s':>9} {'cpu s':>7} {'us/genome':>9} {'put s':>7} {'total s':>8}"
        )
        print(head)
        print("-" * len(head))
        for r in rows:
            print(
                f"{r['population']:>6} {r['capacity']:>4} {r['mutate_s']:>9.3f} "
                f"{r['mutate_cpu_s']:>7.3f} {r['mutate_us_per_genome']:>9.1f} "
                f"{r['mutate_split_s']:>8.3f} {r['compile_s']:>9.3f} {r['compile_cpu_s']:>7.3f} "
                f"{1e6 * r['compile_s_per_genome']:>9.1f} "
                f"{r['device_put_s']:>7.3f} {r['total_s']:>8.3f}"
            )
    if out is not None:
        out = Path(out)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(result, indent=2) + "\n")
    return result


if __name__ == "__main__":
    run()
