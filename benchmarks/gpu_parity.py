"""One-step parity of the MJX tasks with Gymnasium on whatever device JAX has (a GPU above all).

The CPU parity tests cannot show what an accelerator's arithmetic does to the physics. For each
task and physics implementation this steps the env once, in one vmapped call, from the states
of ``envs.parity.collect_transitions`` (real Gymnasium episodes, contact changes, the task's
hard states) and compares with Gymnasium stepped from the same states: the worst error of the
state after the step, of the forward reward term and of the reward, and the termination
mismatches. The bar is the CPU parity tests' (reward error <= 1e-4, no termination mismatch;
``--check`` exits 1 otherwise). Results go to ``benchmarks/results/gpu_parity_<device>.json``
(``--out`` names another) and a table beside it (``.md``).

Example::

    python benchmarks/gpu_parity.py --states 300 --contact-states 100 --check
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from machine_info import device_slug, versions  # noqa: E402

TASKS = ("HalfCheetah-v5", "Hopper-v5", "Walker2d-v5")
IMPLS = ("jax", "warp")
REWARD_BAR = 1e-4


def run(
    tasks: tuple[str, ...] = TASKS,
    impls: tuple[str, ...] = IMPLS,
    states: int = 300,
    contact_states: int = 100,
    seed: int = 0,
) -> dict[str, Any]:
    """Measure every (task, impl) row on JAX's default device.

    Args:
        tasks: the tasks.
        impls: the physics implementations ("jax", "warp").
        states: consecutive trajectory states per task.
        contact_states: further states per task whose step makes or breaks a contact.
        seed: seed of the Gymnasium episodes.

    Returns:
        ``{"device", "versions", "rows": [{"task", "impl", "solver_iterations",
        "ls_iterations", "states", "contact_change_states", "max_abs_state_err",
        "max_forward_reward_err", "max_reward_err", "termination_mismatches", "within_bar",
        "seconds"}]}``.
    """
    import jax

    from mbeann_jax import envs
    from mbeann_jax.envs.parity import collect_transitions, one_step_errors

    rows = []
    for task in tasks:
        data = collect_transitions(
            task, states, seed=seed, contact_changes=contact_states, hard=True
        )
        for impl in impls:
            t0 = time.perf_counter()
            env = envs.make(task, impl=impl)
            row = {"task": task, "impl": impl}
            row.update(solver_iterations=env.solver_iterations, ls_iterations=env.ls_iterations)
            row.update(one_step_errors(env, data))
            row["within_bar"] = bool(
                row["max_reward_err"] <= REWARD_BAR and row["termination_mismatches"] == 0
            )
            row["seconds"] = round(time.perf_counter() - t0, 1)
            rows.append(row)
            print(json.dumps(row), flush=True)
    device = jax.devices()[0]
    return {
        "device": str(device.device_kind),
        "platform": device.platform,
        "jax_default_matmul_precision": jax.config.jax_default_matmul_precision,
        "versions": versions(),
        "command": "python " + " ".join(sys.argv) if sys.argv and sys.argv[0] else None,
        "rows": rows,
    }


def table(report: dict[str, Any]) -> str:
    """The markdown table of a report."""
    lines = [
        f"One env step against Gymnasium on {report['device']} ({report['platform']})",
        "",
        "| task | physics | solver | states (contact changes) | state err | forward reward err "
        "| reward err | termination mismatches |",
        "| --- | --- | --- | ---: | ---: | ---: | ---: | ---: |",
    ]
    for r in report["rows"]:
        lines.append(
            f"| {r['task']} | {r['impl']} | {r['solver_iterations']}/{r['ls_iterations']} "
            f"| {r['states']} ({r['contact_change_states']}) | {r['max_abs_state_err']:.1e} "
            f"| {r['max_forward_reward_err']:.1e} | {r['max_reward_err']:.1e} "
            f"| {r['termination_mismatches']} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    """Command line: see the module docstring."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tasks", default=",".join(TASKS))
    p.add_argument("--impls", default=",".join(IMPLS))
    p.add_argument("--states", type=int, default=300)
    p.add_argument("--contact-states", type=int, default=100)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=None, help="JSON path (default results/gpu_parity_<device>)")
    p.add_argument("--check", action="store_true", help="exit 1 if a row misses the bar")
    a = p.parse_args(argv)
    report = run(
        tuple(a.tasks.split(",")), tuple(a.impls.split(",")), a.states, a.contact_states, a.seed
    )
    results = Path(__file__).parent / "results"
    out = Path(a.out) if a.out else results / f"gpu_parity_{device_slug()}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=1) + "\n")
    out.with_suffix(".md").write_text(table(report))
    print(table(report))
    print(f"wrote {out}")
    return 0 if not a.check or all(r["within_bar"] for r in report["rows"]) else 1


if __name__ == "__main__":
    sys.exit(main())
