"""MJX mirrors of Gymnasium's HalfCheetah-v5, Hopper-v5 and Walker2d-v5 (JAX or Warp physics).

Each environment implements brax's interface (`brax.envs.base.Env`) with the MJX `Data` as
`State.pipeline_state`, so brax's wrappers and trainers run on it unchanged. The MuJoCo model
is Gymnasium's own XML; the task rules (observation, reward, health, reset noise) come from
`envs.tasks`, shared with the native MuJoCo backend. `impl="jax"` (default) is MJX's JAX
physics, stepped by `envs.integrator`; `impl="warp"` runs MuJoCo Warp's kernels through XLA FFI
(`envs.warp_physics`: float32, fixed per-world buffers `WARP_CAPACITY`; a step that overflows
one raises `WarpCapacityError` or, with `on_overflow="terminate"`, counts as diverged;
these names and `GRAPH_MODES` are importable from here too). The episode contract the
evaluators rely on (`done` on termination only, `info["elapsed_steps"]`, `info["truncation"]`,
`info["diverged"]`, the metrics) is in `docs/architecture.md` ("envs/").

Example:
    >>> import jax
    >>> from mbeann_jax import envs
    >>> env = envs.make("Hopper-v5")
    >>> state = jax.jit(env.reset)(jax.random.PRNGKey(0))
    >>> state = jax.jit(env.step)(state, jax.numpy.zeros(env.action_size))
"""

from __future__ import annotations

import functools
import inspect
from typing import Any

import jax
import jax.numpy as jnp
import mujoco

from .integrator import physics_steps
from .quiet import mujoco_warnings_to_log, output_to_log
from .tasks import TaskRules, task_options
from .warp_physics import GRAPH_MODES, WARP_CAPACITY, WarpCapacityError, WarpPhysics, warp_options

with output_to_log("mujoco-mjx import"):  # its "Failed to import warp" line, without Warp
    from brax import envs as brax_envs
    from brax.envs.base import Env, State
    from mujoco import mjx

__all__ = [
    "DEFAULT_LS_ITERATIONS",
    "DEFAULT_SOLVER_ITERATIONS",
    "GRAPH_MODES",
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
        self._warp: WarpPhysics | None = None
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
        options = warp_options(self.spec.name, nconmax, njmax, on_overflow, graph_mode)
        self.nconmax, self.njmax, self.on_overflow, self.graph_mode = options
        self._warp = WarpPhysics(self.spec.name, mj_model, self.nconmax, self.njmax, graph_mode)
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
