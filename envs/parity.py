"""One-step parity of the MJX tasks with Gymnasium, from states along real Gymnasium episodes.

`collect_transitions` plays `gymnasium.make(name)` episodes with random, out-of-range,
sinusoidal and bang-bang actions and records, for visited states, what Gymnasium returns when
stepped from them after `reset` + `set_state` (the zero solver warm start that `env.reset_to`
also has). It can add states whose step makes or breaks a contact (the hardest for a solver
that stops after a few iterations) and the task's `HARD_STATES`. `one_step_errors` steps an env
from every state in one vmapped, jitted call and reports its worst errors against Gymnasium.

The test suite (on the CPU) and `benchmarks/gpu_parity.py` (on any device) use both.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import jax
import jax.numpy as jnp
import mujoco
import numpy as np

ACTION_KINDS = ("random", "wide", "sine", "bang")
EPISODE_LIMIT = 120  # short episodes keep the states varied

# States (qpos, qvel, action) that once stepped wrongly: a HalfCheetah step in which a contact
# begins, where MuJoCo Warp's Newton solver needs 5 iterations and C MuJoCo's needs 2.
HARD_STATES: dict[str, list[tuple[list[float], list[float], list[float]]]] = {
    "HalfCheetah-v5": [
        (
            [-0.18675938, -0.16219896, 0.14120067, -0.19395217, 0.17717932, -0.11937284]
            + [-0.40643170, -0.10746937, -0.38215487],
            [0.32166422, 0.13534365, 0.41238618, 3.20491657, -11.00054810, -14.22744071]
            + [3.30738290, -5.81121676, 6.31187956],
            [-0.51775944, 0.22071888, 0.21522495, 0.83388627, 0.95666003, 1.0],
        )
    ]
}


def _action(kind: str, rng: np.random.Generator, t: int, nu: int) -> np.ndarray:
    if kind == "random":
        a = rng.uniform(-1.0, 1.0, nu)
    elif kind == "wide":  # beyond the control range: MuJoCo clamps, the cost does not
        a = rng.uniform(-1.5, 1.5, nu)
    elif kind == "sine":
        a = np.sin(0.3 * t + 0.7 * np.arange(nu))
    elif kind == "bang":
        a = np.where(((t // 5 + np.arange(nu)) % 2) == 0, 1.0, -1.0)
    else:
        raise ValueError(f"unknown action kind {kind!r}")
    return a.astype(np.float32).astype(np.float64)  # representable in both precisions


def _contact_changes(probe: Any, qpos: np.ndarray, qvel: np.ndarray, action: np.ndarray) -> bool:
    """Whether C MuJoCo's contact count changes within the env step from this state."""
    m, d = probe.model, probe.data
    mujoco.mj_resetData(m, d)
    d.qpos[:], d.qvel[:] = qpos, qvel
    mujoco.mj_forward(m, d)
    counts = [d.ncon]
    d.ctrl[:] = action
    for _ in range(probe.frame_skip):
        mujoco.mj_step(m, d)
        counts.append(d.ncon)
    return len(set(counts)) > 1


def _probe_step(probe: Any, qpos: np.ndarray, qvel: np.ndarray, action: np.ndarray) -> dict:
    """Gymnasium's step from `set_state(qpos, qvel)` after a data reset (zero warm start)."""
    mujoco.mj_resetData(probe.model, probe.data)
    probe.set_state(qpos, qvel)
    obs0 = probe._get_obs()
    obs, reward, terminated, _, info = probe.step(action)
    row = {"qpos": qpos, "qvel": qvel, "action": action, "obs0": obs0, "obs": obs}
    row.update(reward=reward, terminated=terminated, **info)
    return row


def collect_transitions(
    name: str, n: int, seed: int = 0, contact_changes: int = 0, hard: bool = False
) -> dict[str, np.ndarray]:
    """Record one-step transitions from states on real Gymnasium trajectories.

    Args:
        name: the Gymnasium id.
        n: transitions from consecutive visited states.
        seed: seed of the episodes and actions.
        contact_changes: further transitions, from the states met after the first `n`, in whose
            step C MuJoCo's contact count changes (a contact begins or ends).
        hard: append the task's `HARD_STATES`.

    Returns:
        Arrays with leading dim `n + contact_changes (+ hard states)`: "qpos", "qvel",
        "action", "obs0" (Gymnasium's observation after `set_state`), the oracle's "obs",
        "reward", "terminated", every info term it reports, and "contact_change" (bool).
    """
    rng = np.random.default_rng(seed)
    play, probe = gym.make(name).unwrapped, gym.make(name).unwrapped
    counter = gym.make(name).unwrapped
    rows: list[dict] = []
    changing: list[dict] = []
    episode, t = 0, 0
    play.reset(seed=seed)
    probe.reset(seed=seed)
    while len(rows) < n or len(changing) < contact_changes:
        action = _action(ACTION_KINDS[episode % len(ACTION_KINDS)], rng, t, play.model.nu)
        qpos, qvel = play.data.qpos.copy(), play.data.qvel.copy()
        if len(rows) < n:
            row = _probe_step(probe, qpos, qvel, action)
            row["contact_change"] = _contact_changes(counter, qpos, qvel, action)
            rows.append(row)
        elif _contact_changes(counter, qpos, qvel, action):
            row = _probe_step(probe, qpos, qvel, action)
            row["contact_change"] = True
            changing.append(row)
        _, _, term, _, _ = play.step(action)
        t += 1
        if term or t >= EPISODE_LIMIT:
            episode, t = episode + 1, 0
            play.reset(seed=seed + episode)
    rows += changing
    for qpos, qvel, action in HARD_STATES.get(name, []) if hard else []:
        q, v, a = (np.asarray(x, np.float64) for x in (qpos, qvel, action))
        row = _probe_step(probe, q, v, a)
        row["contact_change"] = _contact_changes(counter, q, v, a)
        rows.append(row)
    return {k: np.stack([np.asarray(r[k]) for r in rows]) for k in rows[0]}


def one_step_errors(env: Any, data: dict[str, np.ndarray]) -> dict[str, Any]:
    """Step `env` once from every recorded state (one vmapped call) and compare with Gymnasium.

    Args:
        env: an MJX task (`envs.make(name, ...)`).
        data: transitions of :func:`collect_transitions`.

    Returns:
        ``{"states", "contact_change_states", "max_abs_state_err" (qpos and qvel after the
        step), "max_forward_reward_err", "max_reward_err", "termination_mismatches",
        "max_abs_state_err_at"}`` (the index of the worst state).
    """
    dtype = jnp.float64 if env.precision == "float64" else jnp.float32
    qpos, qvel, action = (jnp.asarray(data[k], dtype) for k in ("qpos", "qvel", "action"))
    state0 = jax.jit(jax.vmap(env.reset_to))(qpos, qvel)
    state1 = jax.block_until_ready(jax.jit(jax.vmap(env.step))(state0, action))
    physics = state1.pipeline_state
    got = np.concatenate([np.asarray(physics.qpos), np.asarray(physics.qvel)], axis=1)
    ref_env = _reference_states(env.spec.name, data)
    state_err = np.abs(got.astype(np.float64) - ref_env).max(axis=1)
    forward = np.asarray(state1.metrics["reward_forward"], np.float64)
    reward = np.asarray(state1.reward, np.float64)
    done = np.asarray(state1.done) > 0.5
    return {
        "states": int(len(reward)),
        "contact_change_states": int(np.sum(data["contact_change"])),
        "max_abs_state_err": float(state_err.max()),
        "max_abs_state_err_at": int(state_err.argmax()),
        "max_forward_reward_err": float(np.abs(forward - data["reward_forward"]).max()),
        "max_reward_err": float(np.abs(reward - data["reward"]).max()),
        "termination_mismatches": int((done != data["terminated"].astype(bool)).sum()),
    }


def _reference_states(name: str, data: dict[str, np.ndarray]) -> np.ndarray:
    """C MuJoCo's (qpos, qvel) after Gymnasium's step from each recorded state."""
    probe = gym.make(name).unwrapped
    out = []
    for qpos, qvel, action in zip(data["qpos"], data["qvel"], data["action"], strict=True):
        _probe_step(probe, qpos, qvel, action)
        out.append(np.concatenate([probe.data.qpos, probe.data.qvel]))
    return np.stack(out)
