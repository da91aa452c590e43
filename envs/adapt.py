"""What a brax env of your own needs to run in the library's evaluators, added by a wrapper.

The evaluators rely on a small episode contract (`docs/architecture.md`, "envs/"): a flat
observation vector, `State.done` > 0 on termination, and `State.info["diverged"]` > 0 when the
physics state became non-finite. The library's own tasks set all of it. A plain
`brax.envs.base.Env` (stock brax envs included) has no divergence flag, so `adapt_env` wraps
it in `WithDivergenceFlag`, which sets the flag from the step's observation and reward:
a step whose observation or reward is not finite diverged. An env that already has the flag is
returned unchanged.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from .quiet import output_to_log

with output_to_log("mujoco-mjx import (by brax)"):  # its "Failed to import warp" line
    from brax.envs.base import State, Wrapper

__all__ = ["WithDivergenceFlag", "adapt_env"]


class WithDivergenceFlag(Wrapper):
    """Adds `State.info["diverged"]` (float32 0 or 1): the step's observation or reward is not
    finite. Everything else is the wrapped env's."""

    def reset(self, rng: jax.Array) -> State:
        state = self.env.reset(rng)
        return state.replace(info={**state.info, "diverged": _diverged(state)})

    def step(self, state: State, action: jax.Array) -> State:
        nxt = self.env.step(state, action)
        return nxt.replace(info={**nxt.info, "diverged": _diverged(nxt)})


def _diverged(state: State) -> jax.Array:
    finite = jnp.all(jnp.isfinite(state.obs)) & jnp.all(jnp.isfinite(state.reward))
    return jnp.where(finite, 0.0, 1.0).astype(jnp.float32)


def adapt_env(env: Any, name: str = "the task") -> Any:
    """Check a user's env against the episode contract and add the divergence flag if needed.

    Args:
        env: a `brax.envs.base.Env` (or an object with its `reset(rng)`, `step(state, action)`,
            `observation_size` and `action_size`).
        name: the task's name, for error messages.

    Returns:
        `env` itself when its states carry `info["diverged"]`, else `WithDivergenceFlag(env)`.

    Raises:
        ValueError: when `env` is not an env, or its observation is not a flat vector of
            `observation_size` floats, or `action_size` is not a positive integer.
    """
    needed = ("reset", "step", "observation_size", "action_size")
    missing = [a for a in needed if not hasattr(env, a)]
    if missing:
        raise ValueError(
            f"{name} is not a brax env: {type(env).__name__} has no {', '.join(missing)} "
            "(a task is a brax.envs.base.Env, or a FitnessProblem for mbeann_jax.run)"
        )
    obs_size, act_size = env.observation_size, env.action_size
    if isinstance(obs_size, bool) or not isinstance(obs_size, int) or obs_size < 1:
        raise ValueError(
            f"{name}: observation_size must be a positive integer (one flat observation "
            f"vector), got {obs_size!r}"
        )
    if isinstance(act_size, bool) or not isinstance(act_size, int) or act_size < 1:
        raise ValueError(f"{name}: action_size must be a positive integer, got {act_size!r}")
    state = jax.eval_shape(env.reset, jax.random.PRNGKey(0))  # traced only, nothing runs
    if tuple(state.obs.shape) != (obs_size,):
        raise ValueError(
            f"{name}: reset's observation has shape {tuple(state.obs.shape)}, but "
            f"observation_size is {obs_size}"
        )
    if "diverged" in state.info:
        return env
    return WithDivergenceFlag(env)
