"""Smoke tests of ``benchmarks/throughput.py`` at tiny size (the MJX parts on the toy task)."""

from __future__ import annotations

import json
import math

import pytest
from benchmark_module import load_benchmark

throughput = load_benchmark("throughput")
machine_info = load_benchmark("machine_info")

GYMNASIUM_MODEL = {
    "physics": "mujoco",
    "solver_iterations": 100,
    "ls_iterations": 50,
    "precision": "float64",
}
"""What ``gymnasium.make`` and the native backend step by default: Gymnasium's own model."""


def test_mjx_and_ceiling_on_the_toy_task(tmp_path):
    """Ours and the bare ceiling run the same batch and steps; files are written."""
    result = throughput.run(
        tasks=["PointReach-v0"],
        trials=[1],
        population=6,
        steps=20,
        repeats=1,
        grow_generations=3,
        tag="smoke",
        out_dir=str(tmp_path),
        command="pytest",
        verbose=False,
    )
    entry = result["tasks"]["PointReach-v0"]
    m, c = entry["mjx"]["1"], entry["ceiling"]["1"]
    assert m["batch"] == 6 and c["batch"] == 6
    assert 1 <= m["best"]["steps_run"] <= 20
    assert c["steps"] == m["best"]["steps_run"]
    assert c["executed_env_steps"] == 6 * m["best"]["steps_run"]
    assert m["best"]["env_steps"] <= c["executed_env_steps"]
    assert m["genome_episodes_per_s"] > 0 and m["env_steps_per_s"] > 0
    assert 0 < c["fraction_of_ceiling"] and math.isfinite(c["fraction_of_ceiling"])
    assert m["generation_seconds"] >= m["best"]["eval_seconds"] > 0
    assert m["best"]["compile_seconds"] == 0.0  # compiled ahead of time, not in the timing
    # the toy task has no Gymnasium twin: no reference, no native
    assert "reference" not in entry and "native" not in entry
    # The record names the physics it stepped: the toy task is JAX code, no MuJoCo solver.
    assert entry["physics"] == {
        "mjx": {
            "physics": "jax",
            "solver_iterations": None,
            "ls_iterations": None,
            "precision": "float32",
        }
    }
    proj = entry["projections"]["mjx[K=1]"]
    assert proj["measured"]["scaled"] and proj["measured"]["hours"] > 0
    data = json.loads((tmp_path / "throughput_smoke.json").read_text())
    assert data["command"] == "pytest" and data["finished"]
    assert data["machine"]["device_kind"]
    md = (tmp_path / "throughput_smoke.md").read_text()
    assert "bare MJX ceiling" in md and "REDUCED" in md
    assert "physics (solver / line-search iterations, precision): mjx jax None/None" in md


def test_reference_and_native_without_mjx(tmp_path):
    """The pyMBEANN way (serial and pool) and the native backend, with projections."""
    result = throughput.run(
        tasks=["Hopper-v5"],
        trials=[1],
        population=4,
        steps=15,
        repeats=1,
        grow_generations=2,
        mjx=False,
        reference_genomes=2,
        processes=1,
        tag="smoke2",
        out_dir=str(tmp_path),
        verbose=False,
    )
    entry = result["tasks"]["Hopper-v5"]
    ref = entry["reference"]
    assert set(ref) == {"1p"}  # processes=1: the pool row has the same key
    assert ref["1p"]["genomes"] == 2 and 2 <= ref["1p"]["env_steps"] <= 30
    nat = entry["native"]["1"]
    assert nat["batch"] == 4 and 4 <= nat["best"]["env_steps"] <= 60
    proj = entry["projections"]
    assert set(proj["reference[1p]"]) == {"measured", "full"}
    full = proj["reference[1p]"]["full"]
    assert full["mean_length"] == 1000
    assert (
        full["seconds_per_generation"]
        >= proj["reference[1p]"]["measured"]["seconds_per_generation"] * 0.999
    )
    assert "speedups" in proj and not proj["speedups"]  # no MJX measured
    # Both ways step Gymnasium's model, as recorded (no solver override was given).
    assert entry["physics"] == {"reference": GYMNASIUM_MODEL, "native": GYMNASIUM_MODEL}
    saved = json.loads((tmp_path / "throughput_smoke2.json").read_text())
    assert saved["tasks"]["Hopper-v5"]["physics"] == entry["physics"]


def test_physics_of_reads_what_each_way_steps():
    """``machine_info.physics_of``: the fields every benchmark record names its physics by."""
    import gymnasium

    from mbeann_jax.envs.native import NativeBatchEnv
    from mbeann_jax.evaluation.registry import get_evaluator
    from mbeann_jax.evaluation.spec import EvalSpec

    physics_of = machine_info.physics_of
    assert physics_of(None) == machine_info.NO_PHYSICS
    env = gymnasium.make("Hopper-v5")
    assert physics_of(env) == GYMNASIUM_MODEL
    env.close()
    native = NativeBatchEnv("Hopper-v5", 2, threads=1, solver_iterations=7)
    assert physics_of(native) == {**GYMNASIUM_MODEL, "solver_iterations": 7}
    evaluator = get_evaluator(
        EvalSpec("Hopper-v5", backend="mujoco", env_options={"ls_iterations": 9})
    )
    assert physics_of(evaluator) == {**GYMNASIUM_MODEL, "ls_iterations": 9}

    class MjxLike:  # the attributes an MJX task has (``envs.make``), without building one
        impl, solver_iterations, ls_iterations, precision = "warp", 4, 8, "float32"

    assert physics_of(MjxLike()) == {
        "physics": "warp",
        "solver_iterations": 4,
        "ls_iterations": 8,
        "precision": "float32",
    }


def test_bad_arguments():
    with pytest.raises(ValueError, match="trials"):
        throughput.run(tasks=["PointReach-v0"], trials=[0], out_dir=None, verbose=False)
    with pytest.raises(ValueError, match="population"):
        throughput.run(tasks=["PointReach-v0"], population="big", out_dir=None, verbose=False)
