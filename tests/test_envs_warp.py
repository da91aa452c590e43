"""MuJoCo Warp physics of the MJX tasks (`envs.make(name, impl="warp")`).

Parity with Gymnasium is in `test_envs_parity.py` (the same one-step checks as the JAX
implementation). Here: options and their errors (no compilation) and the
`("warp",)` job (`tests/_envs_warp.py`): buffer overflows raise or terminate, never silently,
and the batched state is a plain batch-leading pytree. warp-lang is a dev dependency: these
tests fail (they are not skipped) where it is missing.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import _envs_jobs
import pytest
from benchmark_module import load_benchmark

from mbeann_jax import envs
from mbeann_jax.envs.tasks import TASK_NAMES
from mbeann_jax.envs.warp_physics import WARP_CAPACITY

ROOT = Path(__file__).resolve().parents[1]


USES_ENV_JOBS = True  # tests/conftest.py starts the jobs early and runs these tests last


def test_warp_is_installed() -> None:
    import warp

    assert warp.config.version == "1.18.0", "install the dev extra: pip install -e '.[dev]'"


def test_default_impl_is_jax_and_options() -> None:
    env = envs.make("Hopper-v5")
    assert env.impl == "jax" and env.nconmax is None and env.sys.impl.value == "jax"
    for name in TASK_NAMES:
        w = envs.make(name, impl="warp")
        assert w.impl == "warp" and w.sys.impl.value == "warp"
        assert (w.nconmax, w.njmax) == WARP_CAPACITY[name]
        assert w.on_overflow == "raise" and "impl='warp'" in repr(w)
        assert w.observation_size == envs.make(name).observation_size
    w = envs.make("Walker2d-v5", impl="warp", nconmax=3, njmax=9, on_overflow="terminate")
    assert (w.nconmax, w.njmax, w.on_overflow) == (3, 9, "terminate")


def test_option_errors() -> None:
    with pytest.raises(ValueError, match="impl must be one of"):
        envs.make("Hopper-v5", impl="cuda")
    with pytest.raises(ValueError, match="nconmax, on_overflow: only for impl='warp'"):
        envs.make("Hopper-v5", nconmax=4, on_overflow="raise")
    with pytest.raises(ValueError, match="float32 only"):
        envs.make("Hopper-v5", impl="warp", precision="float64")
    with pytest.raises(ValueError, match="must be >= 1"):
        envs.make("Hopper-v5", impl="warp", njmax=0)
    with pytest.raises(ValueError, match="on_overflow must be one of"):
        envs.make("Hopper-v5", impl="warp", on_overflow="ignore")
    with pytest.raises(ValueError, match="its options are:.*impl, nconmax, njmax, on_overflow"):
        envs.make("Hopper-v5", nconmx=4)


def test_capacities_follow_the_committed_measurement() -> None:
    # WARP_CAPACITY is twice the largest count measured (results/warp_capacity.json), capped
    # at the geometric bound, and at least the broadphase's pairs per world (they share the
    # contact buffer).
    from mujoco.mjx.third_party.mujoco_warp._src.types import OverflowType

    buffer_bits = OverflowType.ALL & ~(OverflowType.ITERATIONS | OverflowType.LS_ITERATIONS)
    capacity = load_benchmark("warp_capacity")
    data = json.loads((ROOT / "benchmarks" / "results" / "warp_capacity.json").read_text())
    for name in TASK_NAMES:
        r = data["tasks"][name]
        assert r["geometric_bound"] == capacity.geometric_bound(name)
        ncon = max(r["c_mujoco"]["ncon_max"], r["warp"]["ncon_max"])
        nefc = max(r["c_mujoco"]["nefc_max"], r["warp"]["nefc_max"])
        chosen = capacity.chosen_capacity(ncon, nefc, r["geometric_bound"])
        assert chosen == WARP_CAPACITY[name] == (r["chosen"]["nconmax"], r["chosen"]["njmax"])
        assert WARP_CAPACITY[name][0] >= r["geometric_bound"]["pairs"]
        assert r["c_mujoco"]["physics_steps"] >= 400_000
        assert r["warp"]["overflow_flags"] & buffer_bits == 0  # measured at 64 / 256 per world


def test_warp_without_warp_lang_says_how_to_install() -> None:
    code = (
        "import sys; sys.modules['warp'] = None\n"
        "from mbeann_jax import envs\n"
        "try:\n"
        "    envs.make('Hopper-v5', impl='warp')\n"
        "except ImportError as e:\n"
        "    print(e)\n"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True
    )
    assert "pip install 'mujoco-mjx[warp]'" in proc.stdout


def test_overflow_raises_with_the_capacities_in_the_message() -> None:
    res = _envs_jobs.result("warp")["overflow"]
    assert res["raise_type"] == "JaxRuntimeError"
    msg = res["raise_message"]
    assert msg.startswith("WarpCapacityError: Hopper-v5: MuJoCo Warp buffer overflow")
    assert "nconmax=1 contacts and njmax=4 constraint rows per world" in msg
    assert "NARROWPHASE" in msg and "NEFC" in msg and "in 16 world(s)" in msg


def test_overflow_terminate_keeps_the_previous_state() -> None:
    res = _envs_jobs.result("warp")["overflow"]
    n = 16
    assert res["terminate_overflow"] == [1.0] * n
    assert res["terminate_diverged"] == [1.0] * n
    assert res["terminate_done"] == [1.0] * n
    assert res["terminate_reward"] == [0.0] * n
    assert res["terminate_state_kept"]


def test_batched_state_is_a_batch_leading_pytree() -> None:
    res = _envs_jobs.result("warp")["layout"]
    assert res["leading_dims"] == [16] and not res["scalar_leaves"]
    assert res["same_structure"]
    assert res["frozen_step_finite"] and res["frozen_lanes_kept"]
    assert res["unbatched_matches_lane0"] <= 1e-5


@pytest.mark.parametrize("task", _envs_jobs.TASKS)
def test_no_overflow_on_the_parity_states(task: str) -> None:
    res = _envs_jobs.result("parity", task, "float32", "warp")
    assert res["overflow_lanes"] == 0 and res["diverged_oracle_lanes"] == 0


def test_solver_iteration_limit_is_not_an_overflow() -> None:
    res = _envs_jobs.result("warp")["iteration_limit"]
    assert res["iteration_limit_lanes"] == 16  # MuJoCo Warp's own flag, on every lane
    assert res["overflow_lanes"] == 0 and res["diverged_lanes"] == 0


def test_kernel_cache_outside_the_repository() -> None:
    cache = Path(_envs_jobs.result("warp")["kernel_cache_dir"]).resolve()
    assert ROOT not in cache.parents and cache != ROOT


def test_env_throughput_benchmark_runs_both_impls() -> None:
    res = _envs_jobs.result("bench")
    mjx = [r for r in res["results"] if r["backend"] == "mjx"]
    assert sorted(r["impl"] for r in mjx) == ["jax", "warp"]
    for r in mjx:
        assert r["finite"] and r["env_steps_per_s"] > 0 and r["compile_s"] > 0
        assert r["first_run_s"] > 0
    assert set(res["compile_wall_s"]) == {"HalfCheetah-v5/jax", "HalfCheetah-v5/warp"}
    table = load_benchmark("env_throughput").markdown(res)
    assert "| HalfCheetah-v5 | 4/8 | 2 | 4 |" in table and "warp / jax" in table
