"""PointReach-v0: a tiny pure-JAX point-mass task for fast engine tests.

A point in the plane is steered by a 2-D force towards a sequence of random targets. It has
no physics engine and compiles quickly, so the engine's tests (learning, batching, resume,
normalization) run without any MuJoCo compilation. It is a brax ``Env`` with the MJX tasks'
episode contract: ``State.done`` is 1.0 on termination only and ``State.info["diverged"]``
flags a non-finite state.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .quiet import output_to_log

with output_to_log("mujoco-mjx import (by brax)"):  # its "Failed to import warp" line
    from brax.envs.base import Env, State

N_DIRECTIONS = 32
"""Target directions drawn per episode at reset (used cyclically)."""


class PointReach(Env):
    """2-D point mass steered to a sequence of random targets (6 observations, 2 actions).

    Dynamics, with the action ``a`` clipped to [-1, 1]: ``v' = damping * v + force * a``,
    ``p' = p + 0.1 * v'`` (by default the action sets the velocity, a first-order system that a
    linear policy ``a ~ target - p`` steers well, so evolution makes visible progress in a few
    generations). Reward ``10 * (d - d') - 0.01 * |a|^2`` with ``d = |target - p|``, plus
    ``reach_bonus`` on the step with ``d' < reach_radius``; a new target then appears at
    ``target_distance`` in a direction drawn at reset (``N_DIRECTIONS`` of them, used
    cyclically, so a step draws no random number), clipped to the target box. The episode
    terminates when the point leaves the arena. Observation ``(p, 5 v, target - p)`` (the
    scaled velocity makes input scales differ, so normalization matters); reset
    ``p ~ U(-0.5, 0.5)^2``, ``v = 0``.

    Args:
        damping: velocity decay per step.
        force: velocity change per unit action.
        reach_radius: distance to the target that counts as reached.
        reach_bonus: reward paid on reaching a target.
        target_distance: distance of a new target from the point.
        target_box: targets are clipped to ``[-target_box, target_box]^2``.
        arena: leaving ``[-arena, arena]^2`` terminates the episode.
        nan_radius: if set, the state becomes NaN once ``|p| > nan_radius`` (divergence test).
        solver_iterations: ignored (accepted for option compatibility with the MJX tasks).
        ls_iterations: ignored.

    Example:
        >>> env = PointReach()
        >>> s = env.reset(jax.random.PRNGKey(0))
        >>> s = env.step(s, jnp.zeros(2))
        >>> s.obs.shape
        (6,)
    """

    def __init__(
        self,
        damping: float = 0.0,
        force: float = 1.0,
        reach_radius: float = 0.15,
        reach_bonus: float = 5.0,
        target_distance: float = 1.0,
        target_box: float = 1.5,
        arena: float = 2.0,
        nan_radius: float | None = None,
        solver_iterations: int | None = None,
        ls_iterations: int | None = None,
    ) -> None:
        del solver_iterations, ls_iterations
        self._damping = float(damping)
        self._force = float(force)
        self._reach_radius = float(reach_radius)
        self._reach_bonus = float(reach_bonus)
        self._target_distance = float(target_distance)
        self._target_box = float(target_box)
        self._arena = float(arena)
        self._nan_radius = None if nan_radius is None else float(nan_radius)

    @property
    def observation_size(self) -> int:
        """6: position (2), scaled velocity (2), target offset (2)."""
        return 6

    @property
    def action_size(self) -> int:
        """2: force in x and y, in [-1, 1]."""
        return 2

    @property
    def backend(self) -> str:
        """ "jax" (no physics engine)."""
        return "jax"

    def _obs(self, p: jax.Array, v: jax.Array, target: jax.Array) -> jax.Array:
        return jnp.concatenate([p, 5.0 * v, target - p])

    def _new_target(self, angle: jax.Array, p: jax.Array) -> jax.Array:
        target = p + self._target_distance * jnp.stack([jnp.cos(angle), jnp.sin(angle)])
        return jnp.clip(target, -self._target_box, self._target_box)

    def reset(self, rng: jax.Array) -> State:
        """Random start and first target; zero velocity.

        Args:
            rng: a PRNG key.

        Returns:
            The initial state (``pipeline_state``: dict of ``p``, ``v``, ``target``, the
            episode's target ``angles`` and the ``count`` of targets issued).
        """
        k1, k2 = jax.random.split(rng)
        p = jax.random.uniform(k1, (2,), minval=-0.5, maxval=0.5)
        angles = jax.random.uniform(k2, (N_DIRECTIONS,), minval=0.0, maxval=2.0 * jnp.pi)
        target = self._new_target(angles[0], p)
        v = jnp.zeros(2)
        zero = jnp.zeros(())
        return State(
            pipeline_state={
                "p": p,
                "v": v,
                "target": target,
                "angles": angles,
                "count": jnp.ones((), jnp.int32),
            },
            obs=self._obs(p, v, target),
            reward=zero,
            done=zero,
            metrics={"distance": jnp.linalg.norm(target - p), "reached": zero},
            info={"diverged": jnp.zeros((), bool)},
        )

    def step(self, state: State, action: jax.Array) -> State:
        """Advance one step.

        Args:
            state: the current state.
            action: (2,) force; clipped to [-1, 1].

        Returns:
            The next state.
        """
        ps = state.pipeline_state
        p, v, target = ps["p"], ps["v"], ps["target"]
        a = jnp.clip(action, -1.0, 1.0)
        v_new = self._damping * v + self._force * a
        p_new = p + 0.1 * v_new
        if self._nan_radius is not None:
            blown = jnp.linalg.norm(p_new) > self._nan_radius
            p_new = jnp.where(blown, jnp.nan, p_new)
            v_new = jnp.where(blown, jnp.nan, v_new)
        d_old = jnp.linalg.norm(target - p)
        d_new = jnp.linalg.norm(target - p_new)
        reached = d_new < self._reach_radius
        reward = 10.0 * (d_old - d_new) - 0.01 * jnp.sum(a * a)
        reward = reward + jnp.where(reached, self._reach_bonus, 0.0)
        angle = ps["angles"][ps["count"] % N_DIRECTIONS]
        target = jnp.where(reached, self._new_target(angle, p_new), target)
        count = ps["count"] + reached.astype(jnp.int32)
        left = jnp.max(jnp.abs(p_new)) > self._arena
        diverged = ~(jnp.all(jnp.isfinite(p_new)) & jnp.all(jnp.isfinite(v_new)))
        done = jnp.where(left, 1.0, 0.0)
        return State(
            pipeline_state={
                "p": p_new,
                "v": v_new,
                "target": target,
                "angles": ps["angles"],
                "count": count,
            },
            obs=self._obs(p_new, v_new, target),
            reward=reward,
            done=done,
            metrics={
                "distance": jnp.linalg.norm(target - p_new),
                "reached": state.metrics["reached"] + reached,
            },
            info={"diverged": diverged},
        )
