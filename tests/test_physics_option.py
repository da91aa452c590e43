"""The MJX physics option: the ``physics`` setting, ``--physics``, the benchmark dimension."""

from __future__ import annotations

import importlib.util
import json
import logging

import jax
import jax.numpy as jnp
import pytest
from benchmark_module import load_benchmark

from mbeann_jax import envs, presets, resume, run
from mbeann_jax.cli import build_parser
from mbeann_jax.evaluation import spec as evaluation_spec
from mbeann_jax.evaluation.mjx import MJXEvaluator


def test_physics_setting_default_and_validation() -> None:
    cfg = presets.paper("Hopper-v5", "mbeann", population=8)
    assert cfg.physics == "auto" and cfg.eval_spec().physics == "auto"
    mjx_spec = cfg.replace(backend="mjx").eval_spec()
    assert mjx_spec.resolved_physics == "jax"  # this CPU
    assert cfg.replace(physics="warp").eval_spec().physics == "warp"
    with pytest.raises(ValueError, match="unknown physics 'cuda'; choose one of"):
        cfg.replace(physics="cuda")
    # A record written before the setting existed ran MJX's JAX physics, and reads back so.
    record = {k: v for k, v in cfg.to_json().items() if k != "physics"}
    assert type(cfg).from_json(record).physics == "jax"
    assert type(cfg).from_json(cfg.to_json()).physics == "auto"


class _FakeGPU:
    platform = "gpu"
    device_kind = "NVIDIA H100 80GB HBM3"


def test_auto_physics_is_warp_on_an_nvidia_gpu_with_warp_lang(monkeypatch, caplog) -> None:
    assert evaluation_spec.resolve_physics("auto", "Hopper-v5") == "jax"  # the CPU
    assert evaluation_spec.resolve_physics("warp", "Hopper-v5") == "warp"
    monkeypatch.setattr(jax, "devices", lambda *a: [_FakeGPU()])
    monkeypatch.setattr(evaluation_spec, "_PHYSICS_SAID", set())
    caplog.set_level(logging.INFO, logger="mbeann_jax.evaluation")
    assert evaluation_spec.resolve_physics("auto", "Hopper-v5") == "warp"
    assert evaluation_spec.resolve_physics("auto", "PointReach-v0") == "jax"  # no MuJoCo model
    cfg = presets.paper("Hopper-v5", "mbeann", population=8, backend="mjx")
    assert cfg.resolved().physics == "warp" and cfg.physics == "auto"
    assert cfg.replace(physics="jax").resolved().physics == "jax"
    real_find_spec = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda n, *a: None if n == "warp" else real_find_spec(n, *a)
    )
    assert evaluation_spec.resolve_physics("auto", "Walker2d-v5") == "jax"
    said = [r.getMessage() for r in caplog.records]
    assert said == [
        "physics auto: MuJoCo Warp on NVIDIA H100 80GB HBM3",
        "physics auto: MJX's JAX physics on NVIDIA H100 80GB HBM3: warp-lang is not installed "
        "(pip install 'mbeann-jax[gpu]' runs MuJoCo Warp, several times faster)",
    ]
    assert evaluation_spec.resolve_physics("auto", "Walker2d-v5") == "jax"
    assert len(caplog.records) == 2  # said once per process


def test_a_run_records_the_physics_it_resolved_to(tmp_path) -> None:
    cfg = presets.paper(
        "Hopper-v5", "mbeann", population=4, generations=2, episode_steps=5, backend="mujoco"
    )
    out = tmp_path / "r"
    history = run(cfg, trials=1, seed=0, out=out, callback=lambda generation: True)
    saved = json.loads((out / "config.json").read_text())["config"]
    assert cfg.physics == "auto" and saved["physics"] == "jax"
    resumed = resume(out)  # the recorded physics, not "auto" again
    assert len(resumed.rows) == 2 and history.rows[0] == resumed.rows[0]
    assert run(cfg, trials=1, seed=0, out=out, resume=True).rows == resumed.rows


def _dot_precisions(jaxpr) -> list:
    """The precision of every dot_general in a jaxpr and its sub-jaxprs."""
    found = []
    for eqn in jaxpr.eqns:
        if eqn.primitive.name == "dot_general":
            found.append(eqn.params["precision"])
        for sub in jax.core.subjaxprs(eqn) if hasattr(jax.core, "subjaxprs") else ():
            found += _dot_precisions(sub)
        for v in eqn.params.values():
            inner = getattr(v, "jaxpr", None)
            if inner is not None and hasattr(inner, "eqns"):
                found += _dot_precisions(inner)
            elif hasattr(v, "eqns"):
                found += _dot_precisions(v)
    return found


def test_physics_traces_at_full_float32_precision() -> None:
    """On NVIDIA GPUs JAX's default float32 matmul is TF32; the physics asks for full float32
    while it is traced, and leaves the caller's own code alone (the network's sums are
    element-wise products in a fixed order, no matrix product)."""
    highest = (jax.lax.Precision.HIGHEST, jax.lax.Precision.HIGHEST)
    env = envs.make("Hopper-v5")
    state = jax.eval_shape(env.reset, jax.ShapeDtypeStruct((2,), jnp.uint32))
    action = jnp.zeros(env.action_size)
    step = jax.make_jaxpr(env.step)(state, action).jaxpr
    reset = jax.make_jaxpr(env.reset_to)(jnp.zeros(6), jnp.zeros(6)).jaxpr
    for jaxpr in (step, reset):
        precisions = _dot_precisions(jaxpr)
        assert precisions and all(p == highest for p in precisions), set(precisions)
    # the caller's own matrix products keep JAX's default
    mine = jax.make_jaxpr(lambda a: a @ a)(jnp.ones((2, 2))).jaxpr
    assert _dot_precisions(mine) == [None]


def test_physics_is_part_of_the_mjx_evaluator_key_only() -> None:
    spec = presets.paper("Hopper-v5", "mbeann", population=8, backend="mjx").eval_spec()
    warp = spec.replace(physics="warp")
    assert spec.evaluator_key() != warp.evaluator_key()
    assert spec.batch_key() != warp.batch_key()
    native = spec.replace(backend="mujoco")
    assert native.evaluator_key() == native.replace(physics="warp").evaluator_key()


def test_evaluator_builds_the_warp_env() -> None:
    cfg = presets.paper("Walker2d-v5", "mbeann", population=8, backend="mjx", physics="warp")
    ev = MJXEvaluator(cfg.eval_spec())  # builds the env and the (unjitted) programs only
    assert ev.env.impl == "warp" and ev.observation_size == 17


@pytest.mark.parametrize("command", ["run", "experiment"])
def test_cli_physics_flag(command: str) -> None:
    args = ["--task", "Hopper-v5"] + (["--algorithm", "mbeann"] if command == "run" else [])
    parsed = build_parser().parse_args([command, *args, "--physics", "warp"])
    assert parsed.physics == "warp"
    assert build_parser().parse_args([command, *args]).physics is None
    with pytest.raises(SystemExit):
        build_parser().parse_args([command, *args, "--physics", "cuda"])


def test_generation_benchmark_physics_dimension() -> None:
    bench = load_benchmark("generation")
    result = bench.run(
        tasks=("PointReach-v0",),
        trials=(1,),
        population=4,
        steps=5,
        generations=2,
        ceiling=False,
        write=False,
        physics=("jax", "warp"),
    )
    (case,) = result["cases"]
    assert case["physics"] == "jax" and case["backend"] == "mjx"
    assert result["skipped"] == ["PointReach-v0 K=1 warp: no MuJoCo Warp physics"]
    with pytest.raises(ValueError, match="physics must be"):
        bench.run(tasks=("PointReach-v0",), trials=(1,), physics=("cuda",), write=False)
