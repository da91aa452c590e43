"""Gymnasium oracle and MJX check jobs for the environment tests.

`collect_transitions` takes the parity states of `envs.parity` (real `gymnasium.make(name)`
episodes with random and structured actions; states whose step makes or breaks a contact; the
task's known hard states) with what Gymnasium returns when stepped from each after `reset` +
`set_state` (the zero solver warm start that `env.reset_to` also has). `gym_episodes` plays
fixed open-loop action sequences from seeded resets.

`check(name, precision, **options)` is one test job (options: env options such as
`impl="warp"` or the solver iterations): it compiles ONE vmapped `reset_to` and ONE vmapped
`step` for a batch of 200 oracle states plus a few adversarial (divergent) lanes, compares
them with the oracle, and (float64) replays the open-loop episodes batched through the same
compiled step. Run it as a script in a subprocess,
`python tests/_envs_oracle.py NAME PRECISION`, so float64 (JAX_ENABLE_X64=1) never leaks into
the pytest process; it prints one `RESULT {json}` line.
"""

from __future__ import annotations

import json
import sys
import time
from typing import Any

import gymnasium as gym
import numpy as np

TERMS = (
    "reward",
    "x_position",
    "x_velocity",
    "reward_forward",
    "reward_ctrl",
    "reward_survive",
    "z_distance_from_origin",
)
N_STATES = 200
N_CONTACT = 40
N_DIVERGENT = 4
EPISODE_LANES = N_STATES + N_DIVERGENT  # open-loop float64 episodes, one per reset seed
EPISODE_STEPS = 100
EPISODE_NUDGE = 1e-12


def collect_transitions(name: str) -> dict[str, np.ndarray]:
    """The parity states of a task: `N_STATES` consecutive trajectory states, `N_CONTACT`
    states whose step makes or breaks a contact, and the task's known hard states
    (`envs.parity.collect_transitions`)."""
    from mbeann_jax.envs.parity import collect_transitions as collect

    return collect(name, N_STATES, seed=0, contact_changes=N_CONTACT, hard=True)


def episode_actions(name: str, nu: int, steps: int = EPISODE_STEPS) -> np.ndarray:
    """The fixed open-loop action sequence of the episode parity test: `(steps, nu)`.

    HalfCheetah gets a gentle gait: with full-range actions the C engine itself drifts by 1e-4
    within 50 steps after a 1e-14 nudge (chaos); with this one it stays below 1e-11 for 100
    steps. Hopper and Walker2d fall within 100 steps (termination step is compared).
    """
    t = np.arange(steps)[:, None]
    a = np.sin(0.25 * t + 1.3 * np.arange(nu)[None, :])
    if name == "HalfCheetah-v5":
        a = 0.5 * a
    else:
        a = 0.8 * a + 0.3 * np.cos(0.9 * t)
    return a.astype(np.float32).astype(np.float64)


def gym_episodes(
    name: str,
    seeds: list[int],
    actions: np.ndarray,
    nudge: float = 0.0,
    tolerance: float | None = None,
) -> dict[str, np.ndarray]:
    """Play `actions` open loop from `reset(seed=k)` for each seed (continuing after termination).

    Args:
        name: the Gymnasium id.
        seeds: reset seeds, one episode each.
        actions: `(T, nu)` open-loop actions.
        nudge: added to every qpos entry after reset (Gymnasium's own sensitivity).
        tolerance: if given, the solver tolerance of Gymnasium's model (default 1e-8).

    Returns:
        {"qpos0", "qvel0": reset states (S, nq/nv), "reward": (S, T), "terminated": (S, T)}.
    """
    env = gym.make(name).unwrapped
    if tolerance is not None:
        env.model.opt.tolerance = tolerance
    out: dict[str, list[Any]] = {"qpos0": [], "qvel0": [], "reward": [], "terminated": []}
    for seed in seeds:
        env.reset(seed=seed)
        if nudge:
            env.set_state(env.data.qpos + nudge, env.data.qvel)
        out["qpos0"].append(env.data.qpos.copy())
        out["qvel0"].append(env.data.qvel.copy())
        rewards, terms = [], []
        for a in actions:
            _, r, term, _, _ = env.step(a)
            rewards.append(r)
            terms.append(term)
        out["reward"].append(rewards)
        out["terminated"].append(terms)
    return {k: np.asarray(v) for k, v in out.items()}


def _episode_summary(reward: np.ndarray, terminated: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return per-lane (return up to and including the first termination, its step or -1)."""
    steps = reward.shape[1]
    first = np.where(terminated.any(1), terminated.argmax(1), -1)
    alive = np.arange(steps)[None, :] <= np.where(first < 0, steps, first)[:, None]
    return (reward * alive).sum(1), first


def _rel(got: np.ndarray, want: np.ndarray) -> np.ndarray:
    return np.abs(got.astype(np.float64) - want) / np.maximum(np.abs(want), 1.0)


def check(name: str, precision: str, **solver: Any) -> dict[str, Any]:
    """Run every MJX-side check of one task and precision; return the measured figures.

    Args:
        name: the task name.
        precision: "float32" or "float64" (adds the batched open-loop episodes).
        **solver: env options: `solver_iterations` / `ls_iterations` (default: the env's
            defaults), `impl`.

    Returns:
        A JSON-able dict of errors, flags and compile times (see the keys).
    """
    import jax
    import jax.numpy as jnp

    from mbeann_jax import envs

    options: dict[str, Any] = {"precision": precision, **solver}
    env = envs.make(name, **options)
    if precision == "float64":  # the default float32 must refuse to run with x64 on
        try:
            envs.make(name)
            refused = False
        except ValueError as e:
            refused = "x64" in str(e)
    dtype = jnp.float64 if precision == "float64" else jnp.float32
    data = collect_transitions(name)
    nu = env.action_size

    # 200 oracle lanes, then divergent lanes: huge qvel, NaN action, inf action, huge qpos.
    qpos, qvel, action = data["qpos"], data["qvel"], data["action"]
    bad_qpos = np.repeat(qpos[:1], N_DIVERGENT, 0)
    bad_qvel = np.repeat(qvel[:1], N_DIVERGENT, 0)
    bad_action = np.zeros((N_DIVERGENT, nu))
    bad_qvel[0] = 1e11
    bad_action[1] = np.nan
    bad_action[2, 0] = np.inf
    bad_qpos[3, -1] = 1e12
    qpos_b = jnp.asarray(np.concatenate([qpos, bad_qpos]), dtype)
    qvel_b = jnp.asarray(np.concatenate([qvel, bad_qvel]), dtype)
    action_b = jnp.asarray(np.concatenate([action, bad_action]), dtype)

    timings = {}
    t0 = time.perf_counter()
    reset_fn = jax.jit(jax.vmap(env.reset_to)).lower(qpos_b, qvel_b).compile()
    timings["compile_reset_to_s"] = time.perf_counter() - t0
    state0 = reset_fn(qpos_b, qvel_b)
    t0 = time.perf_counter()
    step_fn = jax.jit(jax.vmap(env.step)).lower(state0, action_b).compile()
    timings["compile_step_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    state1 = jax.block_until_ready(step_fn(state0, action_b))
    timings["run_step_s"] = time.perf_counter() - t0

    k = len(data["qpos"])
    out: dict[str, Any] = {"name": name, "precision": precision, "impl": env.impl, **timings}
    out["obs0_rel"] = float(_rel(np.asarray(state0.obs[:k]), data["obs0"]).max())
    out["obs0_abs"] = float(np.abs(np.asarray(state0.obs[:k], np.float64) - data["obs0"]).max())
    obs_rel = _rel(np.asarray(state1.obs[:k]), data["obs"])
    out["obs_rel"] = float(obs_rel.max())
    # Float32 rounding in contact scales with the component's magnitude over the batch.
    scale = np.maximum(np.sqrt(np.mean(data["obs"] ** 2, axis=0)), 1.0)
    obs_err = np.abs(np.asarray(state1.obs[:k], np.float64) - data["obs"])
    scaled = obs_err / np.maximum(np.abs(data["obs"]), scale)
    out["obs_rel_scaled"] = float(scaled[:N_STATES].max())  # consecutive trajectory states
    out["obs_rel_scaled_contact"] = float(scaled[N_STATES:].max())  # contact changes, hard
    out["contact_change_lanes"] = int(data["contact_change"][N_STATES:].sum())
    out["abs"] = {}
    for term in TERMS:
        if term in data:
            got = np.asarray(state1.reward if term == "reward" else state1.metrics[term])
            out["abs"][term] = float(np.abs(got[:k].astype(np.float64) - data[term]).max())
    done = np.asarray(state1.done) > 0.5
    out["n_terminated"] = int(data["terminated"].sum())
    out["terminated_mismatch"] = int((done[:k] != data["terminated"].astype(bool)).sum())
    rules_done = env.rules.terminated(
        np,
        np.asarray(state1.pipeline_state.qpos[:k], np.float64),
        np.asarray(state1.pipeline_state.qvel[:k], np.float64),
    )
    out["done_vs_rules_mismatch"] = int((done[:k] != rules_done).sum())
    out["metric_keys_reset"] = sorted(state0.metrics)
    out["metric_keys_step"] = sorted(state1.metrics)
    out["info_steps"] = sorted(set(np.asarray(state1.info["elapsed_steps"]).tolist()))
    out["info_truncation_max"] = float(np.asarray(state1.info["truncation"]).max())
    out["diverged_oracle_lanes"] = int(np.asarray(state1.info["diverged"][:k]).sum())
    if "overflow" in state1.info:  # MuJoCo Warp: lanes whose step overflowed a buffer
        out["overflow_lanes"] = int(np.asarray(state1.info["overflow"]).sum())
    bad = slice(k, k + N_DIVERGENT)
    out["diverged_flags"] = np.asarray(state1.info["diverged"][bad]).tolist()
    out["diverged_done"] = np.asarray(state1.done[bad]).tolist()
    out["diverged_reward"] = np.asarray(state1.reward[bad]).tolist()
    leaves = [state1.obs, state1.reward, *state1.metrics.values()]
    leaves += [state1.pipeline_state.qpos, state1.pipeline_state.qvel]
    out["all_finite_after_step"] = bool(all(np.isfinite(np.asarray(x)).all() for x in leaves[:-2]))
    out["physics_finite_divergent"] = bool(
        np.isfinite(np.asarray(state1.pipeline_state.qvel[bad][1:3])).all()
    )

    if precision == "float64":
        out["float32_under_x64_refused"] = refused
        # The episodes of reset seeds 0..EPISODE_LANES-1, run in the compiled batch's lanes
        # (the rest repeat seed 0 and are not compared).
        lanes = EPISODE_LANES
        actions = episode_actions(name, nu)
        gym_ep = gym_episodes(name, list(range(lanes)), actions)
        pad = (k + N_DIVERGENT) - lanes
        qpos0 = np.concatenate([gym_ep["qpos0"], np.repeat(gym_ep["qpos0"][:1], pad, 0)])
        qvel0 = np.concatenate([gym_ep["qvel0"], np.repeat(gym_ep["qvel0"][:1], pad, 0)])
        state = reset_fn(jnp.asarray(qpos0), jnp.asarray(qvel0))
        rewards, terms = [], []
        t0 = time.perf_counter()
        for a in actions:
            state = step_fn(state, jnp.broadcast_to(jnp.asarray(a), (lanes + pad, nu)))
            rewards.append(np.asarray(state.reward)[:lanes])
            terms.append(np.asarray(state.done)[:lanes] > 0.5)
        out["episode_run_s"] = time.perf_counter() - t0
        reward, term = np.stack(rewards, 1), np.stack(terms, 1)
        ret, first = _episode_summary(reward, term)
        gret, gfirst = _episode_summary(gym_ep["reward"], gym_ep["terminated"])
        # Gymnasium against itself: 1e-12 apart (chaos), and with a 100x tighter solver
        # tolerance (its Newton solver stops at a 1e-8 improvement, which decides ~1e-6 of
        # qacc once warm-started): the spread within which the reference is itself uncertain.
        seeds = list(range(lanes))
        spreads = []
        for variant in (
            gym_episodes(name, seeds, actions, nudge=EPISODE_NUDGE),
            gym_episodes(name, seeds, actions, tolerance=1e-10),
        ):
            vret, vfirst = _episode_summary(variant["reward"], variant["terminated"])
            if name == "HalfCheetah-v5":  # no termination: every step of the episode
                spread = np.abs(variant["reward"] - gym_ep["reward"]).max(1)
            else:  # the return up to termination, and the termination step
                spread = np.where(vfirst != gfirst, np.inf, np.abs(vret - gret))
            spreads.append(spread)
        self_err = np.maximum(*spreads)
        if name == "HalfCheetah-v5":
            err = np.abs(reward - gym_ep["reward"]).max(1)
        else:
            err = np.abs(ret - gret)
        stable = self_err <= 1e-10
        out["episode_lanes"] = lanes
        out["episode_steps"] = int(actions.shape[0])
        out["episode_gym_terminated"] = int((gfirst >= 0).sum())
        out["episode_stable_lanes"] = int(stable.sum())
        out["episode_err_stable_max"] = float(err[stable].max()) if stable.any() else None
        out["episode_err_stable_argmax"] = (
            int(np.flatnonzero(stable)[err[stable].argmax()]) if stable.any() else None
        )
        out["episode_spread_max_finite"] = float(self_err[np.isfinite(self_err)].max())
        out["episode_err_over_self"] = float(np.max(err / np.maximum(self_err, 1e-10)))
        out["episode_err_max"] = float(err.max())
        out["episode_first_mismatch"] = int((first != gfirst).sum())
        out["episode_first_mismatch_stable"] = int((first != gfirst)[stable].sum())
        out["episode_return_rel_max"] = float(
            (np.abs(ret - gret) / np.maximum(np.abs(gret), 1)).max()
        )
    return out


def main(argv: list[str]) -> None:
    """Script entry: `python tests/_envs_oracle.py NAME PRECISION [OPTIONS_JSON]`.

    Prints one line `RESULT {json}`.
    """
    solver = json.loads(argv[2]) if len(argv) > 2 else {}
    print("RESULT " + json.dumps(check(argv[0], argv[1], **solver)), flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
