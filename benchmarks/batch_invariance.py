"""Does an episode's return depend on the other episodes of its MJX batch?

``run_together`` and ``experiment`` put several runs' episodes in one evaluator call. This
script evaluates ten fixed networks (OpenAI-ES's fixed topology, random parameters) with fixed
reset seeds alone (the reference), with ``k`` other episodes after them (positions unchanged)
and with ``k`` before them (every position shifted by ``k``), for several ``k``, and prints the
largest absolute difference of the ten returns from the reference in each case (0 everywhere:
batches do not change results). The table goes to
``benchmarks/results/batch_invariance_<device>.json``, each row with the physics it stepped
(``machine_info.physics_of``).

Example::

    python benchmarks/batch_invariance.py --tasks PointReach-v0,HalfCheetah-v5 --steps 20
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from mbeann_jax import presets
from mbeann_jax.algorithms.fixed_topology import FixedTopology, init_params, params_to_population
from mbeann_jax.bridge.phenotype import concatenate_populations
from mbeann_jax.evaluation.registry import get_evaluator
from mbeann_jax.evaluation.types import EvalBatch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from machine_info import physics_of  # noqa: E402

N_NETWORKS = 10


def _networks(topology: FixedTopology, n: int, rng: np.random.Generator):
    params = np.stack([init_params(topology, rng, 1.0, 0.1) for _ in range(n)])
    return params_to_population(topology, jnp.asarray(params))


def measure(task: str, steps: int, others: list[int]) -> list[dict]:
    """The table rows of one task: one per (k, placement)."""
    config = presets.paper(task, "in-mbeann", episode_steps=steps, backend="mjx", chunk_steps=10)
    evaluator = get_evaluator(config.eval_spec())
    topology = FixedTopology(evaluator.observation_size, evaluator.action_size, 8)
    rng = np.random.default_rng(0)
    mine = _networks(topology, N_NETWORKS, rng)
    d = evaluator.observation_size

    def returns(population, seeds):
        n = len(seeds)
        mean, std = np.zeros((n, d), np.float32), np.ones((n, d), np.float32)
        clip = np.full(n, 5.0, np.float32)
        batch = EvalBatch(population, mean, std, seeds, np.zeros(n, bool), clip)
        res = evaluator.evaluate(batch, steps)
        return res.returns

    seeds = np.arange(N_NETWORKS, dtype=np.uint32)
    alone = returns(mine, seeds)
    rows = []
    for k in others:
        extra = _networks(topology, k, rng)
        extra_seeds = np.arange(1000, 1000 + k, dtype=np.uint32)
        padded = evaluator.padded_batch(N_NETWORKS + k)
        after = returns(
            concatenate_populations([mine, extra]), np.concatenate([seeds, extra_seeds])
        )
        before = returns(
            concatenate_populations([extra, mine]), np.concatenate([extra_seeds, seeds])
        )
        for placement, got in (("after", after[:N_NETWORKS]), ("before", before[k:])):
            rows.append(
                {
                    "task": task,
                    "others": k,
                    "placement": placement,
                    "padded_batch": padded,
                    "alone_padded_batch": evaluator.padded_batch(N_NETWORKS),
                    "max_abs_diff": float(np.max(np.abs(got - alone))),
                    "max_abs_return": float(np.max(np.abs(alone))),
                    **physics_of(evaluator),
                }
            )
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", default="PointReach-v0,HalfCheetah-v5")
    parser.add_argument("--steps", type=int, default=20, help="episode length")
    parser.add_argument("--others", default="4,6,8,16", help="numbers of other episodes")
    parser.add_argument("--out", default=None, help="JSON path (default benchmarks/results/)")
    args = parser.parse_args()
    others = [int(k) for k in args.others.split(",")]
    device = jax.devices()[0]
    rows = [r for t in args.tasks.split(",") for r in measure(t, args.steps, others)]
    print(f"{N_NETWORKS} episodes of {args.steps} steps on {device.device_kind}:")
    print(
        "| task | other episodes | placed | padded batch (alone) | max abs diff | max abs return |"
    )
    print("| --- | ---: | --- | --- | ---: | ---: |")
    for r in rows:
        print(
            f"| {r['task']} | {r['others']} | {r['placement']} | {r['padded_batch']} "
            f"({r['alone_padded_batch']}) | {r['max_abs_diff']:.3g} | {r['max_abs_return']:.3g} |"
        )
    slug = re.sub(r"[^a-z0-9]+", "_", device.device_kind.lower()).strip("_")
    out = Path(args.out or Path(__file__).parent / "results" / f"batch_invariance_{slug}.json")
    out.write_text(
        json.dumps({"device": device.device_kind, "steps": args.steps, "rows": rows}, indent=2)
    )
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
