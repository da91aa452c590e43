"""Contact and constraint counts per world: the measurement behind the MuJoCo Warp capacities.

MuJoCo Warp allocates fixed buffers per world, ``nconmax`` contacts and ``njmax`` constraint
rows (``envs.warp_physics.WARP_CAPACITY``). C MuJoCo (float64, Gymnasium's model, the env's solver
iterations) plays long episodes from Gymnasium's reset noise under several action families
(uniform, held, bang-bang, sinusoids, beyond the control range, zero), falls not reset, and
counts ``ncon`` and ``nefc`` after every physics step. ``chosen_capacity`` is twice the largest
count, capped at ``geometric_bound`` (no state can exceed it) and never below the broadphase's
pairs per world. With ``--warp`` the same runs on
a smaller sample with MuJoCo Warp itself (one batch of worlds, capacities far above the
counts), also counting the broadphase's candidate pairs, which share the contact buffer. Each
count names the physics it stepped (``machine_info.physics_of``); results go to
``benchmarks/results/warp_capacity.json``.

Example::

    python benchmarks/warp_capacity.py --episodes 20 --steps 1000 --warp
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from machine_info import cpu_model, physics_of  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
TASKS = ("HalfCheetah-v5", "Hopper-v5", "Walker2d-v5")
KINDS = ("uniform", "held", "bang", "sine", "wide", "zero")


def actions(kind: str, rng: np.random.Generator, steps: int, nu: int) -> np.ndarray:
    """One episode's `(steps, nu)` actions of an action family (see the module docstring)."""
    if kind == "uniform":
        return rng.uniform(-1, 1, (steps, nu))
    if kind == "held":
        return np.repeat(rng.uniform(-1, 1, (steps // 10 + 1, nu)), 10, axis=0)[:steps]
    if kind == "bang":
        flips = rng.random((steps, nu)) < 0.1
        sign = np.where(rng.random(nu) < 0.5, -1.0, 1.0)
        return sign * np.where(np.cumsum(flips, axis=0) % 2 == 0, 1.0, -1.0)
    if kind == "sine":
        t = np.arange(steps)[:, None]
        return np.sin(rng.uniform(0.05, 1.0, nu) * t + rng.uniform(0, 2 * np.pi, nu))
    if kind == "wide":
        return rng.uniform(-3, 3, (steps, nu))
    if kind == "zero":
        return np.zeros((steps, nu))
    raise ValueError(f"unknown action family {kind!r}")


# Contacts one pair of geoms can produce in MuJoCo's (and MuJoCo Warp's) primitive colliders.
_MAX_CONTACTS = {
    frozenset({"plane", "capsule"}): 2,
    frozenset({"capsule"}): 2,
    frozenset({"plane", "sphere"}): 1,
    frozenset({"sphere"}): 1,
    frozenset({"sphere", "capsule"}): 1,
}


def geometric_bound(task: str) -> dict[str, int]:
    """Per-world contacts and constraint rows that no state of the task can exceed.

    Every geom pair that passes MuJoCo Warp's pair filter (contype / conaffinity, parent and
    weld filters: `nxn_geom_pair_filtered`) yields at most `_MAX_CONTACTS` contacts, each with
    2 (condim - 1) pyramidal rows (1 for condim 1; condim is the larger of the pair's), plus one
    row per limited joint. The broadphase's candidate pairs per world are at most the filtered
    pairs.
    """
    import mujoco
    from mujoco import mjx

    from mbeann_jax.envs.tasks import TaskRules

    m = mujoco.MjModel.from_xml_path(TaskRules(task).spec.xml_path)
    if m.neq or m.ntendon or (m.dof_frictionloss > 0).any() or m.opt.cone != 0:
        raise ValueError(f"{task}: the bound covers pyramidal contacts and joint limits only")
    pairs = np.asarray(mjx.put_model(m, impl="warp")._impl.nxn_geom_pair_filtered)
    names = {int(t): mujoco.mjtGeom(t).name[len("mjGEOM_") :].lower() for t in set(m.geom_type)}
    contacts = rows = 0
    for g1, g2 in pairs:
        kind = frozenset({names[int(m.geom_type[g1])], names[int(m.geom_type[g2])]})
        n = _MAX_CONTACTS[kind]
        condim = max(int(m.geom_condim[g1]), int(m.geom_condim[g2]))
        contacts += n
        rows += n * (1 if condim == 1 else 2 * (condim - 1))
    rows += int(m.jnt_limited.sum())
    return {"pairs": len(pairs), "contacts": contacts, "rows": rows}


def chosen_capacity(measured_ncon: int, measured_nefc: int, bound: dict[str, int]) -> tuple:
    """The rule behind `envs.warp_physics.WARP_CAPACITY`: twice the measured maximum, capped at the
    geometric bound (and never below the broadphase's pair bound)."""
    nconmax = max(min(2 * measured_ncon, bound["contacts"]), bound["pairs"])
    njmax = min(2 * measured_nefc, bound["rows"])
    return nconmax, njmax


def c_counts(task: str, episodes: int, steps: int, seed: int = 0) -> dict[str, Any]:
    """Per-physics-step maxima of `ncon` and `nefc` in C MuJoCo, per action family."""
    import mujoco

    from mbeann_jax.envs.mjx_env import DEFAULT_LS_ITERATIONS, DEFAULT_SOLVER_ITERATIONS
    from mbeann_jax.envs.tasks import TaskRules

    rules = TaskRules(task)
    m = mujoco.MjModel.from_xml_path(rules.spec.xml_path)
    m.opt.iterations, m.opt.ls_iterations = DEFAULT_SOLVER_ITERATIONS, DEFAULT_LS_ITERATIONS
    d = mujoco.MjData(m)
    rng = np.random.default_rng(seed)
    out: dict[str, Any] = {**physics_of(m), "physics_steps": 0, "per_kind": {}}
    ncon_all, nefc_all = [], []
    for kind in KINDS:
        ncon = np.zeros(episodes * steps * rules.spec.frame_skip, np.int32)
        nefc = np.zeros_like(ncon)
        i = 0
        for _ in range(episodes):
            qpos, qvel = rules.sample_reset(rng)
            mujoco.mj_resetData(m, d)
            d.qpos[:], d.qvel[:] = qpos, qvel
            for a in actions(kind, rng, steps, m.nu):
                d.ctrl[:] = a
                for _ in range(rules.spec.frame_skip):
                    mujoco.mj_step(m, d)
                    ncon[i], nefc[i] = d.ncon, d.nefc
                    i += 1
        out["per_kind"][kind] = {
            "ncon_max": int(ncon.max()),
            "nefc_max": int(nefc.max()),
            "ncon_p999": float(np.quantile(ncon, 0.999)),
            "nefc_p999": float(np.quantile(nefc, 0.999)),
        }
        ncon_all.append(ncon)
        nefc_all.append(nefc)
        out["physics_steps"] += i
    ncon, nefc = np.concatenate(ncon_all), np.concatenate(nefc_all)
    out["ncon_max"], out["nefc_max"] = int(ncon.max()), int(nefc.max())
    out["ncon_hist"] = np.bincount(ncon).tolist()
    out["nefc_hist"] = np.bincount(nefc).tolist()
    return out


def warp_counts(task: str, worlds: int, steps: int, seed: int = 0) -> dict[str, Any]:
    """The same maxima in MuJoCo Warp: `worlds` worlds (one action family each, in turn)."""
    import jax
    import jax.numpy as jnp
    import mujoco
    from mujoco import mjx

    from mbeann_jax import envs
    from mbeann_jax.envs.tasks import TaskRules

    env = envs.make(task)  # its MjModel (solver settings as the env uses them)
    m = env.mj_model
    rules = TaskRules(task)
    per_world_con, per_world_efc = 64, 256  # far above anything measured
    sys_w = mjx.put_model(m, impl="warp")
    d0 = mjx.make_data(m, impl="warp", naconmax=per_world_con * worlds, njmax=per_world_efc)
    rng = np.random.default_rng(seed)
    resets = [rules.sample_reset(rng) for _ in range(worlds)]
    qpos = jnp.asarray(np.stack([r[0] for r in resets]), jnp.float32)
    qvel = jnp.asarray(np.stack([r[1] for r in resets]), jnp.float32)
    acts = np.stack([actions(KINDS[w % len(KINDS)], rng, steps, m.nu) for w in range(worlds)], 1)

    def one(q, v):
        return d0.replace(qpos=q, qvel=v)

    def physics(d, a):
        d = d.replace(ctrl=a)
        return mjx.step(sys_w, d)

    init = jax.jit(jax.vmap(one))
    step = jax.jit(jax.vmap(physics))
    d = init(qpos, qvel)
    ncon_max = nefc_max = 0
    total_max = pairs_max = 0
    flags = 0
    t0 = time.perf_counter()
    for t in range(steps):
        a = jnp.asarray(np.clip(acts[t], -1, 1), jnp.float32)
        for _ in range(rules.spec.frame_skip):
            d = step(d, a)
            nacon = int(d._impl.nacon[0])
            wid = np.asarray(d._impl.contact__worldid[:nacon])
            counts = np.bincount(wid, minlength=worlds)
            ncon_max = max(ncon_max, int(counts.max()))
            nefc_max = max(nefc_max, int(np.asarray(d._impl.nefc).max()))
            total_max = max(total_max, nacon)
            pairs_max = max(pairs_max, int(d._impl.ncollision[0]))
            flags |= int(np.bitwise_or.reduce(np.asarray(d._impl.overflow)))
    return {
        **physics_of(m),  # the env's model and solver settings, stepped by MuJoCo Warp
        "physics": "warp",
        "precision": "float32",
        "worlds": worlds,
        "env_steps": steps,
        "physics_steps": steps * rules.spec.frame_skip * worlds,
        "ncon_max": ncon_max,
        "nefc_max": nefc_max,
        "nacon_total_max": total_max,
        "broadphase_pairs_total_max": pairs_max,
        "broadphase_pairs_per_world_bound": int(
            len(np.asarray(sys_w._impl.nxn_geom_pair_filtered))
        ),
        "overflow_flags": flags,
        "seconds": time.perf_counter() - t0,
        "finite": bool(np.isfinite(np.asarray(d.qpos)).all()),
        "mujoco_version": mujoco.__version__,
    }


def main() -> None:
    """Command line: see the module docstring."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tasks", default=",".join(TASKS))
    p.add_argument("--episodes", type=int, default=20, help="C MuJoCo episodes per action family")
    p.add_argument("--steps", type=int, default=1000, help="environment steps per episode")
    p.add_argument("--warp", action="store_true", help="also count in MuJoCo Warp")
    p.add_argument("--warp-worlds", type=int, default=48)
    p.add_argument("--warp-steps", type=int, default=300)
    p.add_argument("--out", default=str(RESULTS / "warp_capacity.json"))
    a = p.parse_args()
    report: dict[str, Any] = {"cpu": cpu_model(), "tasks": {}}
    for task in a.tasks.split(","):
        t0 = time.perf_counter()
        r = {"c_mujoco": c_counts(task, a.episodes, a.steps)}
        if a.warp:
            r["warp"] = warp_counts(task, a.warp_worlds, a.warp_steps)
        r["geometric_bound"] = bound = geometric_bound(task)
        ncon = max(x["ncon_max"] for k, x in r.items() if k in ("c_mujoco", "warp"))
        nefc = max(x["nefc_max"] for k, x in r.items() if k in ("c_mujoco", "warp"))
        r["chosen"] = dict(
            zip(("nconmax", "njmax"), chosen_capacity(ncon, nefc, bound), strict=True)
        )
        r["seconds"] = time.perf_counter() - t0
        report["tasks"][task] = r
        c = r["c_mujoco"]
        line = f"{task:15s} C MuJoCo: ncon max {c['ncon_max']:3d}  nefc max {c['nefc_max']:3d}"
        line += f"  ({c['physics_steps']:,} physics steps)"
        if a.warp:
            w = r["warp"]
            line += f" | Warp: ncon max {w['ncon_max']:3d}  nefc max {w['nefc_max']:3d}"
            line += f"  ({w['physics_steps']:,} world-steps, flags {w['overflow_flags']})"
        line += f" | bound {bound['contacts']} / {bound['rows']} -> chosen {r['chosen']}"
        print(line, flush=True)
        for kind, k in c["per_kind"].items():
            print(f"    {kind:8s} ncon max {k['ncon_max']:3d}  nefc max {k['nefc_max']:3d}")
        if a.out:
            Path(a.out).parent.mkdir(parents=True, exist_ok=True)
            Path(a.out).write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
