"""Wall time per generation and its breakdown, against a bare-MJX rollout ceiling.

For each task and number of trials it runs a few generations of the real run loop
(``evolution.run_generation``) and reports, per generation after the first (which compiles):
wall, device evaluation, host (selection, mutation, bookkeeping), transfer and compile seconds,
the host share of the wall time, the evaluation's env-steps/s, and its fraction of a bare MJX
rollout of the same batch (zero actions, no network). ``--physics jax,warp`` (the default) runs
every case with MJX's JAX physics and with MuJoCo Warp side by side; ``--physics none`` once
with the config's backend. ``--algorithms`` times the listed algorithms evaluated in one joint
batch (as ``experiment`` runs them); ``--devices 1,2,4`` sweeps the device count and records
the scaling efficiency ``rate_d / (d * rate_1)`` (``docs/scaling.md``). Paper settings by
default; shrink with ``--trials``, ``--population``, ``--steps``, ``--generations``. Writes
``benchmarks/results/generation_<device>.json`` and its table (``.md``); each case names the
physics it stepped (``machine_info.physics_of``).

Example::

    python benchmarks/generation.py --tasks HalfCheetah-v5 --trials 1,2 --population 20 \
        --steps 100 --generations 3
    # GPU: the paper's joint HalfCheetah batch (4 algorithms x 30 trials x 200), JAX vs Warp
    python benchmarks/generation.py --tasks HalfCheetah-v5 --trials 30 \
        --algorithms mbeann,in-mbeann,split-mbeann,split-mbeann-2 --generations 3 \
        --physics jax,warp --tag joint_physics
    XLA_FLAGS=--xla_force_host_platform_device_count=4 python benchmarks/generation.py \
        --tasks PointReach-v0 --trials 4 --population 32 --steps 100 --devices 1,2,4
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from mbeann_jax import presets
from mbeann_jax.algorithms.mbeann import MBEANN
from mbeann_jax.evaluation.registry import get_evaluator
from mbeann_jax.runs.evolution import run_generations_together
from mbeann_jax.settings.config import PAPER_TASKS

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from machine_info import cpu_model, physics_of, warp_version  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"


def _machine() -> dict[str, Any]:
    dev = jax.devices()[0]
    cpu = cpu_model()
    import mujoco

    return {
        "device": str(dev.device_kind),
        "platform": dev.platform,
        "n_devices": jax.device_count(),
        "cpu": cpu,
        "cpu_count": os.cpu_count(),
        "jax": jax.__version__,
        "mujoco": mujoco.__version__,
        "numpy": np.__version__,
        "warp": warp_version(),
        "precision": "float32",
    }


def bare_rollout_rate(env: Any, batch: int, steps: int, repeats: int = 2) -> dict[str, float]:
    """Env-steps/s of a bare zero-action rollout of ``batch`` episodes for ``steps`` steps.

    Args:
        env: the brax-style environment.
        batch: number of episodes.
        steps: steps per episode.
        repeats: timed repeats (the best is kept).

    Returns:
        ``{"compile_seconds", "seconds", "env_steps_per_s"}``.
    """
    act = jnp.zeros((batch, env.action_size))

    def rollout(seeds):
        state = jax.vmap(env.reset)(jax.vmap(jax.random.PRNGKey)(seeds))

        def body(s, _):
            s = jax.vmap(env.step)(s, act)
            return s, None

        state, _ = jax.lax.scan(body, state, None, length=steps)
        return state.reward.sum()

    seeds = jnp.arange(batch, dtype=jnp.uint32)
    t0 = time.perf_counter()
    fn = jax.jit(rollout).lower(seeds).compile()
    compile_s = time.perf_counter() - t0
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(seeds))
        best = min(best, time.perf_counter() - t0)
    return {
        "compile_seconds": compile_s,
        "seconds": best,
        "env_steps_per_s": batch * steps / best,
    }


def bench_case(
    task: str,
    trials: int,
    population: int | None,
    steps: int,
    generations: int,
    algorithm: str = "split-mbeann",
    ceiling: bool = True,
    devices: int | None = None,
    physics: str | None = None,
) -> dict[str, Any]:
    """Time ``generations`` generations of one (task, trials) case.

    ``algorithm`` may list several algorithms (``"mbeann,split-mbeann"``): each has its own
    ``trials`` runs, and every generation evaluates all of them in one batch.

    Args:
        task: task name.
        trials: K.
        population: individuals per trial (None: the paper's).
        steps: episode length.
        generations: generations to run (>= 2; the first compiles and is reported apart).
        algorithm: algorithm.
        ceiling: also time the bare rollout.
        devices: shard the evaluation over this many devices (MJX backend; None: the
            config's backend and devices).
        physics: the MJX physics, ``"jax"`` or ``"warp"`` (``config.physics``; either selects
            the MJX backend); None: the config's backend and physics.

    Returns:
        The case's figures.
    """
    overrides: dict[str, Any] = {"episode_steps": steps, "generations": max(generations, 2)}
    if physics is not None:
        overrides["physics"] = physics
        overrides["backend"] = "mjx"
    if population is not None:
        overrides["population"] = population
    if devices is not None:
        overrides["devices"] = devices
        overrides["backend"] = "mjx"
    algorithms = [a.strip() for a in algorithm.split(",") if a.strip()]
    cfgs = [presets.paper(task, a, **overrides) for a in algorithms]
    cfg = cfgs[0]
    ev = get_evaluator(cfg.eval_spec())
    sizes = (ev.observation_size, ev.action_size)
    states = [MBEANN.init(c, 0, sizes=sizes, trials=trials) for c in cfgs]
    gens = []
    for _ in range(max(generations, 2)):
        t0 = time.perf_counter()
        states, result, rows = run_generations_together(states, ev)
        wall = time.perf_counter() - t0
        r = rows[0][0]
        gens.append(
            {
                "wall": wall,
                "eval": r["time_eval"],
                "host": r["time_host"],
                "transfer": r["time_transfer"],
                "compile": r["time_compile"],
                "env_steps": int(result.env_steps),
                "steps_run": result.steps_run,
                "capacity": r["capacity"],
            }
        )
    steady = [g for g in gens[1:] if g["compile"] == 0.0] or gens[1:]
    mean = {k: float(np.mean([g[k] for g in steady])) for k in ("wall", "eval", "host", "transfer")}
    env_steps = float(np.mean([g["env_steps"] for g in steady]))
    batch = trials * sum(c.population for c in cfgs)
    out: dict[str, Any] = {
        "task": task,
        "algorithm": ",".join(algorithms),
        "trials": trials,
        "population": cfg.population,
        "batch": batch,
        "steps": steps,
        "backend": ev.backend,
        **physics_of(ev),  # physics, solver_iterations, ls_iterations, precision
        "devices": getattr(ev, "n_devices", 1),
        "first_generation_wall": gens[0]["wall"],
        "compile_seconds": gens[0]["compile"],
        "generations_timed": len(steady),
        "wall_per_generation": mean["wall"],
        "eval_per_generation": mean["eval"],
        "host_per_generation": mean["host"],
        "transfer_per_generation": mean["transfer"],
        "host_share": mean["host"] / mean["wall"],
        "eval_env_steps_per_s": env_steps / mean["eval"],
        "generations_per_s": 1.0 / mean["wall"],
        "generations": gens,
    }
    if ceiling:
        c = bare_rollout_rate(ev.env, batch, steps)
        out["bare_rollout"] = c
        out["eval_fraction_of_bare"] = out["eval_env_steps_per_s"] / c["env_steps_per_s"]
        # Same-work fraction: device steps actually run (all episodes until the last ended).
        run_steps = float(np.mean([g["steps_run"] or steps for g in steady])) * batch
        out["eval_device_steps_per_s"] = run_steps / mean["eval"]
    return out


def run(
    tasks: tuple[str, ...] = ("HalfCheetah-v5", "Hopper-v5"),
    trials: tuple[int, ...] = (1, 30),
    population: int | None = None,
    steps: int = 1000,
    generations: int = 3,
    ceiling: bool = True,
    write: bool = True,
    hopper_trials: tuple[int, ...] | None = None,
    tag: str | None = None,
    devices: tuple[int, ...] | None = None,
    algorithm: str = "split-mbeann",
    physics: tuple[str, ...] | None = None,
) -> dict[str, Any]:
    """Benchmark every (task, trials, physics) case, print a table and write the JSON file.

    Args:
        tasks: task names.
        trials: trial counts (for Hopper-v5 / Walker2d-v5 too unless ``hopper_trials``).
        population: individuals per trial (None: the paper's per task).
        steps: episode length.
        generations: generations per case (the first compiles).
        ceiling: time the bare rollout too.
        write: write ``benchmarks/results/generation_<device>.json``.
        hopper_trials: trial counts for the 500-population tasks.
        tag: appended to the JSON file name (``generation_<device>_<tag>.json``).
        devices: device counts to sweep (MJX backend); each case then also gets
            ``scaling_efficiency`` against its 1-device run (None: no sweep).
        algorithm: the algorithm, or several (comma-separated) evaluated in one batch.
        physics: MJX physics implementations to run each case with (``"jax"``, ``"warp"``,
            both on the MJX backend); Warp is skipped for the toy task and in device sweeps.
            None: one run per case with the config's backend (``"auto"``: native MuJoCo on a
            CPU) and physics.

    Returns:
        ``{"machine": ..., "cases": [...], "skipped": [...]}``.
    """
    if physics is not None and (not physics or set(physics) - {"jax", "warp"}):
        raise ValueError(f"physics must be a non-empty subset of ('jax', 'warp'), got {physics!r}")
    if devices is not None:
        if not devices or any(isinstance(d, bool) or int(d) != d or d < 1 for d in devices):
            raise ValueError(f"devices must be positive integers, got {devices!r}")
        visible = len(jax.local_devices())
        if max(devices) > visible:
            raise ValueError(
                f"--devices asks for {max(devices)} devices but {visible} are visible (on a "
                f"CPU, set XLA_FLAGS=--xla_force_host_platform_device_count=N first)"
            )
    cases = []
    skipped: list[str] = []
    for task in tasks:
        ks = trials
        if hopper_trials is not None and task in ("Hopper-v5", "Walker2d-v5"):
            ks = hopper_trials
        for k in ks:
            if devices is None:
                for phys in physics or (None,):
                    if phys == "warp" and task not in PAPER_TASKS:
                        skipped.append(f"{task} K={k} warp: no MuJoCo Warp physics")
                        continue
                    cases.append(
                        bench_case(
                            task, k, population, steps, generations, algorithm, ceiling, None, phys
                        )
                    )
                continue
            if physics and "warp" in physics:
                skipped.append(f"{task} K={k} warp: device sweeps run the JAX physics only")
            sweep = []
            for i, d in enumerate(devices):
                sweep.append(
                    bench_case(
                        task,
                        k,
                        population,
                        steps,
                        generations,
                        algorithm,
                        ceiling=ceiling and i == 0,
                        devices=d,
                    )
                )
            _scaling(sweep)
            cases.extend(sweep)
    result = {"machine": _machine(), "cases": cases, "skipped": skipped}
    table = _table(result)
    print(table)
    if write:
        RESULTS.mkdir(parents=True, exist_ok=True)
        name = result["machine"]["device"].replace(" ", "_").replace("/", "_").lower()
        path = RESULTS / f"generation_{name}{'_' + tag if tag else ''}.json"
        path.write_text(json.dumps(result, indent=1))
        path.with_suffix(".md").write_text(f"# Generation benchmark\n\n```\n{table}\n```\n")
        print(f"wrote {path} and {path.with_suffix('.md').name}")
    return result


def _scaling(sweep: list[dict[str, Any]]) -> None:
    """Add ``scaling_efficiency`` (``rate_d / (d * rate_1)``) to one case's device sweep."""
    base = next((c for c in sweep if c["devices"] == 1), None)
    for c in sweep:
        if base is None:
            c["scaling_efficiency"] = c["generation_scaling_efficiency"] = None
            continue
        d = c["devices"]
        c["speedup"] = c["eval_env_steps_per_s"] / base["eval_env_steps_per_s"]
        c["scaling_efficiency"] = c["speedup"] / d
        c["generation_scaling_efficiency"] = c["generations_per_s"] / base["generations_per_s"] / d


def _table(result: dict[str, Any]) -> str:
    """The results as a fixed-width text table (what ``run`` prints and writes beside the JSON).

    With both physics, each Warp row also gives its evaluation speed-up over the JAX row of
    the same case (``warp/jax``).
    """
    m = result["machine"]
    lines = [
        f"device {m['device']} ({m['platform']}), cpu {m['cpu']} x{m['cpu_count']}, "
        f"jax {m['jax']}, mujoco {m['mujoco']}, warp {m.get('warp')}"
    ]
    head = (
        f"{'task':15} {'phys':>4} {'solver':>6} {'K':>3} {'pop':>4} {'steps':>5} {'wall s':>8} "
        f"{'eval s':>8} "
        f"{'host s':>7} {'xfer s':>7} {'host%':>6} {'env-steps/s':>12} {'bare/s':>10} "
        f"{'frac':>5} {'compile s':>9} {'dev':>3} {'eff':>5} {'warp/jax':>8}"
    )
    lines.append(head)
    jax_rate = {
        (c["task"], c["trials"], c["algorithm"], c.get("devices", 1)): c["eval_env_steps_per_s"]
        for c in result["cases"]
        if c.get("physics") == "jax"
    }
    for c in result["cases"]:
        bare = c.get("bare_rollout", {}).get("env_steps_per_s", float("nan"))
        phys = c.get("physics") or "-"
        solver = (
            f"{c['solver_iterations']}/{c.get('ls_iterations')}"
            if c.get("solver_iterations") is not None
            else "-"
        )
        base = jax_rate.get((c["task"], c["trials"], c["algorithm"], c.get("devices", 1)))
        speedup = c["eval_env_steps_per_s"] / base if phys == "warp" and base else None
        lines.append(
            f"{c['task']:15} {phys:>4} {solver:>6} {c['trials']:>3} {c['population']:>4} "
            f"{c['steps']:>5} "
            f"{c['wall_per_generation']:>8.3f} {c['eval_per_generation']:>8.3f} "
            f"{c['host_per_generation']:>7.3f} {c['transfer_per_generation']:>7.3f} "
            f"{100 * c['host_share']:>5.1f}% {c['eval_env_steps_per_s']:>12.0f} {bare:>10.0f} "
            f"{c.get('eval_fraction_of_bare', float('nan')):>5.2f} {c['compile_seconds']:>9.1f} "
            f"{c.get('devices', 1):>3} {_fmt(c.get('scaling_efficiency')):>5} "
            f"{_fmt(speedup):>8}"
        )
    for note in result.get("skipped", []):
        lines.append(f"skipped: {note}")
    return "\n".join(lines)


def _fmt(x: float | None) -> str:
    return "-" if x is None else f"{x:.2f}"


def main() -> None:
    """Command-line entry point."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tasks", default="HalfCheetah-v5,Hopper-v5")
    p.add_argument("--trials", default="1,30", help="comma-separated trial counts")
    p.add_argument("--hopper-trials", default=None, help="trial counts for Hopper/Walker2d")
    p.add_argument("--population", type=int, default=None, help="default: the paper's")
    p.add_argument("--steps", type=int, default=1000)
    p.add_argument("--generations", type=int, default=3)
    p.add_argument("--no-ceiling", action="store_true")
    p.add_argument(
        "--algorithms",
        default="split-mbeann",
        help="algorithm, or several (comma-separated) evaluated in one joint batch",
    )
    p.add_argument("--tag", default=None, help="suffix of the JSON file name")
    p.add_argument(
        "--devices", default=None, help="comma-separated device counts to sweep (MJX), e.g. 1,2,4"
    )
    p.add_argument(
        "--physics",
        default="jax,warp",
        help="MJX physics to run each case with: jax,warp (or one); none: the config's backend",
    )
    a = p.parse_args()
    run(
        tasks=tuple(a.tasks.split(",")),
        trials=tuple(int(x) for x in a.trials.split(",")),
        population=a.population,
        steps=a.steps,
        generations=a.generations,
        ceiling=not a.no_ceiling,
        hopper_trials=None
        if a.hopper_trials is None
        else tuple(int(x) for x in a.hopper_trials.split(",")),
        tag=a.tag,
        devices=None if a.devices is None else tuple(int(x) for x in a.devices.split(",")),
        algorithm=a.algorithms,
        physics=None if a.physics in ("", "none") else tuple(a.physics.split(",")),
    )


if __name__ == "__main__":
    main()
