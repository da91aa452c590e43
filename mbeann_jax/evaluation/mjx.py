"""The MJX evaluator: every episode of a batch (all individuals of all trials) in one jitted call.

:class:`MJXEvaluator` (``backend = "mjx"``) runs any ``envs`` brax env, the toy task included,
either in lockstep (``rollout.build_rollout``, programs cached by capacity and padded batch) or,
when the spec's ``slots`` are fewer than the padded batch, as a queue of episodes over those
slots (``queue.build_queue_rollout``), sharded over the spec's devices. Why its results do not
depend on the batch, the slots or the devices (bitwise on the toy task, to float32 rounding on
the MuJoCo tasks) is in ``docs/architecture.md``.
"""

from __future__ import annotations

import concurrent.futures
import time
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from mbeann_jax.evaluation.queue import (
    EpisodeInputs,
    build_queue_rollout,
    default_slots,
    mbeann_network,
    round_slots,
)
from mbeann_jax.evaluation.rollout import (
    LANE_MULTIPLE,
    build_reset,
    build_rollout,
    can_terminate,
    make_env,
    pad_batch,
    select_devices,
)
from mbeann_jax.evaluation.spec import EvalSpec
from mbeann_jax.evaluation.types import EvalBatch, EvalResult

__all__ = ["SLOT_WORKSPACE", "MJXEvaluator"]

_INPUTS = (
    "weights",
    "bias",
    "hidden_mask",
    "norm_mean",
    "norm_std",
    "input_clip",
    "reset_seeds",
    "record_mask",
)
_OUTPUTS = ("returns", "lengths", "diverged", "obs_sum", "obs_sumsq", "obs_count")


SLOT_WORKSPACE = 4
"""Device memory of one queue slot, as a multiple of the state it carries (environment state,
network parameters and node values, statistics): a physics step's temporaries (MJX's
constraint and solver arrays) come on top of the state. Used only for the default slot count
on an accelerator whose memory size is known."""


def _device_memory(device: Any) -> int | None:
    """A device's memory in bytes (``memory_stats()["bytes_limit"]``), or None if unknown."""
    try:
        stats = device.memory_stats()
    except Exception:  # noqa: BLE001  (backends without memory statistics)
        return None
    limit = (stats or {}).get("bytes_limit")
    return int(limit) if limit else None


class MJXEvaluator:
    """The JAX evaluator (MJX tasks and the pure-JAX toy task); see the module docstring.

    Args:
        spec: the evaluation spec (``spec.devices``: how many local devices to shard the
            batch over, None: all; ``spec.slots``: the episode queue's slots over all of
            them, None: :func:`~mbeann_jax.evaluation.queue.default_slots` per call).

    Attributes:
        env: the environment.
        devices: the devices the batch is sharded over (one: no sharding, the plain path).
        mesh: the one-axis ``("batch",)`` mesh over ``devices`` (None with one device).
        n_compiles: programs compiled so far (one per (capacity, padded batch) seen, the
            lockstep batch's reset and rollout or the queue's one program).
        compile_seconds_total: total compile time.
        last_input_sharding: the last call's device inputs, ``{name: (Sharding, shape)}``
            (see :meth:`placement`).
        last_output_sharding: the same for its device outputs.
    """

    backend = "mjx"

    def __init__(self, spec: EvalSpec) -> None:
        if not isinstance(spec, EvalSpec):
            raise ValueError(f"MJXEvaluator takes an EvalSpec, got {type(spec).__name__}")
        self.spec = spec
        self.task = spec.task
        self.devices = select_devices(spec.devices)
        self.physics = spec.resolved_physics
        physics = {} if self.physics == "jax" else {"impl": self.physics}
        self.env = make_env(spec.task, **spec.env_options, **physics)
        self.observation_size = int(self.env.observation_size)
        self.action_size = int(self.env.action_size)
        self.chunk_steps = int(spec.chunk_steps)
        self.obs_clip = None if spec.obs_clip is None else float(spec.obs_clip)
        self._reset = build_reset(self.env)
        self._rollout = build_rollout(
            self.env, self.observation_size, self.action_size, self.chunk_steps, self.obs_clip
        )
        self._net_step, self._net_init = mbeann_network(self.observation_size, self.action_size)
        self._state_bytes: int | None = None
        self.terminates = can_terminate(self.env)
        if len(self.devices) > 1:
            self.mesh = Mesh(np.array(self.devices), ("batch",))
            self._batch_sharding = NamedSharding(self.mesh, PartitionSpec("batch"))
            self._replicated = NamedSharding(self.mesh, PartitionSpec())
        else:
            self.mesh = None
            self._batch_sharding = self._replicated = None
        self._cache: dict[tuple, Any] = {}
        self.n_compiles = 0
        self.compile_seconds_total = 0.0
        self.last_input_sharding: dict[str, Any] = {}
        self.last_output_sharding: dict[str, Any] = {}

    @property
    def n_devices(self) -> int:
        """How many devices the batch is sharded over."""
        return len(self.devices)

    def padded_batch(self, batch: int) -> int:
        """``batch`` rounded up to a multiple of ``LANE_MULTIPLE`` x the device count.

        Every device's shard is a whole number of SIMD-width blocks, so no episode falls into
        the remainder loop of an element-wise kernel, whose rounding can differ from the
        vectorised body by an ulp: a network's episode is then computed the same way at every
        batch size and device count.

        Args:
            batch: number of episodes B.

        Returns:
            The batch size the programs run.
        """
        unit = self.n_devices * LANE_MULTIPLE
        return -(-int(batch) // unit) * unit

    def slot_bytes(self, capacity: int) -> int:
        """Estimated device memory of one queue slot with networks of ``capacity`` nodes.

        The bytes of one episode's environment state, network parameters, node values and
        statistics, times :data:`SLOT_WORKSPACE`.

        Args:
            capacity: node capacity N.

        Returns:
            Bytes.
        """
        if self._state_bytes is None:
            state = jax.eval_shape(self._reset, jax.ShapeDtypeStruct((1,), jnp.uint32))
            self._state_bytes = sum(
                int(np.prod(x.shape)) * x.dtype.itemsize for x in jax.tree_util.tree_leaves(state)
            )
        n, d = int(capacity), self.observation_size
        network = 4 * n * n + 4 * n + n + 4 * n  # weights, bias, hidden mask, node values
        statistics = 4 * (4 * d) + 32  # mean, std, sum, sum of squares; counters
        return SLOT_WORKSPACE * (self._state_bytes + network + statistics)

    def slots_for(self, batch: int, capacity: int | None = None) -> int | None:
        """The queue slots S that a call of ``batch`` episodes runs, or None for lockstep.

        ``spec.slots`` rounded up to a multiple of ``LANE_MULTIPLE`` x the device count
        (``evaluation.queue.round_slots``), or with ``spec.slots=None`` the default: lockstep
        for a task whose episodes never terminate early (``rollout.can_terminate``: a queue
        would only run the batch in several waves), else ``evaluation.queue.default_slots``
        (within half an accelerator's memory when it is known). S counts the slots of all
        devices.

        Args:
            batch: number of episodes B.
            capacity: node capacity N (for the memory bound of the default; None: no bound).

        Returns:
            S, or None when S >= the padded batch (the lockstep batch runs).
        """
        padded = self.padded_batch(batch)
        if self.spec.slots is None and not self.terminates:
            return None
        if self.spec.slots is None:
            platform = self.devices[0].platform
            memory = slot = None
            if platform != "cpu" and capacity is not None:
                memory = _device_memory(self.devices[0])
                slot = self.slot_bytes(capacity) if memory else None
            slots = default_slots(batch, self.n_devices, platform, slot, memory, LANE_MULTIPLE)
        else:
            slots = round_slots(self.spec.slots, self.n_devices, LANE_MULTIPLE)
        return slots if slots < padded else None

    def placement(self) -> dict[str, Any]:
        """Where the last :meth:`evaluate` call put its device arrays.

        Returns:
            ``{"devices": [str], "inputs": {name: info}, "outputs": {name: info}}`` where
            ``info`` is ``{"devices": [device ids holding a shard], "shape": global shape,
            "shard_shape": shape of one device's shard}``.
        """

        def info(arrays):
            return {
                k: {
                    "devices": sorted(d.id for d in sh.device_set),
                    "shape": list(shape),
                    "shard_shape": list(sh.shard_shape(shape)),
                }
                for k, (sh, shape) in arrays.items()
            }

        return {
            "devices": [str(d) for d in self.devices],
            "inputs": info(self.last_input_sharding),
            "outputs": info(self.last_output_sharding),
        }

    def _with_sharding(self, tree: Any, sharding: Any) -> Any:
        """``ShapeDtypeStruct``s of ``tree`` carrying ``sharding`` (unchanged when None)."""
        if sharding is None:
            return tree
        return jax.tree_util.tree_map(
            lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=sharding), tree
        )

    def _compile_all(self, jobs: list[tuple[tuple, Any, tuple, Any]]) -> float:
        """Compile ``(key, fn, args, out_shardings)`` jobs, concurrently (XLA compiles outside
        the GIL)."""
        if not jobs:
            return 0.0
        t0 = time.perf_counter()

        def one(job):
            key, fn, args, out_shardings = job
            jitted = (
                jax.jit(fn) if out_shardings is None else jax.jit(fn, out_shardings=out_shardings)
            )
            return key, jitted.lower(*args).compile()

        if len(jobs) == 1:
            results = [one(jobs[0])]
        else:
            with concurrent.futures.ThreadPoolExecutor(len(jobs)) as pool:
                results = list(pool.map(one, jobs))
        for key, compiled in results:
            self._cache[key] = compiled
        seconds = time.perf_counter() - t0
        self.n_compiles += len(jobs)
        self.compile_seconds_total += seconds
        return seconds

    def compiled(self, capacity: int, batch: int) -> tuple[Any, Any, float]:
        """The compiled reset (per batch) and rollout (per capacity and batch).

        A missing reset and rollout are compiled at the same time in two threads. With several
        devices the programs are those of the padded batch (:meth:`padded_batch`); they take
        and return batch-sharded arrays (``max_steps`` and ``steps_run`` replicated).

        Args:
            capacity: node capacity N.
            batch: number of episodes B (padded as :meth:`padded_batch` says).

        Returns:
            ``(reset, rollout, compile seconds spent in this call)``.
        """
        n, b, d = int(capacity), self.padded_batch(batch), self.observation_size
        sds = jax.ShapeDtypeStruct
        bs, rep = self._batch_sharding, self._replicated
        seeds = sds((b,), jnp.uint32)
        jobs = []
        if ("reset", b) not in self._cache or ("rollout", n, b) not in self._cache:
            env_state = jax.eval_shape(self._reset, seeds)
        if ("reset", b) not in self._cache:
            out_sh = None if bs is None else jax.tree_util.tree_map(lambda _: bs, env_state)
            jobs.append((("reset", b), self._reset, (self._with_sharding(seeds, bs),), out_sh))
        if ("rollout", n, b) not in self._cache:
            args = (
                sds((b, n, n), jnp.float32),
                sds((b, n), jnp.float32),
                sds((b, n), jnp.bool_),
                sds((b, d), jnp.float32),
                sds((b, d), jnp.float32),
                sds((b,), jnp.float32),
                env_state,
                sds((b,), jnp.bool_),
            )
            args = (*self._with_sharding(args, bs), self._with_sharding(sds((), jnp.int32), rep))
            out_sh = None if bs is None else (bs, bs, bs, bs, bs, bs, rep)  # outputs
            jobs.append((("rollout", n, b), self._rollout, args, out_sh))
        seconds = self._compile_all(jobs)
        return self._cache[("reset", b)], self._cache[("rollout", n, b)], seconds

    def _queue_program(self, slots: int):
        """The (unjitted) queue program over all devices: every device runs its own queue of
        its shard's episodes on ``slots / n_devices`` slots."""
        per_device = int(slots) // self.n_devices
        rollout = build_queue_rollout(
            self.env, self._net_step, self._net_init, per_device, self.chunk_steps
        )

        def run(weights, bias, mask, mean, std, clip, seeds, record, n_valid, max_steps):
            inputs = EpisodeInputs((weights, bias, mask), mean, std, clip, seeds, record)
            out, stats = rollout(inputs, max_steps, n_valid[0])
            return (*out, stats.chunks[None], stats.active_slot_steps[None])

        if self.mesh is None:
            return run
        batch = PartitionSpec("batch")
        return jax.shard_map(
            run,
            mesh=self.mesh,
            in_specs=(batch,) * 9 + (PartitionSpec(),),
            out_specs=(batch,) * 8,
            check_vma=False,
        )

    def compiled_queue(self, capacity: int, batch: int, slots: int) -> tuple[Any, float]:
        """The compiled queue program (per capacity, padded batch and slot count).

        It takes the padded batch's ``weights``, ``bias``, ``hidden_mask``, ``norm_mean``,
        ``norm_std``, ``input_clip``, ``reset_seeds``, ``record_mask`` and ``(devices,)`` int32
        counts of each device's real (unpadded) episodes, batch-sharded, and the replicated
        ``max_steps``; it returns the six per-episode results and, per device, the chunks
        its loop ran and the slot-steps of running episodes.

        Args:
            capacity: node capacity N.
            batch: number of episodes B (padded as :meth:`padded_batch` says).
            slots: S over all devices (a multiple of ``LANE_MULTIPLE`` x the device count).

        Returns:
            ``(program, compile seconds spent in this call)``.
        """
        n, b, d = int(capacity), self.padded_batch(batch), self.observation_size
        s = int(slots)
        if s % (LANE_MULTIPLE * self.n_devices):
            raise ValueError(
                f"slots must be a multiple of {LANE_MULTIPLE * self.n_devices} "
                f"({LANE_MULTIPLE} per device), got {s}"
            )
        key = ("queue", n, b, s)
        seconds = 0.0
        if key not in self._cache:
            sds = jax.ShapeDtypeStruct
            bs, rep = self._batch_sharding, self._replicated
            args = (
                sds((b, n, n), jnp.float32),
                sds((b, n), jnp.float32),
                sds((b, n), jnp.bool_),
                sds((b, d), jnp.float32),
                sds((b, d), jnp.float32),
                sds((b,), jnp.float32),
                sds((b,), jnp.uint32),
                sds((b,), jnp.bool_),
                sds((self.n_devices,), jnp.int32),
            )
            args = (*self._with_sharding(args, bs), self._with_sharding(sds((), jnp.int32), rep))
            seconds = self._compile_all([(key, self._queue_program(s), args, None)])
        return self._cache[key], seconds

    def compiled_shapes(self) -> list[tuple[int, int]]:
        """The ``(capacity, batch)`` shapes with a compiled rollout or queue (batch padded).

        Returns:
            The shapes, in compile order.
        """
        return [(k[1], k[2]) for k in self._cache if k[0] in ("rollout", "queue")]

    def evaluate(self, batch: EvalBatch, max_steps: int) -> EvalResult:
        """Run one episode per network (the :class:`~mbeann_jax.evaluation.types.Evaluator`
        contract).

        The batch is padded to a multiple of ``LANE_MULTIPLE`` x the device count (copies
        of the last episode, not recorded), sharded along the mesh axis ``"batch"`` and the
        results are cut back to B. It runs as a queue over :meth:`slots_for` slots when
        those are fewer than the padded batch, as a lockstep batch otherwise.

        Args:
            batch: the episodes (:class:`~mbeann_jax.evaluation.types.EvalBatch`).
            max_steps: episode length limit.

        Returns:
            The :class:`~mbeann_jax.evaluation.types.EvalResult`.
        """
        weights, clip = batch.validate(self, max_steps)
        b, n = weights.shape[0], weights.shape[1]
        b_pad = self.padded_batch(b)
        slots = self.slots_for(b, n)
        if slots is None:
            reset_fn, rollout_fn, compile_seconds = self.compiled(n, b_pad)
        else:
            queue_fn, compile_seconds = self.compiled_queue(n, b_pad, slots)
        t0 = time.perf_counter()
        population = batch.population
        arrays = (
            weights,
            np.asarray(population.bias, np.float32),
            np.asarray(population.hidden_mask, bool),
            np.asarray(batch.norm_mean, np.float32),
            np.asarray(batch.norm_std, np.float32),
            clip,
            np.asarray(batch.reset_seeds, np.uint32),
            np.asarray(batch.record_mask, bool),
        )
        padded = pad_batch(arrays, b_pad, record_index=7)
        steps = np.asarray(max_steps, np.int32)
        if slots is None:

            def lockstep(w, bias, mask, mean, std, clip_d, seeds, record, steps):
                state = reset_fn(seeds)
                return rollout_fn(w, bias, mask, mean, std, clip_d, state, record, steps)

            host = (*padded, steps)
            names = (*_OUTPUTS, "steps_run")
            out, timing = self._run_program(lockstep, host, _INPUTS, names, t0, compile_seconds)
            steps_run = int(out[6])
            return _result(out, b, timing, steps_run=steps_run, executed_steps=b_pad * steps_run)
        per_device = b_pad // self.n_devices
        n_valid = np.clip(b - per_device * np.arange(self.n_devices), 0, per_device)
        host = (*padded, n_valid.astype(np.int32), steps)
        names = (*_OUTPUTS, "queue_chunks", "queue_active_steps")
        in_names = (*_INPUTS, "queue_episodes")
        out, timing = self._run_program(queue_fn, host, in_names, names, t0, compile_seconds)
        chunks = np.asarray(out[6], np.int64)
        return _result(
            out,
            b,
            timing,
            steps_run=int(chunks.max()) * self.chunk_steps,
            executed_steps=int(chunks.sum()) * self.chunk_steps * (slots // self.n_devices),
            slots=int(slots),
        )

    def _run_program(
        self,
        fn: Callable,
        host: tuple,
        in_names: tuple[str, ...],
        out_names: tuple[str, ...],
        t0: float,
        compile_seconds: float,
    ) -> tuple[tuple, dict[str, Any]]:
        """Put ``host`` on the devices (batch-sharded, the last array, ``max_steps``,
        replicated), run ``fn`` on it and fetch its outputs; record where the arrays were.

        Returns:
            ``(outputs on the host, the call's timings as EvalResult fields)``; the transfer
            time counts from ``t0``, when the host arrays began to be made.
        """
        if self._batch_sharding is None:
            arrays = jax.device_put(host)
        else:
            shardings = (self._batch_sharding,) * (len(host) - 1) + (self._replicated,)
            arrays = jax.device_put(host, shardings)
        jax.block_until_ready(arrays)
        t1 = time.perf_counter()
        out = fn(*arrays)
        jax.block_until_ready(out)
        t2 = time.perf_counter()
        names = (*in_names, "max_steps")
        self.last_input_sharding = {
            k: (a.sharding, a.shape) for k, a in zip(names, arrays, strict=True)
        }
        self.last_output_sharding = {
            k: (a.sharding, a.shape) for k, a in zip(out_names, out, strict=True)
        }
        host_out = jax.device_get(out)
        t3 = time.perf_counter()
        return host_out, {
            "compile_seconds": compile_seconds,
            "eval_seconds": t2 - t1,
            "transfer_seconds": (t1 - t0) + (t3 - t2),
            "compiled": compile_seconds > 0.0,
        }


def _result(out: tuple, b: int, timing: dict[str, Any], **counts: Any) -> EvalResult:
    """The :class:`EvalResult` of a compiled rollout's first six outputs, cut to the B episodes."""
    ret, length, div, osum, osq, ocount = out[:6]
    return EvalResult(
        returns=np.asarray(ret[:b], np.float64),
        lengths=np.asarray(length[:b], np.int64),
        diverged=np.asarray(div[:b], bool),
        obs_sum=np.asarray(osum[:b], np.float64),
        obs_sumsq=np.asarray(osq[:b], np.float64),
        obs_count=np.asarray(ocount[:b], np.float64),
        **timing,
        **counts,
    )
