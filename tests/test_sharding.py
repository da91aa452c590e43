"""Scale-out: evaluation sharded over devices, and multi-process runs of trial shares.

The device tests run in subprocesses: ``--xla_force_host_platform_device_count=4`` must be set
before JAX starts, and the pytest process keeps its single device.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import pytest

from mbeann_jax.evaluation.rollout import pad_batch, select_devices
from mbeann_jax.runs import distributed

ROOT = Path(__file__).resolve().parents[1]

TOY = (
    'presets.paper("PointReach-v0", "split-mbeann", population={pop}, generations=3, '
    'episode_steps=30, chunk_steps=10, calc_obstat_prob=0.5, backend="mjx")'
)


def _python(code: str, env: dict[str, str] | None = None, timeout: float = 120) -> str:
    full = dict(os.environ)
    full.pop("XLA_FLAGS", None)
    full["JAX_PLATFORMS"] = "cpu"
    full.update(env or {})
    proc = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)],
        env=full,
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc.stdout.strip().splitlines()[-1]


# ---------------------------------------------------------------------- pure helpers


def test_trial_share_partitions_trials_into_balanced_contiguous_blocks():
    for trials in (1, 2, 5, 7, 30):
        for n in (1, 2, 3, 4, 8):
            shares = [distributed.trial_share(trials, p, n) for p in range(n)]
            flat = [k for s in shares for k in s]
            assert flat == list(range(trials))  # disjoint, complete, in order
            sizes = [len(s) for s in shares]
            assert max(sizes) - min(sizes) <= 1
            assert sizes == sorted(sizes, reverse=True)
    assert distributed.trial_share(5, 1, 2) == range(3, 5)
    assert len(distributed.trial_share(2, 3, 4)) == 0
    with pytest.raises(ValueError, match="process_id 2 must be in"):
        distributed.trial_share(4, 2, 2)
    with pytest.raises(ValueError, match="trials"):
        distributed.trial_share(0, 0, 1)


def test_initialize_from_env_single_process_and_errors():
    assert distributed.initialize_from_env({}) == (0, 1)
    assert distributed.initialize_from_env({"JAX_NUM_PROCESSES": "1"}) == (0, 1)
    with pytest.raises(ValueError, match="JAX_COORDINATOR_ADDRESS and JAX_PROCESS_ID"):
        distributed.initialize_from_env({"JAX_NUM_PROCESSES": "2"})
    with pytest.raises(ValueError, match=r"JAX_PROCESS_ID=2 must be in \[0, 2\)"):
        distributed.initialize_from_env(
            {
                "JAX_NUM_PROCESSES": "2",
                "JAX_PROCESS_ID": "2",
                "JAX_COORDINATOR_ADDRESS": "127.0.0.1:1",
            }
        )
    with pytest.raises(ValueError, match="JAX_NUM_PROCESSES must be an integer"):
        distributed.initialize_from_env({"JAX_NUM_PROCESSES": "two"})


def test_select_devices_and_padding():
    n = len(jax.local_devices())
    assert select_devices(None) == jax.local_devices()
    assert select_devices(1) == jax.local_devices()[:1]
    with pytest.raises(ValueError, match=rf"devices={n + 1} asked for, but only {n} cpu"):
        select_devices(n + 1)
    import numpy as np

    a = np.arange(6.0).reshape(3, 2)
    rec = np.array([True, True, True])
    pa, pr = pad_batch((a, rec), 4, record_index=1)
    assert pa.tolist() == [[0, 1], [2, 3], [4, 5], [4, 5]]
    assert pr.tolist() == [True, True, True, False]


def test_evaluator_key_depends_on_devices_for_mjx_only():
    from mbeann_jax import presets

    cfg = presets.paper("PointReach-v0", "split-mbeann", backend="mjx")
    key = cfg.eval_spec().evaluator_key()
    assert key != cfg.replace(devices=1).eval_spec().evaluator_key()
    native = presets.paper("Hopper-v5", "split-mbeann", backend="mujoco")
    key = native.eval_spec().evaluator_key()
    assert key == native.replace(devices=2).eval_spec().evaluator_key()


# ---------------------------------------------------------------------- 4 devices


def test_sharded_run_equals_single_device_run_and_is_placed_on_four_devices():
    # Two single-device references. (1) ``PerShard``: the batch cut into the same 4 padded
    # shards, each evaluated by the 1-device evaluator: every device of the sharded program
    # must compute exactly this, bitwise. (2) The plain 1-device run: XLA:CPU's elementwise
    # code rounds the vector body and the scalar tail differently (1 ulp, measured for exp and
    # norm), so the evaluator pads every device's shard to a multiple of 16 episodes; then the
    # plain run's history must be bitwise the sharded one's too.
    code = f"""
        import dataclasses, json
        import jax
        import numpy as np
        from mbeann_jax import presets
        from mbeann_jax.evaluation.registry import get_evaluator
        from mbeann_jax.evaluation.rollout import pad_batch
        from mbeann_jax.evaluation.types import EvalBatch, EvalResult
        from mbeann_jax.runs.evolution import run

        class PerShard:
            def __init__(self, ev, d):
                self.ev, self.d = ev, d
                self.task, self.backend = ev.task, ev.backend
                self.observation_size, self.action_size = ev.observation_size, ev.action_size
                self.n_compiles = 0

            def evaluate(self, batch, max_steps):
                pop, b = batch.population, len(batch)
                bp = -(-b // self.d) * self.d
                clip = np.full(b, np.inf) if batch.input_clip is None else batch.input_clip
                arrs = (pop.weights, pop.bias, pop.hidden_mask, batch.norm_mean,
                        batch.norm_std, batch.reset_seeds, batch.record_mask, clip)
                arrs = pad_batch(tuple(np.asarray(a) for a in arrs), bp, record_index=6)
                parts = []
                for i in range(self.d):
                    sl = slice(i * bp // self.d, (i + 1) * bp // self.d)
                    p = dataclasses.replace(
                        pop, weights=arrs[0][sl], bias=arrs[1][sl], hidden_mask=arrs[2][sl]
                    )
                    part = EvalBatch(p, *(a[sl] for a in arrs[3:]))
                    parts.append(self.ev.evaluate(part, max_steps))
                cat = {{
                    f: np.concatenate([getattr(r, f) for r in parts])[:b]
                    for f in ("returns", "lengths", "diverged", "obs_sum", "obs_sumsq",
                              "obs_count")
                }}
                return EvalResult(**cat, steps_run=max(r.steps_run for r in parts))

        assert jax.device_count() == 4
        out = {{}}
        for name, pop, trials in (("even", 4, 2), ("uneven", 5, 2)):
            cfg = {TOY.format(pop="pop")}
            one_ev = get_evaluator(cfg.replace(devices=1).eval_spec())
            shards = run(cfg, trials, 3, progress=False, evaluator=PerShard(one_ev, 4))
            plain = run(cfg.replace(devices=1), trials=trials, seed=3, progress=False)
            four = run(cfg, trials=trials, seed=3, progress=False)  # devices=None: all 4
            ev = get_evaluator(cfg.eval_spec())
            g0 = [r for r in four.evolution_rows() if r["generation"] == 0]
            p0 = [r for r in plain.evolution_rows() if r["generation"] == 0]
            out[name] = {{
                "same": shards.evolution_rows() == four.evolution_rows(),
                "rows": len(four.evolution_rows()),
                "gen0_best": [[r["best"] for r in g0], [r["best"] for r in p0]],
                "gen0_links": [[r["mean_links"] for r in g0], [r["mean_links"] for r in p0]],
                "plain_same": plain.evolution_rows() == four.evolution_rows(),
                "n_devices": ev.n_devices,
                "shapes": ev.compiled_shapes(),
                "one_shapes": one_ev.compiled_shapes(),
                "placement": ev.placement(),
                "one_placement": one_ev.placement(),
            }}
        import importlib.util
        spec = importlib.util.spec_from_file_location("bench", "benchmarks/generation.py")
        bench = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(bench)
        sweep = bench.run(tasks=("PointReach-v0",), trials=(1,), population=6, steps=20,
                          generations=2, ceiling=False, write=False, devices=(1, 4))
        out["sweep"] = [[c["devices"], c["batch"], c["scaling_efficiency"],
                         c["eval_env_steps_per_s"]] for c in sweep["cases"]]
        try:
            get_evaluator(cfg.replace(devices=5).eval_spec())
            out["error"] = None
        except ValueError as e:
            out["error"] = str(e)
        print(json.dumps(out))
    """
    res = json.loads(
        _python(code, {"XLA_FLAGS": "--xla_force_host_platform_device_count=4"}, timeout=150)
    )
    # Batches are padded to 16 episodes per device (LANE_MULTIPLE): 8 and 10 -> 64 on 4 devices.
    for name, batch, padded in (("even", 8, 64), ("uneven", 10, 64)):
        r = res[name]
        assert r["same"], f"{name}: sharded history differs from the per-shard single-device one"
        assert r["plain_same"], f"{name}: sharded history differs from the 1-device run"
        assert r["rows"] == 6
        (best4, best1), (links4, links1) = r["gen0_best"], r["gen0_links"]
        assert best4 == pytest.approx(best1, rel=1e-5, abs=1e-5)
        assert links4 == links1
        assert r["n_devices"] == 4
        assert padded in {b for _, b in r["shapes"]}
        assert all(b % 4 == 0 for _, b in r["shapes"]), r["shapes"]  # never unpadded
        assert batch not in {b for _, b in r["shapes"]} or batch == padded
        assert padded // 4 in {b for _, b in r["one_shapes"]}
        pl = r["placement"]
        assert len(pl["devices"]) == 4
        for group in ("inputs", "outputs"):
            for arr, info in pl[group].items():
                assert info["devices"] == [0, 1, 2, 3], (group, arr)
                if arr in ("max_steps", "steps_run"):
                    assert info["shape"] == info["shard_shape"] == []
                else:  # batch-leading: a quarter of the padded batch per device
                    assert info["shape"][0] == padded, (group, arr)
                    assert info["shard_shape"][0] == padded // 4, (group, arr)
                    assert info["shard_shape"][1:] == info["shape"][1:]
        one = r["one_placement"]["inputs"]["weights"]
        assert one["devices"] == [0] and one["shard_shape"] == one["shape"]
    print({name: res[name]["plain_same"] for name in ("even", "uneven")})
    assert "devices=5" in res["error"] and "only 4" in res["error"]
    (d1, b1, e1, r1), (d4, b4, e4, r4) = res["sweep"]
    assert (d1, d4, b1, b4) == (1, 4, 6, 6)
    assert e1 == 1.0 and e4 == pytest.approx(r4 / (4 * r1))


def test_episode_queue_sharded_over_two_devices_equals_one_device_lockstep():
    # 50 episodes padded to 64 on 2 devices (32 each: 32 real ones on the first, 18 on the
    # second); slots=20 rounds up to 32, 16 per device, each device its own queue.
    code = """
        import json
        import jax
        import numpy as np
        from mbeann_jax import presets
        from mbeann_jax.bridge.phenotype import transform
        from mbeann_jax.evaluation.types import EvalBatch, evaluate_batch
        from mbeann_jax.evaluation.registry import make_evaluator
        from mbeann_jax.genomes.genome import Genome

        assert jax.device_count() == 2
        cfg = presets.paper("PointReach-v0", "split-mbeann", chunk_steps=10, backend="mjx")
        rng = np.random.default_rng(1)
        e = 50
        genomes = [Genome.initial(6, 2, rng, std=float(rng.uniform(0.1, 3.0))) for _ in range(e)]
        batch = EvalBatch(
            transform(genomes, capacity=16),
            rng.normal(0.0, 0.1, (e, 6)).astype(np.float32),
            rng.uniform(0.5, 2.0, (e, 6)).astype(np.float32),
            rng.integers(0, 2**31, e).astype(np.uint32),
            np.arange(e) % 2 == 0,
            np.where(np.arange(e) % 3 == 0, np.inf, 5.0).astype(np.float32),
        )
        one = evaluate_batch(make_evaluator(cfg.eval_spec(devices=1, slots=e)), batch, 100)
        ev = make_evaluator(cfg.eval_spec(slots=20))
        two = evaluate_batch(ev, batch, 100)
        fields = ("returns", "lengths", "diverged", "obs_sum", "obs_sumsq", "obs_count")
        print(json.dumps({
            "same": {f: bool(np.array_equal(getattr(one, f), getattr(two, f))) for f in fields},
            "one_slots": one.slots, "slots": two.slots, "n_devices": ev.n_devices,
            "lengths": sorted(set(one.lengths.tolist())),
            "executed": two.executed_steps, "taken": two.env_steps,
            "steps_run": two.steps_run, "lock_executed": one.executed_steps,
            "weights": ev.placement()["inputs"]["weights"],
            "returns": ev.placement()["outputs"]["returns"],
        }))
    """
    res = json.loads(
        _python(code, {"XLA_FLAGS": "--xla_force_host_platform_device_count=2"}, timeout=150)
    )
    assert all(res["same"].values()), res["same"]
    assert res["one_slots"] is None and res["slots"] == 32 and res["n_devices"] == 2
    assert len(res["lengths"]) > 5  # mixed lengths, so the queues refill at different times
    assert res["taken"] <= res["executed"] <= res["steps_run"] * 32
    assert res["executed"] < res["lock_executed"]
    for info in (res["weights"], res["returns"]):
        assert info["devices"] == [0, 1] and info["shape"][0] == 64
        assert info["shard_shape"][0] == 32


def test_generation_benchmark_rejects_more_devices_than_visible():
    import importlib.util

    spec = importlib.util.spec_from_file_location("bench", ROOT / "benchmarks" / "generation.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    n = len(jax.local_devices())
    with pytest.raises(ValueError, match=f"asks for {n + 1} devices but {n} are visible"):
        bench.run(tasks=("PointReach-v0",), devices=(1, n + 1), write=False)


# ---------------------------------------------------------------------- 2 processes


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_process_run_equals_one_process_run(tmp_path):
    code = f"""
        import json, sys
        from mbeann_jax.runs import distributed
        p, n = distributed.initialize_from_env()
        import jax
        from mbeann_jax import presets
        cfg = {TOY.format(pop=5)}
        share, h = distributed.run_share(cfg, trials=3, seed=7, out=r"{tmp_path}", progress=False)
        print(json.dumps({{
            "p": p, "n": n, "count": jax.process_count(), "local": len(jax.local_devices()),
            "global": len(jax.devices()), "share": list(share),
            "rows": [h.evolution_rows(trial=j) for j in range(len(share))],
        }}))
    """
    port = _free_port()
    procs = []
    for p in range(2):
        env = dict(os.environ)
        env.pop("XLA_FLAGS", None)
        env.update(
            JAX_PLATFORMS="cpu",
            JAX_COORDINATOR_ADDRESS=f"127.0.0.1:{port}",
            JAX_NUM_PROCESSES="2",
            JAX_PROCESS_ID=str(p),
        )
        procs.append(
            subprocess.Popen(
                [sys.executable, "-c", textwrap.dedent(code)],
                env=env,
                cwd=ROOT,
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
            )
        )
    outs = []
    for proc in procs:
        stdout, stderr = proc.communicate(timeout=150)
        assert proc.returncode == 0, stderr[-3000:]
        outs.append(json.loads(stdout.strip().splitlines()[-1]))
    assert [o["p"] for o in outs] == [0, 1]
    assert all(o["n"] == o["count"] == 2 and o["global"] == 2 and o["local"] == 1 for o in outs)
    assert [o["share"] for o in outs] == [[0, 1], [2]]

    from mbeann_jax import presets
    from mbeann_jax.runs.evolution import run

    cfg = eval(TOY.format(pop=5), {"presets": presets})
    whole = run(cfg, trials=3, seed=7, progress=False)
    for o in outs:
        for j, k in enumerate(o["share"]):
            assert o["rows"][j] == json.loads(json.dumps(whole.evolution_rows(trial=k)))
    assert sorted(d.name for d in tmp_path.iterdir()) == ["process0", "process1"]
    rows = distributed.gather_rows(tmp_path)
    assert [(int(r["generation"]), int(r["trial"])) for r in rows] == [
        (g, k) for g in range(3) for k in range(3)
    ]
    best = {(r["generation"], r["trial"]): float(r["best"]) for r in whole}
    for r in rows:
        assert float(r["best"]) == pytest.approx(best[(int(r["generation"]), int(r["trial"]))])
