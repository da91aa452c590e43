"""The physics steps of the MJX env: `n` steps of `mjx.step`, RK4 as one flat loop of stages.

`physics_steps` is what `MjxLocomotionEnv.step` runs for each env step (`frame_skip` physics
steps). For MJX's JAX physics with the RK4 integrator (the three Gymnasium tasks) it runs MJX's
own RK4 stages in one loop with a single `mjx.forward` in its body, which gives the numbers of
`mjx.step` from a smaller program; it needs MJX internals (mujoco-mjx is pinned) and falls back
to `mjx.step` without them.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from .quiet import output_to_log

with output_to_log("mujoco-mjx import"):  # its "Failed to import warp" line, without Warp
    from mujoco import mjx

try:  # MJX internals (mujoco-mjx is pinned); without them, fall back to mjx.step
    from mujoco.mjx._src import scan as _mjx_scan
    from mujoco.mjx._src.forward import _RK4_A, _RK4_B, _advance, _integrate_pos

    _rk4_internals = True
except ImportError:  # pragma: no cover - a different mujoco-mjx
    _rk4_internals = False

__all__ = ["physics_steps"]


def physics_steps(sys: mjx.Model, data: mjx.Data, n: int) -> mjx.Data:
    """Advance `data` by `n` physics steps, equal to `n` calls of `mjx.step`.

    MJX-JAX RK4 models are stepped by `_rk4_steps`, which runs MJX's own RK4 stages as one flat
    loop of `4 n` stages with a single `mjx.forward` in its body (`mjx.step` unrolls four
    forwards per step): the same numbers from a program a quarter the size to compile. Other
    integrators, and MuJoCo Warp (one FFI call per step), loop over `mjx.step`.

    Args:
        sys: the MJX model.
        data: the MJX data (ctrl already set).
        n: number of physics steps (static).

    Returns:
        The data after `n` steps.
    """
    rk4 = int(sys.opt.integrator) == int(mujoco.mjtIntegrator.mjINT_RK4)
    if rk4 and _rk4_internals and sys.impl == mjx.Impl.JAX:
        return _rk4_steps(sys, data, n)
    return jax.lax.fori_loop(0, n, lambda _, d: mjx.step(sys, d), data)


def _rk4_steps(m: mjx.Model, d: mjx.Data, n: int) -> mjx.Data:
    """`n` RK4 steps as MJX's `step` computes them, in one loop of 4 n single-forward stages.

    Stage 0 of each step is the plain `forward` of `mjx.step` (tableau row a = 0, which leaves
    qpos, qvel and act unchanged exactly); stages 1-3 are MJX's `rungekutta4` scan body; after
    stage 3, MJX's `_advance` integrates the weighted sums, exactly as `rungekutta4` does.

    Args:
        m: the MJX model (JAX physics, RK4 integrator).
        d: the MJX data (ctrl already set).
        n: number of physics steps (static).

    Returns:
        The data after `n` steps.
    """
    dt = m.opt.timestep
    a = np.concatenate([[0.0], np.diag(_RK4_A)])
    b = np.asarray(_RK4_B)
    c = np.concatenate([[0.0], np.tril(_RK4_A).sum(axis=0)])
    xs = (
        jnp.asarray(np.tile(a, n)),
        jnp.asarray(np.tile(b, n)),
        jnp.asarray(np.tile(c, n)),
        jnp.asarray(np.tile([False, False, False, True], n)),
    )
    integrate = lambda *args: _integrate_pos(*args, dt=dt)  # noqa: E731

    def stage(carry: Any, x: Any) -> tuple[Any, None]:
        d0, d, kqvel, qvel_sum, qacc_sum, act_dot_sum = carry
        a_i, b_i, c_i, last = x
        dqvel, dqacc, dact_dot = a_i * kqvel, a_i * d.qacc, a_i * d.act_dot
        kqpos = _mjx_scan.flat(m, integrate, "jqv", "q", m.jnt_type, d0.qpos, dqvel)
        kact = d0.act + dact_dot * dt
        kqvel = d0.qvel + dqacc * dt
        time = d0.time + c_i * dt
        d = mjx.forward(m, d.replace(qpos=kqpos, qvel=kqvel, act=kact, time=time))
        qvel_sum = qvel_sum + b_i * kqvel
        qacc_sum = qacc_sum + b_i * d.qacc
        act_dot_sum = act_dot_sum + b_i * d.act_dot

        def finish(d: mjx.Data) -> mjx.Data:
            d = d.replace(qpos=d0.qpos, qvel=d0.qvel, act=d0.act, time=d0.time)
            return _advance(m, d, act_dot_sum, qacc_sum, qvel_sum)

        d = jax.lax.cond(last, finish, lambda d: d, d)
        d0 = jax.tree_util.tree_map(lambda new, old: jnp.where(last, new, old), d, d0)
        zeros = lambda x: jnp.where(last, jnp.zeros_like(x), x)  # noqa: E731
        carry = (d0, d, kqvel, zeros(qvel_sum), zeros(qacc_sum), zeros(act_dot_sum))
        return carry, None

    zero = lambda x: jnp.zeros_like(x)  # noqa: E731
    carry = (d, d, d.qvel, zero(d.qvel), zero(d.qacc), zero(d.act_dot))
    carry, _ = jax.lax.scan(stage, carry, xs)
    return carry[0]
