"""MuJoCo Warp's physics for the MJX tasks (`envs.make(name, impl="warp")`).

MuJoCo Warp runs MuJoCo's kernels through XLA FFI, float32, with fixed contact and constraint
buffers per world (`WARP_CAPACITY`). `WarpPhysics` puts a task's model on it and keeps the
env's states plain batch-leading pytrees; a step that overflowed a buffer raises
`WarpCapacityError` or counts as diverged (the env's `on_overflow`). `warp_options` checks the
env's Warp options. warp-lang, which MuJoCo Warp needs, is optional (the package's `warp`
extra): it is imported only when a `WarpPhysics` is made.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from .quiet import output_to_log

with output_to_log("mujoco-mjx import"):  # its "Failed to import warp" line, without Warp
    from mujoco import mjx

__all__ = [
    "GRAPH_MODES",
    "ON_OVERFLOW",
    "WARP_CAPACITY",
    "WarpCapacityError",
    "WarpPhysics",
    "warp_options",
]

# What a step does when a buffer overflowed (the env's `on_overflow`).
ON_OVERFLOW = ("raise", "terminate")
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


class WarpCapacityError(RuntimeError):
    """A MuJoCo Warp contact or constraint buffer overflowed (see `MjxLocomotionEnv`)."""


def warp_options(
    task: str,
    nconmax: int | None,
    njmax: int | None,
    on_overflow: str | None,
    graph_mode: str | None,
) -> tuple[int, int, str, str | None]:
    """Check the env's MuJoCo Warp options and fill in their defaults.

    Args:
        task: the task name, a key of `WARP_CAPACITY`.
        nconmax: contacts per world, or None for `WARP_CAPACITY[task][0]`.
        njmax: constraint rows per world, or None for `WARP_CAPACITY[task][1]`.
        on_overflow: one of `ON_OVERFLOW`, or None for "raise".
        graph_mode: one of `GRAPH_MODES`, or None for MJX's choice (kept None).

    Returns:
        `(nconmax, njmax, on_overflow, graph_mode)`.

    Raises:
        ValueError: on a buffer size below 1 or an unknown `on_overflow` or `graph_mode`.
    """
    default_con, default_jmax = WARP_CAPACITY[task]
    nconmax = int(default_con if nconmax is None else nconmax)
    njmax = int(default_jmax if njmax is None else njmax)
    if nconmax < 1 or njmax < 1:
        raise ValueError(f"nconmax and njmax must be >= 1, got {nconmax} and {njmax}")
    mode = "raise" if on_overflow is None else on_overflow
    if mode not in ON_OVERFLOW:
        raise ValueError(f"on_overflow must be one of {ON_OVERFLOW}, got {on_overflow!r}")
    if graph_mode is not None and graph_mode not in GRAPH_MODES:
        raise ValueError(f"graph_mode must be one of {GRAPH_MODES}, got {graph_mode!r}")
    return nconmax, njmax, mode, graph_mode


class WarpPhysics:
    """MuJoCo Warp physics of one task, with a state that batches like any JAX pytree.

    MuJoCo Warp keeps the contacts of ALL the worlds of a batch in one shared buffer
    (`naconmax` = worlds x `nconmax` entries, unbatched under `jax.vmap`) and marks its type
    `DataWarp` as a custom vmappable, so a batched `mjx.Data` has leaves without the batch
    dimension. Such a state cannot go through the code that treats env states as pytrees of
    batch-leading arrays (`jnp.where` over a batch, sharding, padding). So the env's states
    hold `mjx.Data` with `_impl` a plain dict of MuJoCo Warp's per-world fields only, and
    `run` builds the full `DataWarp` around each physics call: a fresh contact buffer sized
    for the batch being traced (`_buffer_fn`, a `custom_vmap` whose batching rule sees the
    batch size), and MuJoCo Warp's static sizes. The buffer's contents are scratch: collision
    detection rewrites it at every physics step before anything reads it.

    Args:
        task: the task name (for the overflow message).
        mj_model: the task's MuJoCo model, solver settings applied.
        nconmax: contacts per world.
        njmax: constraint rows per world.
        graph_mode: one of `GRAPH_MODES`, or None for MJX's choice.

    Attributes:
        sys: the MJX model on MuJoCo Warp (its per-step overflow printing off).
        data0: the reset data in the env's state form (`_impl` a dict of per-world fields).
        capacity_bits: the overflow bits that are buffer overflows.

    Raises:
        ImportError: without warp-lang installed.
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
        # MuJoCo Warp's modules import warp-lang: on use too.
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
        """The `WarpCapacityError` text for `worlds` overflowing worlds and their OR-ed bits."""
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
