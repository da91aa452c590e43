"""Background subprocess jobs of the environment tests (started once, shared by the modules).

MJX compilation dominates the environment tests, so every job that compiles physics runs in
its own Python subprocess at the lowest CPU priority, all started together when collection
selects a test of a module that sets `USES_ENV_JOBS` (`tests/conftest.py`, which also runs
those tests last), and collected when a test needs its result: the jobs fill the CPU that the
other tests leave idle, and float64 (JAX_ENABLE_X64=1) stays out of the pytest process.

Jobs:
    ("parity", task, precision, impl): `tests/_envs_oracle.py TASK PRECISION` (one vmapped
        `reset_to` + one vmapped `step` vs Gymnasium; float64 adds the open-loop episodes),
        for impl "jax" in both precisions and "warp" (MuJoCo Warp, float32 only).
    ("warp",): `tests/_envs_warp.py` (MuJoCo Warp's buffers: overflow errors, state layout).
    ("es",): brax's ES trainer, one tiny epoch on HalfCheetah-v5, evaluated before and after.
        One epoch, because brax 0.14.2 compiles its epoch (and its evaluator) a second time
        when fed its own output: that output carries an explicit mesh sharding the initial
        state lacks (JAX_EXPLAIN_CACHE_MISSES=1 shows it). With three epochs this job took
        ~190 s alone on a 2-core CPU, ~40 s of it the epoch's second compile; the evaluator's
        second compile remains.
    ("bench",): `benchmarks/env_throughput.run` at tiny size, both physics implementations.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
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
make_policy, params, metrics = es.train(
    environment=env, num_timesteps=2 * 4 * 8, episode_length=8, population_size=4,
    num_eval_envs=4, num_evals=2, seed=0,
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

_JOBS: dict[tuple[str, ...], subprocess.Popen] = {}
_RESULTS: dict[tuple[str, ...], dict[str, Any]] = {}


def _spawn(key: tuple[str, ...], args: list[str], x64: bool = False) -> None:
    env = dict(os.environ)
    env["JAX_ENABLE_X64"] = "1" if x64 else "0"
    env["JAX_PLATFORMS"] = env.get("JAX_PLATFORMS", "cpu")
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")])
    nice = shutil.which("nice")  # the lowest CPU priority: the tests beside it keep theirs
    _JOBS[key] = subprocess.Popen(
        [*([nice, "-n", "19"] if nice else []), sys.executable, *args],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def start_all() -> None:
    """Start every job once (a no-op when already started in this process)."""
    if _JOBS:
        return
    oracle = str(ROOT / "tests" / "_envs_oracle.py")
    warp = json.dumps({"impl": "warp"})
    for task in TASKS:
        _spawn(("parity", task, "float32", "jax"), [oracle, task, "float32"])
        _spawn(("parity", task, "float64", "jax"), [oracle, task, "float64"], x64=True)
        _spawn(("parity", task, "float32", "warp"), [oracle, task, "float32", warp])
    _spawn(("warp",), [str(ROOT / "tests" / "_envs_warp.py")])
    _spawn(("es",), ["-c", _ES_CODE])
    _spawn(("bench",), ["-c", _BENCH_CODE])


def result(*key: str) -> dict[str, Any]:
    """Wait for one job and return its `RESULT` JSON (raises with its stderr on failure)."""
    start_all()
    if key not in _RESULTS:
        proc = _JOBS[key]
        stdout, stderr = proc.communicate(timeout=TIMEOUT_S)
        lines = [ln for ln in stdout.splitlines() if ln.startswith("RESULT ")]
        if proc.returncode != 0 or not lines:
            raise RuntimeError(
                f"job {key} failed (exit {proc.returncode}):\n{stdout[-2000:]}\n{stderr[-4000:]}"
            )
        _RESULTS[key] = json.loads(lines[-1][len("RESULT ") :])
    return _RESULTS[key]
