"""MJX mirrors of Gymnasium's HalfCheetah-v5, Hopper-v5 and Walker2d-v5 (JAX or Warp physics).

Each environment implements brax's interface (`brax.envs.base.Env`) with the MJX `Data` as
`State.pipeline_state`, so brax's wrappers and trainers run on it unchanged. The MuJoCo model
is Gymnasium's own XML; the task rules (observation, reward, health, reset noise) come from
`envs.tasks`, shared with the native MuJoCo backend. `impl="jax"` (default) is MJX's JAX
physics; `impl="warp"` runs MuJoCo Warp's kernels through XLA FFI (float32, fixed per-world
buffers `WARP_CAPACITY`; a step that overflows one raises `WarpCapacityError` or, with
`on_overflow="terminate"`, counts as diverged). The episode contract the evaluators rely on
(`done` on termination only, `info["elapsed_steps"]`, `info["truncation"]`,
`info["diverged"]`, the metrics) is in `docs/architecture.md` ("envs/").

Example:
    >>> import jax
    >>> from mbeann_jax import envs
    >>> env = envs.make("Hopper-v5")
    >>> state = jax.jit(env.reset)(jax.random.PRNGKey(0))
    >>> state = jax.jit(env.step)(state, jax.numpy.zeros(env.action_size))
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from .quiet import mujoco_warnings_to_log, output_to_log
from .tasks import TaskRules, task_options

with output_to_log("mujoco-mjx import"):  # its "Failed to import warp" line, without Warp
    from brax import envs as brax_envs
    from brax.envs.base import Env, State
    from mujoco import mjx

try:  # MJX internals (mujoco-mjx is pinned); without them, fall back to mjx.step
    from mujoco.mjx._src import scan as _mjx_scan
    from mujoco.mjx._src.forward import _RK4_A, _RK4_B, _advance, _integrate_pos

    _rk4_internals = True
except ImportError:  # pragma: no cover - a different mujoco-mjx
    _rk4_internals = False

__all__ = [
    "DEFAULT_LS_ITERATIONS",
    "DEFAULT_SOLVER_ITERATIONS",
    "IMPLS",
    "WARP_CAPACITY",
    "HalfCheetah",
    "Hopper",
    "MjxLocomotionEnv",
    "WarpCapacityError",
    "Walker2d",
    "register_brax",
]

# The default solver: 8 Newton / 8 line-search iterations (Gymnasium's model runs 100 / 50; both
# stop once converged), with which both physics pass the parity bars against Gymnasium
# (tests/test_envs_parity.py, benchmarks/gpu_parity.py) where 4 stop some steps short of
# convergence (envs.parity.HARD_STATES). Runs recorded before the physics setting existed ran 4
# (settings.base.LEGACY_MJX_SOLVER_ITERATIONS).
DEFAULT_SOLVER_ITERATIONS = 8
DEFAULT_LS_ITERATIONS = 8
# C MuJoCo's mjMAXVAL: a |qpos|, |qvel| or |qacc| above it counts as a diverged simulation.
MAX_VALUE = 1e10
_PRECISIONS = ("float32", "float64")
# The physics implementations of `mjx.put_model`: MJX's JAX code, or MuJoCo Warp's kernels
# called through XLA FFI (needs the optional warp-lang package, float32 only).
IMPLS = ("jax", "warp")
# The env's own options (beside the task's Gymnasium options).
ENV_OPTIONS = (
    "solver_iterations",
    "ls_iterations",
    "precision",
    "max_episode_steps",
    "impl",
    "nconmax",
    "njmax",
    "on_overflow",
    "graph_mode",
)
_ON_OVERFLOW = ("raise", "terminate")
# How MuJoCo Warp's calls use CUDA graphs (MJX's `GraphMode`): "warp" captures one graph per
# set of buffer addresses and replays it (a bounded cache), "warp_staged" one graph that
# copies through staging buffers, "jax" leaves the capture to XLA, "none" launches kernels.
GRAPH_MODES = ("warp", "warp_staged", "jax", "none")

# MuJoCo Warp's fixed buffers, per world: (nconmax contacts, njmax constraint rows): twice the
# largest counts benchmarks/warp_capacity.py measured, capped at the geometric bound and never
# below the broadphase's pairs per world (docs/architecture.md, "envs/"). An overflow is still
# checked at every step (`on_overflow`).
WARP_CAPACITY = {
    "HalfCheetah-v5": (14, 58),
    "Hopper-v5": (12, 41),
    "Walker2d-v5": (14, 62),
}


def full_float32_matmuls(fn: Any) -> Any:
    """Trace `fn` with JAX's matrix products at full float32 precision ("highest").

    On NVIDIA GPUs JAX's default precision runs float32 matrix products as TF32 (a 10-bit
    mantissa), which moves MJX's physics off C MuJoCo by up to 1e-1 in a state after one step;
    the CPU always computes them in full. The setting is applied while the physics is traced,
    so it holds for the env's own computations only, not for the caller's JAX code.
    """

    @functools.wraps(fn)
    def traced(*args: Any, **kwargs: Any) -> Any:
        with jax.default_matmul_precision("highest"):
            return fn(*args, **kwargs)

    return traced


class MjxLocomotionEnv(Env):
    """A Gymnasium v5 locomotion task on MJX, with brax's `Env` interface.

    Args:
        name: "HalfCheetah-v5", "Hopper-v5" or "Walker2d-v5".
        solver_iterations: Newton solver iterations (default `DEFAULT_SOLVER_ITERATIONS`;
            Gymnasium's model uses 100).
        ls_iterations: line-search iterations (default `DEFAULT_LS_ITERATIONS`; Gymnasium 50).
        precision: "float32" (default) or "float64" for validation; float64 needs
            `jax.config.update("jax_enable_x64", True)` (or `JAX_ENABLE_X64=1`) first, and
            float32 needs x64 off.
        max_episode_steps: step count at which `info["truncation"]` turns 1.0 (default 1000,
            Gymnasium's `TimeLimit`).
        impl: the physics implementation, "jax" (default: MJX's JAX code) or "warp" (MuJoCo
            Warp kernels through XLA FFI, on an NVIDIA GPU or the CPU; needs warp-lang, the
            package's `warp` extra; float32 only). Warp runs a batch (`jax.vmap`) as Warp
            worlds with fixed contact and constraint buffers; see `nconmax`, `njmax`.
        nconmax: Warp only: contacts per world (default `WARP_CAPACITY[name][0]`); the
            contact buffer of a batch of B worlds holds B * nconmax.
        njmax: Warp only: constraint rows per world (default `WARP_CAPACITY[name][1]`).
        graph_mode: Warp only: how its calls use CUDA graphs, one of `GRAPH_MODES` (default:
            MJX's choice, "warp" on a GPU and "jax" on the CPU).
        on_overflow: Warp only: what a step does when a buffer overflowed (MuJoCo Warp then
            drops contacts or constraints): "raise" (default) stops the computation with
            a `WarpCapacityError` message (raised on the host through a callback, as a
            `JaxRuntimeError`); "terminate" treats the step as diverged (terminal, reward 0,
            previous state kept) and sets `info["overflow"]`. In both cases the step's
            physics is never used.
        **task_kwargs: Gymnasium's constructor keyword arguments of the task
            (`forward_reward_weight`, `ctrl_cost_weight`, `healthy_reward`, ...; see
            `envs.tasks.TaskRules`).

    Raises:
        ValueError: on an unknown task, an option the task does not have, a bad precision,
            float64 without x64 enabled, float32 with x64 enabled, an unknown impl, float64
            or a capacity option (nconmax, njmax, on_overflow) with the wrong impl.
        ImportError: impl="warp" without warp-lang installed.
    """

    def __init__(
        self,
        name: str,
        *,
        solver_iterations: int | None = None,
        ls_iterations: int | None = None,
        precision: str | None = None,
        max_episode_steps: int | None = None,
        impl: str | None = None,
        nconmax: int | None = None,
        njmax: int | None = None,
        on_overflow: str | None = None,
        graph_mode: str | None = None,
        **task_kwargs: Any,
    ) -> None:
        known = task_options(name)  # validates the name
        unknown = sorted(set(task_kwargs) - set(known))
        if unknown:
            env_opts = list(ENV_OPTIONS)
            raise ValueError(
                f"{name} has no option(s) {', '.join(unknown)}; its options are: "
                f"{', '.join(list(known) + env_opts)}"
            )
        self.rules = TaskRules(name, **task_kwargs)
        self.spec = self.rules.spec
        warp_only = {
            "nconmax": nconmax,
            "njmax": njmax,
            "on_overflow": on_overflow,
            "graph_mode": graph_mode,
        }
        self.impl, self.precision = _impl_and_precision(impl, precision, warp_only)
        self._dtype = jnp.float64 if self.precision == "float64" else jnp.float32
        self.solver_iterations = int(
            DEFAULT_SOLVER_ITERATIONS if solver_iterations is None else solver_iterations
        )
        self.ls_iterations = int(DEFAULT_LS_ITERATIONS if ls_iterations is None else ls_iterations)
        if self.solver_iterations < 1 or self.ls_iterations < 1:
            raise ValueError(
                "solver_iterations and ls_iterations must be >= 1, got "
                f"{self.solver_iterations} and {self.ls_iterations}"
            )
        self.max_episode_steps = int(1000 if max_episode_steps is None else max_episode_steps)
        if self.max_episode_steps < 1:
            raise ValueError(f"max_episode_steps must be >= 1, got {self.max_episode_steps}")

        with mujoco_warnings_to_log(self.spec.xml_path):  # HalfCheetah's settotalmass
            mj_model = mujoco.MjModel.from_xml_path(self.spec.xml_path)
        mj_model.opt.iterations = self.solver_iterations
        mj_model.opt.ls_iterations = self.ls_iterations
        self.mj_model = mj_model
        self._warp: _WarpPhysics | None = None
        if self.impl == "warp":
            self._put_warp(mj_model, nconmax, njmax, on_overflow, graph_mode)
        else:
            self.nconmax = self.njmax = None
            self.on_overflow = self.graph_mode = None
            self.sys = mjx.put_model(mj_model, impl="jax")
            self._data0 = mjx.make_data(self.sys, impl="jax")  # mj_resetData: qpos0, zeros
        self.dt = self.rules.dt
        self._observation_size: int | None = None

    def _put_warp(
        self,
        mj_model: mujoco.MjModel,
        nconmax: int | None,
        njmax: int | None,
        on_overflow: str | None,
        graph_mode: str | None,
    ) -> None:
        """Check the MuJoCo Warp options and put the model on MuJoCo Warp's physics."""
        default_con, default_jmax = WARP_CAPACITY[self.spec.name]
        self.nconmax = int(default_con if nconmax is None else nconmax)
        self.njmax = int(default_jmax if njmax is None else njmax)
        if self.nconmax < 1 or self.njmax < 1:
            raise ValueError(f"nconmax and njmax must be >= 1, got {self.nconmax} and {self.njmax}")
        self.on_overflow = "raise" if on_overflow is None else on_overflow
        if self.on_overflow not in _ON_OVERFLOW:
            raise ValueError(f"on_overflow must be one of {_ON_OVERFLOW}, got {on_overflow!r}")
        self.graph_mode = graph_mode
        if graph_mode is not None and graph_mode not in GRAPH_MODES:
            raise ValueError(f"graph_mode must be one of {GRAPH_MODES}, got {graph_mode!r}")
        self._warp = _WarpPhysics(self.spec.name, mj_model, self.nconmax, self.njmax, graph_mode)
        self.sys = self._warp.sys
        self._data0 = self._warp.data0

    # ---------------------------------------------------------------------- brax interface
    @property
    def observation_size(self) -> int:
        """Observation length (from `jax.eval_shape` of `reset`, traced once, never compiled)."""
        if self._observation_size is None:
            key = jax.ShapeDtypeStruct((2,), jnp.uint32)
            self._observation_size = int(jax.eval_shape(self.reset, key).obs.shape[-1])
        return self._observation_size

    @property
    def action_size(self) -> int:
        """Number of actuators (action space [-1, 1] each)."""
        return int(self.mj_model.nu)

    @property
    def backend(self) -> str:
        """The physics backend, "mjx"."""
        return "mjx"

    def reset(self, rng: jax.Array) -> State:
        """Draw a reset state with Gymnasium's noise and return its `State`.

        Equal to `reset_to(*sample_reset_state(rng))`.

        Args:
            rng: a JAX PRNG key.

        Returns:
            The reset `State` (reward 0, done 0, steps 0).
        """
        return self.reset_to(*self.sample_reset_state(rng))

    def sample_reset_state(self, rng: jax.Array) -> tuple[jax.Array, jax.Array]:
        """Draw Gymnasium's reset noise: the `(qpos, qvel)` that `reset` starts from.

        qpos = init_qpos + U(-s, s); qvel = U(-s, s) (Hopper, Walker2d) or s * N(0, 1)
        (HalfCheetah), s = `reset_noise_scale`; the qpos noise comes from the first key of
        `jax.random.split(rng)`, the qvel noise from the second.

        Args:
            rng: a JAX PRNG key.

        Returns:
            `(qpos (nq,), qvel (nv,))` in the env's precision.
        """
        key_qpos, key_qvel = jax.random.split(rng)
        qpos_unit = jax.random.uniform(key_qpos, (self.spec.nq,), self._dtype)
        if self.rules.qvel_noise[0] == "normal":
            qvel_unit = jax.random.normal(key_qvel, (self.spec.nv,), self._dtype)
        else:
            qvel_unit = jax.random.uniform(key_qvel, (self.spec.nv,), self._dtype)
        return self.rules.reset_from_noise(jnp, qpos_unit, qvel_unit)

    @full_float32_matmuls
    def reset_to(self, qpos: jax.Array, qvel: jax.Array) -> State:
        """Return the `State` of Gymnasium's `reset` followed by `set_state(qpos, qvel)`.

        The physics data is reset (zero warm start), qpos and qvel are set and `forward` runs,
        so the observation equals Gymnasium's after `set_state`.

        Args:
            qpos: `(nq,)` positions.
            qvel: `(nv,)` velocities.

        Returns:
            A fresh `State` (reward 0, done 0, steps 0) at that physics state.
        """
        qpos = jnp.asarray(qpos, self._dtype)
        qvel = jnp.asarray(qvel, self._dtype)
        if qpos.shape != (self.spec.nq,) or qvel.shape != (self.spec.nv,):
            raise ValueError(
                f"{self.spec.name}: reset_to expects qpos ({self.spec.nq},) and qvel "
                f"({self.spec.nv},), got {qpos.shape} and {qvel.shape} (vmap for batches)"
            )
        data = self._data0.replace(qpos=qpos, qvel=qvel)
        if self._warp is None:
            data = mjx.forward(self.sys, data)
        else:
            data = self._warp.run(mjx.forward, data)
        obs = self.rules.observation(jnp, data.qpos, data.qvel)
        zero = jnp.zeros((), self._dtype)
        metrics = {k: zero for k in self.rules.info_keys() if k != "reward"}
        metrics.update(self.rules.reset_info(jnp, data.qpos))
        info = {"elapsed_steps": zero, "truncation": zero, "diverged": zero}
        if self._warp is not None:
            info["overflow"] = zero
        return State(
            pipeline_state=data, obs=obs, reward=zero, done=zero, metrics=metrics, info=info
        )

    @full_float32_matmuls
    def step(self, state: State, action: jax.Array) -> State:
        """Apply `action` for `frame_skip` physics steps and score the step as Gymnasium does.

        Args:
            state: the current `State`.
            action: `(nu,)` action; MuJoCo clamps it to the control range inside the physics,
                the control cost uses it unclipped.

        Returns:
            The next `State`; `done` = 1.0 on termination, never on truncation.
        """
        data0 = state.pipeline_state
        action = jnp.asarray(action, self._dtype)
        x_before = data0.qpos[0]
        n = self.spec.frame_skip
        if self._warp is None:
            data = physics_steps(self.sys, data0.replace(ctrl=action), n)
            overflow = None
        else:
            data = self._warp.run(lambda m, d: physics_steps(m, d, n), data0.replace(ctrl=action))
            overflow = self._warp.overflowed(data, raise_now=self.on_overflow == "raise")
        terms = self.rules.reward(jnp, x_before, data.qpos, data.qvel, action, self.dt)
        diverged = _diverged(data) | ~jnp.isfinite(terms["reward"])
        if overflow is not None:
            diverged = diverged | overflow
        terminated = self.rules.terminated(jnp, data.qpos, data.qvel)
        done = jnp.logical_or(terminated, diverged)
        obs = self.rules.observation(jnp, data.qpos, data.qvel)

        def keep(new: Any, old: Any) -> Any:
            return jnp.where(diverged, old, new)

        data = jax.tree_util.tree_map(keep, data, data0)
        obs = keep(obs, jnp.nan_to_num(state.obs, nan=0.0, posinf=0.0, neginf=0.0))
        zero = jnp.zeros((), self._dtype)
        reward = keep(terms.pop("reward").astype(self._dtype), zero)
        metrics = {**state.metrics}
        metrics.update({k: keep(v.astype(self._dtype), zero) for k, v in terms.items()})
        steps = state.info["elapsed_steps"] + 1
        info = {
            **state.info,
            "elapsed_steps": steps,
            "truncation": (steps >= self.max_episode_steps).astype(steps.dtype),
            "diverged": diverged.astype(self._dtype),
        }
        if overflow is not None:
            info["overflow"] = overflow.astype(self._dtype)
        return state.replace(
            pipeline_state=data,
            obs=obs,
            reward=reward,
            done=done.astype(self._dtype),
            metrics=metrics,
            info=info,
        )

    def __repr__(self) -> str:
        warp = (
            f", impl='warp', nconmax={self.nconmax}, njmax={self.njmax}"
            if self.impl == "warp"
            else ""
        )
        return (
            f"{type(self).__name__}({self.spec.name!r}, precision={self.precision!r}, "
            f"solver_iterations={self.solver_iterations}, ls_iterations={self.ls_iterations}"
            f"{warp})"
        )


def _impl_and_precision(
    impl: str | None, precision: str | None, warp_only: dict[str, Any]
) -> tuple[str, str]:
    """The env's physics implementation and precision, checked against each other and x64."""
    precision = "float32" if precision is None else precision
    if precision not in _PRECISIONS:
        raise ValueError(f"precision must be one of {_PRECISIONS}, got {precision!r}")
    resolved = "jax" if impl is None else impl
    if resolved not in IMPLS:
        raise ValueError(f"impl must be one of {IMPLS}, got {impl!r}")
    if resolved != "warp" and any(v is not None for v in warp_only.values()):
        given = ", ".join(k for k, v in warp_only.items() if v is not None)
        raise ValueError(f"{given}: only for impl='warp' (MuJoCo Warp's buffers)")
    if resolved == "warp" and precision == "float64":
        raise ValueError("impl='warp' runs in float32 only: use precision='float32'")
    x64 = bool(jax.config.read("jax_enable_x64"))
    if precision == "float64" and not x64:
        raise ValueError(
            "precision='float64' needs 64-bit JAX: set JAX_ENABLE_X64=1 before starting "
            "Python, or call jax.config.update('jax_enable_x64', True) before making the env"
        )
    if precision == "float32" and x64:
        raise ValueError(
            "precision='float32' needs jax_enable_x64 off (MJX mixes float64 into float32 "
            "physics when x64 is on): pass precision='float64', or disable x64"
        )
    return resolved, precision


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


class WarpCapacityError(RuntimeError):
    """A MuJoCo Warp contact or constraint buffer overflowed (see `MjxLocomotionEnv`)."""


class _WarpPhysics:
    """MuJoCo Warp physics of one task, with a state that batches like any JAX pytree.

    MuJoCo Warp keeps the contacts of ALL the worlds of a batch in one shared buffer
    (`naconmax` = worlds x `nconmax` entries, unbatched under `jax.vmap`) and marks its type
    `DataWarp` as a custom vmappable, so a batched `mjx.Data` has leaves without the batch
    dimension. Such a state cannot go through the code that treats env states as pytrees of
    batch-leading arrays (`jnp.where` over a batch, sharding, padding). So the env's states
    hold `mjx.Data` with `_impl` a plain dict of MuJoCo Warp's per-world fields only, and
    `run` builds the full `DataWarp` around each physics call: a fresh contact buffer sized
    for the batch being traced (`_buffer`, a `custom_vmap` whose batching rule sees the batch
    size), and MuJoCo Warp's static sizes. The buffer's contents are scratch: collision
    detection rewrites it at every physics step before anything reads it.
    """

    def __init__(
        self,
        task: str,
        mj_model: mujoco.MjModel,
        nconmax: int,
        njmax: int,
        graph_mode: str | None,
    ) -> None:
        try:  # the optional warp-lang, only for impl="warp"; MuJoCo Warp's types need it
            import warp
        except ImportError as e:
            raise ImportError(
                "impl='warp' needs MuJoCo Warp's dependency warp-lang 1.18.0: "
                "pip install 'mujoco-mjx[warp]' (or this package's 'warp' extra)"
            ) from e
        from mujoco.mjx.third_party.mujoco_warp._src.types import OverflowType
        from mujoco.mjx.warp import types as mjxw_types

        self._overflow_type = OverflowType
        if warp.config.log_level == warp.LOG_INFO:  # Warp's default: a banner, a line a kernel
            warp.config.log_level = warp.LOG_WARNING
        self.task, self.nconmax, self.njmax = task, nconmax, njmax
        self._DataWarp = mjxw_types.DataWarp
        # Buffer overflows; the solver's iteration-limit bits are not errors.
        self.capacity_bits = int(
            OverflowType.ALL & ~(OverflowType.ITERATIONS | OverflowType.LS_ITERATIONS)
        )
        mode = None if graph_mode is None else getattr(mjxw_types.GraphMode, graph_mode.upper())
        sys = mjx.put_model(mj_model, impl="warp", graph_mode=mode)
        # No kernel printf per overflowing world and step: overflows are checked here.
        self.sys = sys.replace(opt=sys.opt.replace(_impl=sys.opt._impl.replace(warn_overflow=0)))
        data = mjx.make_data(mj_model, impl="warp", naconmax=nconmax, njmax=njmax)
        impl = data._impl
        names = [f.name for f in dataclasses.fields(impl)]
        shared = set(mjxw_types.DATA_NON_VMAP)
        shared_values = {k: getattr(impl, k) for k in names if k in shared}
        self._static = {k: v for k, v in shared_values.items() if isinstance(v, int)}
        shared_arrays = {k: v for k, v in shared_values.items() if k not in self._static}
        # The contact buffer: the contact fields of leading dimension naconmax (worlds x
        # nconmax); the other shared arrays (the contact and pair counters, which collision
        # detection resets, and empty flex fields) are used as they are.
        self._per_world_buffer = {
            k: v
            for k, v in shared_arrays.items()
            if k.startswith("contact__") and v.ndim and v.shape[0] == nconmax
        }
        self._fixed = {k: v for k, v in shared_arrays.items() if k not in self._per_world_buffer}
        self._world_keys = tuple(k for k in names if k not in shared)
        self.data0 = data.replace(_impl={k: getattr(impl, k) for k in self._world_keys})
        self._buffer_fns: dict[int, Any] = {}
        self._raise_fn = _overflow_raiser(self._message)

    def _buffer_fn(self, worlds: int) -> Any:
        """The `custom_vmap` returning a zero contact buffer for `worlds` x the traced batch."""
        if worlds not in self._buffer_fns:
            per_world = self._per_world_buffer

            @jax.custom_batching.custom_vmap
            def buffer(x: jax.Array) -> dict[str, jax.Array]:
                del x
                return {
                    k: jnp.tile(jnp.asarray(v), (worlds,) + (1,) * (v.ndim - 1))
                    for k, v in per_world.items()
                }

            @buffer.def_vmap
            def _rule(axis_size: int, in_batched: Any, x: jax.Array) -> tuple[Any, Any]:
                # Under a further vmap, x[0] is still batched there: its rule multiplies again.
                out = self._buffer_fn(worlds * axis_size)(x[0] if in_batched[0] else x)
                return out, jax.tree_util.tree_map(lambda _: False, out)

            self._buffer_fns[worlds] = buffer
        return self._buffer_fns[worlds]

    def run(self, fn: Any, data: mjx.Data) -> mjx.Data:
        """`fn(sys, full_data)` on the state-form `data`; returns the state form again."""
        buffer = self._buffer_fn(1)(data.qpos)
        naconmax = next(iter(buffer.values())).shape[0] if buffer else self.nconmax
        static = {**self._static, "naconmax": naconmax, "naccdmax": naconmax}
        impl = self._DataWarp(**data._impl, **buffer, **self._fixed, **static)
        out = fn(self.sys, data.replace(_impl=impl))
        return out.replace(_impl={k: getattr(out._impl, k) for k in self._world_keys})

    def overflowed(self, data: mjx.Data, raise_now: bool) -> jax.Array:
        """Whether a buffer overflowed during the physics steps that produced `data`.

        MuJoCo Warp ORs overflow bits into each world's `overflow` at every step; the
        iteration-limit bits are ignored. With `raise_now`, a batch with any overflowing
        world raises `WarpCapacityError` on the host (one host callback per batch and step,
        only when it happens).
        """
        flags = jnp.bitwise_and(data._impl["overflow"], self.capacity_bits)
        if raise_now:
            flags = self._raise_fn(flags)
        return flags != 0

    def _message(self, worlds: int, bits: int) -> str:
        bit_types = self._overflow_type
        kinds = ", ".join(b.name for b in bit_types if b.value and bits & b.value) or "?"
        return (
            f"{self.task}: MuJoCo Warp buffer overflow ({kinds}) in {worlds} world(s): "
            f"the physics of that step dropped contacts or constraints. The buffers hold "
            f"nconmax={self.nconmax} contacts and njmax={self.njmax} constraint rows per world; "
            f"make the env with larger ones, e.g. envs.make({self.task!r}, impl='warp', "
            f"nconmax={2 * self.nconmax}, njmax={2 * self.njmax})"
        )


def _overflow_raiser(message: Any) -> Any:
    """A `custom_vmap` identity on overflow bits that raises `WarpCapacityError` if any is set.

    Unbatched it tests its one world; its batching rule reduces over the batch first, so the
    host callback sits behind one `lax.cond` per batch and step and runs only on an overflow
    (inside a further vmap the cond turns into a select: the callback then runs every step,
    and raises only when a count is non-zero).
    """

    def fail(worlds: Any, bits: Any) -> None:
        if int(worlds) > 0:
            raise WarpCapacityError(message(int(worlds), int(bits)))

    def check(worlds: jax.Array, bits: jax.Array) -> None:
        jax.lax.cond(worlds > 0, lambda: jax.debug.callback(fail, worlds, bits), lambda: None)

    @jax.custom_batching.custom_vmap
    def raiser(flags: jax.Array) -> jax.Array:
        check((flags != 0).astype(jnp.int32), flags)
        return flags

    @raiser.def_vmap
    def _rule(axis_size: int, in_batched: Any, flags: jax.Array) -> tuple[jax.Array, Any]:
        del axis_size
        if not in_batched[0]:
            return raiser(flags), False
        worlds = jnp.sum((flags != 0).astype(jnp.int32), axis=0)
        bits = jax.lax.reduce(flags, np.int32(0), jax.lax.bitwise_or, (0,))
        check(worlds, bits)
        return flags, True

    return raiser


def _diverged(data: mjx.Data) -> jax.Array:
    """C MuJoCo's instability test: any non-finite or |x| > 1e10 in qpos, qvel or qacc."""
    bad = [jnp.any(~(jnp.abs(x) <= MAX_VALUE)) for x in (data.qpos, data.qvel, data.qacc)]
    return bad[0] | bad[1] | bad[2]


def _task_class(task: str, doc: str) -> type[MjxLocomotionEnv]:
    """Make a thin named subclass for one task (a registry "module:Class" target)."""

    def __init__(self: MjxLocomotionEnv, **options: Any) -> None:
        MjxLocomotionEnv.__init__(self, task, **options)

    params = [
        inspect.Parameter(k, inspect.Parameter.KEYWORD_ONLY, default=None)
        for k in (*ENV_OPTIONS, *task_options(task))
    ]
    __init__.__signature__ = inspect.Signature(  # type: ignore[attr-defined]
        [inspect.Parameter("self", inspect.Parameter.POSITIONAL_OR_KEYWORD), *params]
    )
    cls_name = task.split("-")[0]
    return type(cls_name, (MjxLocomotionEnv,), {"__init__": __init__, "__doc__": doc})


HalfCheetah = _task_class(
    "HalfCheetah-v5", "Gymnasium's HalfCheetah-v5 on MJX (options: see `MjxLocomotionEnv`)."
)
Hopper = _task_class("Hopper-v5", "Gymnasium's Hopper-v5 on MJX (options: see `MjxLocomotionEnv`).")
Walker2d = _task_class(
    "Walker2d-v5", "Gymnasium's Walker2d-v5 on MJX (options: see `MjxLocomotionEnv`)."
)


def register_brax() -> None:
    """Register the three tasks in brax's registry (`brax.envs.get_environment(name)`).

    Called when this module is imported; calling it again is harmless.
    """
    for cls in (HalfCheetah, Hopper, Walker2d):
        brax_envs.register_environment(f"{cls.__name__}-v5", cls)


register_brax()
