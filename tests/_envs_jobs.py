"""Background subprocess jobs of the environment tests (started once, shared by the modules).

MJX compilation dominates the environment tests, so every job that compiles physics runs in
its own Python subprocess at the lowest CPU priority, all started when collection selects a
test of a module that sets `USES_ENV_JOBS` (`tests/conftest.py`, which also runs those tests
last), and collected when a test needs its result: the jobs fill the CPU that the other tests
leave idle, and float64 (JAX_ENABLE_X64=1) stays out of the pytest process.

Warp compiles its kernels on first use into a disk cache (`WARP_CACHE_PATH`, one per test run,
set by `tests/conftest.py`), so the jobs that run MuJoCo Warp wait for the first of them,
which compiles the kernels (at a higher priority than the other jobs, since four wait on it),
and then start together and load them: started with it, each would compile the same kernels.
Every other job starts at once.

Jobs:
    ("parity", task, precision, impl): `tests/_envs_oracle.py TASK PRECISION` (one vmapped
        `reset_to` + one vmapped `step` vs Gymnasium; float64 adds the open-loop episodes),
        for impl "jax" in both precisions and "warp" (MuJoCo Warp, float32 only).
    ("warp",): `tests/_envs_warp.py` (MuJoCo Warp's buffers: overflow errors, state layout).
    ("es",): brax's ES trainer, one tiny epoch on HalfCheetah-v5, then one evaluation. One
        of each, because brax 0.14.2 compiles its epoch and its evaluator a second time when
        fed the epoch's output, which carries an explicit mesh sharding the initial state
        lacks (JAX_EXPLAIN_CACHE_MISSES=1 shows it): each second compile of the MJX physics
        costs about as much CPU as the first.
    ("bench",): `benchmarks/env_throughput.run` at tiny size, both physics implementations.

Compilation: "es" and "bench" compile without LLVM's optimizations
(`--xla_backend_optimization_level=0`), which halves XLA's compile time of the MJX physics on
the CPU. XLA optimizes the same program either way; only the machine code differs, in speed
and in float rounding. Those two jobs check that brax's trainer and the benchmark run on the
tasks and return sane values, never a figure that rounding could move. The parity jobs
compare numbers with Gymnasium, so they compile as a user's program does (at the default
level: the unoptimized float64 episodes would also run several times slower).
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
TASKS = ("HalfCheetah-v5", "Hopper-v5", "Walker2d-v5")
TIMEOUT_S = 1200

_ES_CODE = """
import json, time
import jax
from brax.training.agents.es import train as es
from mbeann_jax import envs
env = envs.make("HalfCheetah-v5")
t0 = time.perf_counter()
progress = []
# num_timesteps=1: brax runs epochs until its count of steps taken reaches it, so one epoch.
make_policy, params, metrics = es.train(
    environment=env, num_timesteps=1, episode_length=8, population_size=4,
    num_eval_envs=4, num_evals=1, seed=0,
    progress_fn=lambda step, m: progress.append((int(step), float(m["eval/episode_reward"]))),
)
policy = make_policy(params)
action, _ = policy(jax.numpy.zeros(env.observation_size), jax.random.PRNGKey(0))
print("RESULT " + json.dumps({"progress": progress, "action_shape": list(action.shape),
      "seconds": time.perf_counter() - t0}))
"""

_BENCH_CODE = """
import json, sys
sys.path.insert(0, "benchmarks")
import env_throughput
res = env_throughput.run(tasks=("HalfCheetah-v5",), batch_sizes=(2,), solvers=((4, 8),),
                         steps=4, repeats=1, gym_steps=50, native_steps=20, out=None,
                         impls=("jax", "warp"))
print("RESULT " + json.dumps(res))
"""

Key = tuple[str, ...]
_UNOPTIMIZED = "--xla_backend_optimization_level=0"


@dataclasses.dataclass
class _Job:
    """One job: its command line, and (once it ended) its exit status and output."""

    args: list[str]
    x64: bool = False
    optimize: bool = True
    nice: int = 19  # the lowest CPU priority: the tests beside the job keep theirs
    proc: subprocess.Popen | None = None
    returncode: int | None = None
    stdout: str = ""
    stderr: str = ""
    ended: threading.Event = dataclasses.field(default_factory=threading.Event)

    def start(self) -> None:
        env = dict(os.environ)
        env["JAX_ENABLE_X64"] = "1" if self.x64 else "0"
        env["JAX_PLATFORMS"] = env.get("JAX_PLATFORMS", "cpu")
        env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")])
        if not self.optimize:
            env["XLA_FLAGS"] = " ".join([env.get("XLA_FLAGS", ""), _UNOPTIMIZED]).strip()
        nice = shutil.which("nice")
        self.proc = subprocess.Popen(
            [*([nice, "-n", str(self.nice)] if nice else []), sys.executable, *self.args],
            cwd=ROOT,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )

    def finish(self) -> None:
        """Wait for the process (killed after `TIMEOUT_S`), keep its output, mark it ended."""
        assert self.proc is not None
        try:
            self.stdout, self.stderr = self.proc.communicate(timeout=TIMEOUT_S)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.stdout, self.stderr = self.proc.communicate()
            self.stderr += f"\n(killed after {TIMEOUT_S} s)"
        self.returncode = self.proc.returncode
        self.ended.set()

    def start_in_background(self) -> None:
        """Start the process and wait for it in a thread (`ended` tells when it is done)."""
        self.start()
        threading.Thread(target=self.finish, daemon=True).start()


_JOBS: dict[Key, _Job] = {}
_RESULTS: dict[Key, dict[str, Any]] = {}


def _after(first: _Job, then: list[_Job]) -> None:
    first.start()
    first.finish()
    for job in then:
        job.start_in_background()


def start_all() -> None:
    """Start every job once (a no-op when already started in this process)."""
    if _JOBS:
        return
    oracle = str(ROOT / "tests" / "_envs_oracle.py")
    warp = json.dumps({"impl": "warp"})
    for task in TASKS:
        _JOBS[("parity", task, "float32", "jax")] = _Job([oracle, task, "float32"])
        _JOBS[("parity", task, "float64", "jax")] = _Job([oracle, task, "float64"], x64=True)
    _JOBS[("es",)] = _Job(["-c", _ES_CODE], optimize=False)
    for job in _JOBS.values():
        job.start_in_background()
    warp_jobs = {
        ("parity", task, "float32", "warp"): _Job([oracle, task, "float32", warp]) for task in TASKS
    }
    warp_jobs[("warp",)] = _Job([str(ROOT / "tests" / "_envs_warp.py")])
    warp_jobs[("bench",)] = _Job(["-c", _BENCH_CODE], optimize=False)
    _JOBS.update(warp_jobs)
    first, *then = warp_jobs.values()
    first.nice = 10
    threading.Thread(target=_after, args=(first, then), daemon=True).start()


def stop_all() -> None:
    """Kill every job still running (the test run ended or was interrupted)."""
    for job in _JOBS.values():
        if job.proc is not None and job.proc.poll() is None:
            job.proc.kill()


def result(*key: str) -> dict[str, Any]:
    """Wait for one job and return its `RESULT` JSON (raises with its stderr on failure)."""
    start_all()
    if key not in _RESULTS:
        job = _JOBS[key]
        job.ended.wait()
        lines = [ln for ln in job.stdout.splitlines() if ln.startswith("RESULT ")]
        if job.returncode != 0 or not lines:
            raise RuntimeError(
                f"job {key} failed (exit {job.returncode}):\n{job.stdout[-2000:]}\n"
                f"{job.stderr[-4000:]}"
            )
        _RESULTS[key] = json.loads(lines[-1][len("RESULT ") :])
    return _RESULTS[key]
