"""Environment throughput: batched MJX rollouts (JAX and Warp physics), Gymnasium, native MuJoCo.

For each task, solver setting, batch size and physics implementation (``impl``: "jax" or
"warp") it compiles one batched rollout (``vmap(env.step)`` inside ``lax.scan``, open-loop
sinusoidal actions, no policy, no resets), times the compile apart, then times ``repeats`` runs
after a warm-up (Warp's first run, which builds or loads its kernels, is ``first_run_s``) and
reports env-steps/s; the two implementations of one configuration run side by side on the same
device. Beside them: ``gymnasium.make(task)`` in one process and native MuJoCo in float64
(``envs.native.NativeBatchEnv``). ``--warp-on-overflow terminate`` times Warp without its
per-step overflow check. Every row names the physics it stepped (``machine_info.physics_of``).
Results go to ``benchmarks/results/env_throughput_<device>.json`` and the table beside it
(``.md``; ``--out`` names the JSON). ``benchmarks/README.md`` describes the method.

Example (CPU here, then on the GPU: JAX vs Warp, then Warp without the per-step check)::

    python benchmarks/env_throughput.py --batch-sizes 16,64 --steps 100
    python benchmarks/env_throughput.py --impls jax,warp --batch-sizes 1024,4096,16384,65536 \
        --steps 100 --solvers 4/8 --repeats 2 --gym-steps 0 --native-steps 0 \
        --out benchmarks/results/env_throughput_gpu_physics.json
    python benchmarks/env_throughput.py --impls warp --warp-on-overflow terminate \
        --batch-sizes 1024,4096,16384,65536 --steps 100 --solvers 4/8 --repeats 2 \
        --gym-steps 0 --native-steps 0 --out benchmarks/results/env_throughput_gpu_warp_nocheck.json
"""

from __future__ import annotations

import argparse
import concurrent.futures
import dataclasses
import json
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from machine_info import cpu_model, physics_of, warp_version  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
TASKS = ("HalfCheetah-v5", "Hopper-v5", "Walker2d-v5")
IMPLS = ("jax", "warp")


def machine_info() -> dict[str, Any]:
    """Return the device, CPU and library versions this benchmark runs with."""
    import gymnasium
    import jax
    import mujoco
    from mujoco import mjx

    cpu = cpu_model()
    device = jax.devices()[0]
    return {
        "platform": device.platform,
        "device_kind": device.device_kind,
        "device_count": jax.device_count(),
        "cpu": cpu,
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
        "jax": jax.__version__,
        "mujoco": mujoco.__version__,
        "mujoco_mjx": getattr(mjx, "__version__", None) or _dist_version("mujoco-mjx"),
        "gymnasium": gymnasium.__version__,
        "warp": warp_version(),
        "jax_enable_x64": bool(jax.config.read("jax_enable_x64")),
        "load_average_1min": os.getloadavg()[0] if hasattr(os, "getloadavg") else None,
    }


def _dist_version(name: str) -> str | None:
    from importlib import metadata

    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return None


@dataclasses.dataclass
class CompiledRollout:
    """One task/solver/batch configuration's compiled reset and rollout programs."""

    task: str
    batch: int
    solver: tuple[int, int]
    steps: int
    precision: str
    impl: str
    reset: Any
    rollout: Any
    keys: Any
    reset_compile_s: float
    compile_s: float
    physics: dict[str, Any] = dataclasses.field(default_factory=dict)
    """The env's physics as it was built (``machine_info.physics_of``)."""


def compile_rollout(
    task: str,
    batch: int,
    solver: tuple[int, int],
    steps: int,
    precision: str,
    impl: str = "jax",
    on_overflow: str = "raise",
) -> CompiledRollout:
    """Compile (ahead of time) one batched MJX reset and `steps`-step rollout.

    `on_overflow` is MuJoCo Warp's overflow handling (`envs.make` option, impl "warp" only):
    "raise" checks every step behind a `lax.cond`; "terminate" has no host callback.

    Safe to call from several threads at once: XLA compiles outside the GIL, which is how
    `run` compiles all the programs of a task concurrently.
    """
    import jax
    import jax.numpy as jnp

    from mbeann_jax import envs

    options: dict[str, Any] = {"solver_iterations": solver[0], "ls_iterations": solver[1]}
    if impl == "warp":
        options["on_overflow"] = on_overflow
    env = envs.make(task, precision=precision, impl=impl, **options)
    nu = env.action_size
    phase = jnp.arange(nu) * 1.3

    def rollout(states: Any) -> tuple[Any, jax.Array]:
        def body(s: Any, t: jax.Array) -> tuple[Any, jax.Array]:
            action = jnp.broadcast_to(0.5 * jnp.sin(0.2 * t + phase), (batch, nu))
            s = jax.vmap(env.step)(s, action)
            return s, s.reward

        states, rewards = jax.lax.scan(body, states, jnp.arange(steps, dtype=jnp.float32))
        return states, rewards.sum(0)

    keys = jax.random.split(jax.random.PRNGKey(0), batch)
    t0 = time.perf_counter()
    reset = jax.jit(jax.vmap(env.reset)).lower(keys).compile()
    reset_compile = time.perf_counter() - t0
    states_shape = jax.eval_shape(jax.vmap(env.reset), keys)
    t0 = time.perf_counter()
    run = jax.jit(rollout).lower(states_shape).compile()
    compile_s = time.perf_counter() - t0
    return CompiledRollout(
        task,
        batch,
        solver,
        steps,
        precision,
        impl,
        reset,
        run,
        keys,
        reset_compile,
        compile_s,
        physics=physics_of(env),
    )


def time_rollout(c: CompiledRollout, repeats: int) -> dict[str, Any]:
    """Time a compiled rollout: one warm-up run, then the best of `repeats` timed runs."""
    import jax

    t0 = time.perf_counter()
    states = jax.block_until_ready(c.reset(c.keys))
    jax.block_until_ready(c.rollout(states))  # warm-up (Warp: builds or loads its kernels)
    first = time.perf_counter() - t0
    times = []
    out = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = jax.block_until_ready(c.rollout(states))
        times.append(time.perf_counter() - t0)
    best = min(times)
    row = {
        "backend": "mjx",
        "impl": c.impl,
        "task": c.task,
        "batch": c.batch,
        "solver_iterations": c.solver[0],
        "ls_iterations": c.solver[1],
        "precision": c.precision,
        "steps": c.steps,
        "reset_compile_s": c.reset_compile_s,
        "compile_s": c.compile_s,
        "first_run_s": first,
        "run_s": best,
        "run_s_all": times,
        "env_steps_per_s": c.batch * c.steps / best,
        "finite": bool(np.isfinite(np.asarray(out[1])).all()),
    }
    row.update(c.physics)  # what the env ran: physics, solver settings, precision
    return row


def mjx_throughput(
    task: str,
    batch: int,
    solver: tuple[int, int],
    steps: int,
    repeats: int,
    precision: str,
    impl: str = "jax",
) -> dict[str, Any]:
    """Compile and time one batched MJX rollout.

    Args:
        task: task name.
        batch: number of environments stepped together.
        solver: `(solver_iterations, ls_iterations)`.
        steps: environment steps per rollout.
        repeats: timed runs (after one warm-up run).
        precision: "float32" or "float64".
        impl: the physics implementation, "jax" or "warp".

    Returns:
        {"compile_s", "run_s" (best of the repeats), "env_steps_per_s", ...}.
    """
    return time_rollout(compile_rollout(task, batch, solver, steps, precision, impl), repeats)


def compile_task(
    task: str,
    batch_sizes: tuple[int, ...],
    solvers: tuple[tuple[int, int, int], ...],
    precision: str,
    workers: int,
    impl: str = "jax",
    on_overflow: str = "raise",
) -> tuple[list[CompiledRollout], float]:
    """Compile every (solver, batch) program of a task and implementation, `workers` at a time.

    Returns:
        The compiled rollouts (solver-major order) and the wall seconds all compiles took.
    """
    jobs = [
        (task, b, (s[0], s[1]), s[2], precision, impl, on_overflow)
        for s in solvers
        for b in batch_sizes
    ]
    t0 = time.perf_counter()
    if workers <= 1:
        compiled = [compile_rollout(*j) for j in jobs]
    else:
        with concurrent.futures.ThreadPoolExecutor(workers) as pool:
            compiled = list(pool.map(lambda j: compile_rollout(*j), jobs))
    return compiled, time.perf_counter() - t0


def parse_solvers(text: str, steps: int) -> tuple[tuple[int, int, int], ...]:
    """Parse `"4/8,100/50:25"` into `((4, 8, steps), (100, 50, 25))`.

    Each entry is `iterations/ls_iterations`, optionally `:steps` to give that solver its own
    rollout length (the 100-iteration solver is an order of magnitude slower).
    """
    out = []
    for item in text.split(","):
        spec, _, own_steps = item.partition(":")
        parts = spec.split("/")
        try:
            if len(parts) != 2:
                raise ValueError
            it, ls = int(parts[0]), int(parts[1])
            n = int(own_steps) if own_steps else steps
        except ValueError:
            raise ValueError(
                f"bad solver setting {item!r}: expected ITERATIONS/LS_ITERATIONS[:STEPS], "
                "for example 4/8 or 100/50:25"
            ) from None
        if it < 1 or ls < 1 or n < 1:
            raise ValueError(f"bad solver setting {item!r}: every number must be >= 1")
        out.append((it, ls, n))
    return tuple(out)


def gym_throughput(task: str, steps: int) -> dict[str, Any]:
    """Time `gymnasium.make(task)` stepped in this process (resets on termination included)."""
    import gymnasium as gym

    env = gym.make(task)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (steps, env.action_space.shape[0]))
    t0 = time.perf_counter()
    for a in actions:
        _, _, term, trunc, _ = env.step(a)
        if term or trunc:
            env.reset()
    seconds = time.perf_counter() - t0
    return {
        "backend": "gymnasium",
        "task": task,
        "batch": 1,
        "steps": steps,
        "run_s": seconds,
        "env_steps_per_s": steps / seconds,
        **physics_of(env),
    }


def native_throughput(task: str, batch: int, steps: int, threads: int) -> dict[str, Any]:
    """Time the native MuJoCo batch (`envs.native.NativeBatchEnv`, float64) on `threads`."""
    from mbeann_jax.envs.native import NativeBatchEnv

    env = NativeBatchEnv(task, nsim=batch, threads=threads)
    env.reset(np.arange(batch))
    nu = env.action_size
    phase = np.arange(nu) * 1.3
    t0 = time.perf_counter()
    for t in range(steps):
        env.step(np.broadcast_to(0.5 * np.sin(0.2 * t + phase), (batch, nu)))
    seconds = time.perf_counter() - t0
    return {
        "backend": "native",
        "task": task,
        "batch": batch,
        "threads": threads,
        "steps": steps,
        "run_s": seconds,
        "env_steps_per_s": batch * steps / seconds,
        **physics_of(env),
    }


def run(
    tasks: tuple[str, ...] = TASKS,
    batch_sizes: tuple[int, ...] = (16, 64),
    solvers: tuple[tuple[int, ...], ...] = ((4, 8), (100, 50)),
    steps: int = 100,
    repeats: int = 3,
    precision: str = "float32",
    gym_steps: int = 5000,
    native_steps: int = 200,
    native_batch: int = 64,
    native_threads: int | None = None,
    compile_workers: int = 1,
    out: str | Path | None = "default",
    impls: tuple[str, ...] = IMPLS,
    warp_on_overflow: str = "raise",
) -> dict[str, Any]:
    """Run the benchmark and return (and optionally write) its results.

    The JSON file and its table are rewritten after every measurement, so a run stopped by a
    time limit keeps what it measured.

    Args:
        tasks: task names.
        batch_sizes: MJX batch sizes.
        solvers: `(solver_iterations, ls_iterations)` or `(..., steps)` settings; a third
            number overrides `steps` for that solver.
        steps: environment steps per MJX rollout.
        repeats: timed MJX runs per configuration.
        precision: MJX precision (MuJoCo Warp runs float32 only: with float64 it is skipped).
        gym_steps: Gymnasium steps per task (0 skips it).
        native_steps: native steps per task (0 skips it).
        native_batch: native batch size.
        native_threads: native threads (default: all cores).
        compile_workers: programs of one task compiled concurrently (threads).
        out: JSON path, "default" for `results/env_throughput_<device>.json`, None for none;
            the table goes beside it with the suffix `.md`.
        impls: physics implementations ("jax", "warp"), each run on every configuration.
        warp_on_overflow: MuJoCo Warp's `on_overflow` ("raise": the default, a per-step
            check behind a `lax.cond`; "terminate": no host callback), to time the check.

    Returns:
        {"machine": ..., "compile_wall_s": {"task/impl": s}, "results": [one dict per
        measurement], "skipped": [...]}.
    """
    unknown = sorted(set(impls) - set(IMPLS))
    if unknown or not impls:
        raise ValueError(f"impls must be a non-empty subset of {IMPLS}, got {impls!r}")
    info = machine_info()
    threads = native_threads or os.cpu_count() or 1
    full = tuple((s[0], s[1], s[2] if len(s) > 2 else steps) for s in solvers)
    results: list[dict[str, Any]] = []
    compile_wall: dict[str, float] = {}
    skipped: list[str] = []
    report = {"machine": info, "compile_wall_s": compile_wall, "results": results}
    report["skipped"] = skipped
    report["warp_on_overflow"] = warp_on_overflow
    path = None
    if out is not None:
        path = RESULTS / f"env_throughput_{info['platform']}.json" if out == "default" else out
        Path(path).parent.mkdir(parents=True, exist_ok=True)

    def record(r: dict[str, Any]) -> None:
        results.append(r)
        _print_row(r)
        if path is not None:
            Path(path).write_text(json.dumps(report, indent=2))
            Path(path).with_suffix(".md").write_text(markdown(report))

    for task in tasks:
        for impl in impls:
            if impl == "warp" and precision != "float32":
                skipped.append(f"{task} warp: MuJoCo Warp runs float32 only")
                continue
            compiled, wall = compile_task(
                task, batch_sizes, full, precision, compile_workers, impl, warp_on_overflow
            )
            compile_wall[f"{task}/{impl}"] = wall
            print(f"{task} [{impl}]: {len(compiled)} rollouts compiled in {wall:.1f} s", flush=True)
            while compiled:  # pop, so each program's memory goes once it is measured
                record(time_rollout(compiled.pop(0), repeats))
        if gym_steps:
            record(gym_throughput(task, gym_steps))
        if native_steps:
            record(native_throughput(task, native_batch, native_steps, threads))
    return report


def markdown(report: dict[str, Any]) -> str:
    """The results as Markdown: MJX rows with JAX and Warp side by side, then the baselines."""
    m = report["machine"]
    lines = [
        f"# Env throughput: {m['device_kind']} ({m['platform']})",
        "",
        f"CPU {m['cpu']} x{m['cpu_count']}, python {m['python']}, jax {m['jax']}, "
        f"mujoco {m['mujoco']}, mujoco-mjx {m['mujoco_mjx']}, warp {m.get('warp')}, "
        f"x64 {m['jax_enable_x64']}, load average {m['load_average_1min']}; MuJoCo Warp "
        f"on_overflow={report.get('warp_on_overflow', 'raise')!r}.",
        "",
        "env-steps/s of one batched rollout (`vmap(env.step)` in `lax.scan`); compile s: its "
        "ahead-of-time compile; first run s: the warm-up run (Warp builds or loads its kernels "
        "there).",
        "",
    ]
    mjx = [r for r in report["results"] if r["backend"] == "mjx"]
    impls = [i for i in IMPLS if any(r["impl"] == i for r in mjx)]
    keys: list[tuple[Any, ...]] = []
    by: dict[tuple[Any, ...], dict[str, Any]] = {}
    for r in mjx:
        key = (r["task"], f"{r['solver_iterations']}/{r['ls_iterations']}", r["batch"], r["steps"])
        if key not in by:
            keys.append(key)
            by[key] = {}
        by[key][r["impl"]] = r
    head = "| task | solver | batch | steps |"
    rule = "|---|---|---:|---:|"
    for i in impls:
        head += f" {i} compile s | {i} first run s | {i} env-steps/s |"
        rule += "---:|---:|---:|"
    if set(impls) == {"jax", "warp"}:
        head += " warp / jax |"
        rule += "---:|"
    lines += [head, rule]
    for key in keys:
        row = f"| {key[0]} | {key[1]} | {key[2]} | {key[3]} |"
        for i in impls:
            r = by[key].get(i)
            if r is None:
                row += " - | - | - |"
            else:
                row += f" {r['compile_s']:.1f} | {r['first_run_s']:.1f} |"
                row += f" {r['env_steps_per_s']:,.0f} |"
        if set(impls) == {"jax", "warp"}:
            j, w = by[key].get("jax"), by[key].get("warp")
            row += f" {w['env_steps_per_s'] / j['env_steps_per_s']:.2f} |" if j and w else " - |"
        lines.append(row)
    other = [r for r in report["results"] if r["backend"] != "mjx"]
    if other:
        lines += ["", "| task | backend | solver | batch | threads | steps | env-steps/s |"]
        lines.append("|---|---|---|---:|---:|---:|---:|")
        for r in other:
            solver = (
                f"{r['solver_iterations']}/{r['ls_iterations']}"
                if r.get("solver_iterations") is not None
                else "-"
            )
            lines.append(
                f"| {r['task']} | {r['backend']} | {solver} | {r['batch']} | "
                f"{r.get('threads', 1)} | {r['steps']} | {r['env_steps_per_s']:,.0f} |"
            )
    if report["compile_wall_s"]:
        lines += ["", "Compile wall time per task and implementation (all its programs):", ""]
        for k, v in report["compile_wall_s"].items():
            lines.append(f"- {k}: {v:.1f} s")
    for note in report.get("skipped", []):
        lines.append(f"- skipped: {note}")
    return "\n".join(lines) + "\n"


def _print_row(r: dict[str, Any]) -> None:
    solver = (
        f"{r['solver_iterations']}/{r['ls_iterations']}"
        if r.get("solver_iterations") is not None
        else "-"
    )
    compile_s = f"{r['compile_s']:.1f}" if "compile_s" in r else "-"
    backend = f"{r['backend']}/{r['impl']}" if "impl" in r else r["backend"]
    print(
        f"{r['task']:15s} {backend:9s} solver {solver:6s} batch {r['batch']:6d} "
        f"compile {compile_s:>6s}s  {r['env_steps_per_s']:12,.0f} env-steps/s",
        flush=True,
    )


def main() -> None:
    """Command line: see the module docstring."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tasks", default=",".join(TASKS))
    p.add_argument("--batch-sizes", default="16,64")
    p.add_argument(
        "--solvers",
        default="4/8,100/50",
        help="iterations/ls_iterations[:steps],... (a :steps suffix sets that solver's length)",
    )
    p.add_argument("--steps", type=int, default=100)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--precision", default="float32", choices=("float32", "float64"))
    p.add_argument("--gym-steps", type=int, default=5000)
    p.add_argument("--native-steps", type=int, default=200)
    p.add_argument("--native-batch", type=int, default=64)
    p.add_argument("--native-threads", type=int, default=None)
    p.add_argument(
        "--compile-workers", type=int, default=1, help="programs of a task compiled at once"
    )
    p.add_argument("--out", default="default")
    p.add_argument(
        "--impls", default=",".join(IMPLS), help="physics implementations: jax,warp (or one)"
    )
    p.add_argument(
        "--warp-on-overflow",
        default="raise",
        choices=("raise", "terminate"),
        help="MuJoCo Warp's overflow handling (raise: a per-step lax.cond; terminate: none)",
    )
    a = p.parse_args()
    try:
        solvers = parse_solvers(a.solvers, a.steps)
    except ValueError as e:
        p.error(str(e))
    if a.precision == "float64":
        import jax

        jax.config.update("jax_enable_x64", True)
    run(
        tasks=tuple(a.tasks.split(",")),
        batch_sizes=tuple(int(b) for b in a.batch_sizes.split(",")),
        solvers=solvers,
        steps=a.steps,
        repeats=a.repeats,
        precision=a.precision,
        gym_steps=a.gym_steps,
        native_steps=a.native_steps,
        native_batch=a.native_batch,
        native_threads=a.native_threads,
        compile_workers=a.compile_workers,
        out=a.out,
        impls=tuple(a.impls.split(",")),
        warp_on_overflow=a.warp_on_overflow,
    )


if __name__ == "__main__":
    main()
