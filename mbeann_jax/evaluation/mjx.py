"""The MJX evaluator: every episode of a batch (all individuals of all trials) in one jitted call.

:class:`MJXEvaluator` implements the evaluator interface of :mod:`mbeann_jax.evaluation.interface`
(``backend = "mjx"``) for any ``envs`` brax env, the toy task included; it is built from an
:class:`~mbeann_jax.evaluation.interface.EvalSpec` and never sees an algorithm's settings.

The lockstep program is :func:`mbeann_jax.evaluation.rollout.build_rollout`: its reset is
compiled once per batch size B, in parallel with the first rollout; rollouts are cached by
``(capacity, B)``, so a population of an already seen capacity bucket compiles nothing.

The episode queue
-----------------
A lockstep batch steps every episode until its longest one has ended, which on tasks with
early termination (Hopper, Walker2d: a robot that falls) spends most of the physics on
episodes that already ended. When the spec's ``slots`` resolve to S smaller than the padded
batch (:meth:`MJXEvaluator.slots_for`; ``spec.slots=None`` chooses S with
``evaluation.queue.default_slots``), the batch runs instead as a queue of episodes over S slots
(``evaluation.queue.build_queue_rollout``, one program per ``(capacity, B, S)``; by default
not for a task whose episodes never terminate early, :func:`can_terminate`): at every
chunk boundary a slot whose episode ended writes its results to that episode's row and takes
the next episode of the queue, reset from its own seed with its own network, normalizer and
clip. With several devices S counts the slots of all of them: each device runs its own queue
of its shard's episodes on S / devices slots (``shard_map``; no communication until the
results are gathered), and padding rows are never started. With S >= the padded batch the
lockstep program runs, exactly as without a queue. An episode's arithmetic is the same in
both programs (element-wise over the slots or the batch), so the results do not depend on S:
bitwise on the toy task, where S is a multiple of :data:`LANE_MULTIPLE` per device for the
reason below.

Padding invariance: the network is ``phenotype.forward``, whose weighted sums are accumulated
in a fixed order that trailing padding cannot change, so a network's outputs are bitwise the
same at every capacity; a K-trial batch (possibly in a larger bucket) therefore reproduces K
single-trial runs exactly. Episodes never interact, and every device's batch is padded to a
multiple of :data:`LANE_MULTIPLE` episodes, so that no episode lands in the scalar remainder of
an element-wise kernel (which XLA:CPU rounds differently from the vector body): the batch size
and the device count then do not change an episode either (tested on the toy task with 1 and 4
devices).

That last guarantee holds for the toy task, not for the MuJoCo tasks: there XLA's float32
kernels round an episode's physics differently depending on its position in the batch and on
the batch's size (``benchmarks/results/batch_invariance_cpu.md``: ten HalfCheetah-v5
episodes of 20 steps returned up to 0.008 differently when four other episodes came first in
a batch of the same padded size, and up to 0.003 in a batch padded to 32 rather than 16). The
chaotic dynamics amplify such differences over 1000 steps. So on MJX a run's trials in a
shared or larger batch take other paths than alone, equally valid ones (each still draws
exactly its own random numbers), and are not its bitwise copy. The native backend (float64,
one episode at a time) is bitwise the same in any batch.
"""

from __future__ import annotations

import concurrent.futures
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from mbeann_jax.bridge.phenotype import Population
from mbeann_jax.evaluation.interface import (
    EvalResult,
    EvalSpec,
    Evaluator,
    check_call,
    check_input_clip,
    get_evaluator,
    make_evaluator,
    resolve_backend,
)
from mbeann_jax.evaluation.queue import (
    EpisodeInputs,
    build_queue_rollout,
    default_slots,
    mbeann_network,
    round_slots,
)
from mbeann_jax.evaluation.rollout import (  # noqa: F401  (re-exported)
    LANE_MULTIPLE,
    RolloutCarry,
    build_reset,
    build_rollout,
    can_terminate,
    make_env,
    pad_batch,
    select_devices,
)

__all__ = [
    "LANE_MULTIPLE",
    "EvalResult",
    "EvalSpec",
    "Evaluator",
    "MJXEvaluator",
    "RolloutCarry",
    "SLOT_WORKSPACE",
    "build_reset",
    "build_rollout",
    "can_terminate",
    "get_evaluator",
    "make_env",
    "make_evaluator",
    "pad_batch",
    "resolve_backend",
    "select_devices",
]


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
            from jax.sharding import Mesh, NamedSharding, PartitionSpec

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
        for a task whose episodes never terminate early (:func:`can_terminate`; HalfCheetah:
        every episode runs to the step limit, so a queue would only run the batch in several
        waves), else ``evaluation.queue.default_slots`` (on a CPU an eighth of the batch, at
        least 64; on an accelerator the whole batch, where a loop step's cost is mostly fixed;
        within half an accelerator's memory when it is known, whole blocks of 16 per device).
        S counts the slots of all devices.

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
        from jax.sharding import PartitionSpec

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

    def evaluate(
        self,
        population: Population,
        norm_mean: np.ndarray,
        norm_std: np.ndarray,
        reset_seeds: np.ndarray,
        record_mask: np.ndarray,
        max_steps: int,
        input_clip: np.ndarray | None = None,
    ) -> EvalResult:
        """Run one episode per network (see the module docstring for the contract).

        The batch is padded to a multiple of ``LANE_MULTIPLE`` x the device count (copies
        of the last episode, not recorded), sharded along the mesh axis ``"batch"`` and the
        results are cut back to B. It runs as a queue over :meth:`slots_for` slots when
        those are fewer than the padded batch, as a lockstep batch otherwise.

        Args:
            population: compiled networks, batch shape (B,).
            norm_mean: (B, obs) normalizer means.
            norm_std: (B, obs) normalizer standard deviations.
            reset_seeds: (B,) uint32 reset seeds.
            record_mask: (B,) bool, episodes whose observations are summed.
            max_steps: episode length limit.
            input_clip: (B,) per-episode input clip bounds (inf: none), or None for the
                evaluator's ``obs_clip``.

        Returns:
            The :class:`EvalResult`.
        """
        weights = check_call(
            self, population, norm_mean, norm_std, reset_seeds, record_mask, max_steps
        )
        b, n = weights.shape[0], weights.shape[1]
        clip = check_input_clip(input_clip, b, self.obs_clip)
        b_pad = self.padded_batch(b)
        slots = self.slots_for(b, n)
        if slots is None:
            reset_fn, rollout_fn, compile_seconds = self.compiled(n, b_pad)
        else:
            queue_fn, compile_seconds = self.compiled_queue(n, b_pad, slots)

        t0 = time.perf_counter()
        batched = (
            weights,
            np.asarray(population.bias, np.float32),
            np.asarray(population.hidden_mask, bool),
            np.asarray(norm_mean, np.float32),
            np.asarray(norm_std, np.float32),
            clip,
            np.asarray(reset_seeds, np.uint32),
            np.asarray(record_mask, bool),
        )
        if slots is not None:
            return self._evaluate_queue(
                queue_fn, batched, b, b_pad, slots, int(max_steps), compile_seconds, t0
            )
        host = (*pad_batch(batched, b_pad, record_index=7), np.asarray(max_steps, np.int32))
        if self._batch_sharding is None:
            arrays = jax.device_put(host)
        else:
            shardings = (self._batch_sharding,) * 8 + (self._replicated,)
            arrays = jax.device_put(host, shardings)
        jax.block_until_ready(arrays)
        w, bias, mask, mean, std, clip_d, seeds, record, steps = arrays
        t1 = time.perf_counter()
        out = rollout_fn(w, bias, mask, mean, std, clip_d, reset_fn(seeds), record, steps)
        jax.block_until_ready(out)
        t2 = time.perf_counter()
        names = ("weights", "bias", "hidden_mask", "norm_mean", "norm_std", "input_clip")
        names = (*names, "reset_seeds")
        self.last_input_sharding = {
            k: (a.sharding, a.shape)
            for k, a in zip((*names, "record_mask", "max_steps"), arrays, strict=True)
        }
        out_names = ("returns", "lengths", "diverged", "obs_sum", "obs_sumsq", "obs_count")
        self.last_output_sharding = {
            k: (a.sharding, a.shape) for k, a in zip((*out_names, "steps_run"), out, strict=True)
        }
        ret, length, div, osum, osq, ocount, steps_run = jax.device_get(out)
        t3 = time.perf_counter()
        return EvalResult(
            returns=np.asarray(ret[:b], np.float64),
            lengths=np.asarray(length[:b], np.int64),
            diverged=np.asarray(div[:b], bool),
            obs_sum=np.asarray(osum[:b], np.float64),
            obs_sumsq=np.asarray(osq[:b], np.float64),
            obs_count=np.asarray(ocount[:b], np.float64),
            compile_seconds=compile_seconds,
            eval_seconds=t2 - t1,
            transfer_seconds=(t1 - t0) + (t3 - t2),
            compiled=compile_seconds > 0.0,
            steps_run=int(steps_run),
            executed_steps=b_pad * int(steps_run),
        )

    def _evaluate_queue(
        self,
        queue_fn: Any,
        batched: tuple[np.ndarray, ...],
        b: int,
        b_pad: int,
        slots: int,
        max_steps: int,
        compile_seconds: float,
        t0: float,
    ) -> EvalResult:
        """The queue path of :meth:`evaluate` (the host arrays checked and converted)."""
        per_device = b_pad // self.n_devices
        n_valid = np.clip(b - per_device * np.arange(self.n_devices), 0, per_device)
        host = (
            *pad_batch(batched, b_pad, record_index=7),
            n_valid.astype(np.int32),
            np.asarray(max_steps, np.int32),
        )
        if self._batch_sharding is None:
            arrays = jax.device_put(host)
        else:
            arrays = jax.device_put(host, (self._batch_sharding,) * 9 + (self._replicated,))
        jax.block_until_ready(arrays)
        t1 = time.perf_counter()
        out = queue_fn(*arrays)
        jax.block_until_ready(out)
        t2 = time.perf_counter()
        names = ("weights", "bias", "hidden_mask", "norm_mean", "norm_std", "input_clip")
        names = (*names, "reset_seeds", "record_mask", "queue_episodes", "max_steps")
        self.last_input_sharding = {
            k: (a.sharding, a.shape) for k, a in zip(names, arrays, strict=True)
        }
        out_names = ("returns", "lengths", "diverged", "obs_sum", "obs_sumsq", "obs_count")
        out_names = (*out_names, "queue_chunks", "queue_active_steps")
        self.last_output_sharding = {
            k: (a.sharding, a.shape) for k, a in zip(out_names, out, strict=True)
        }
        ret, length, div, osum, osq, ocount, chunks, _ = jax.device_get(out)
        t3 = time.perf_counter()
        chunks = np.asarray(chunks, np.int64)
        per_device_slots = slots // self.n_devices
        return EvalResult(
            returns=np.asarray(ret[:b], np.float64),
            lengths=np.asarray(length[:b], np.int64),
            diverged=np.asarray(div[:b], bool),
            obs_sum=np.asarray(osum[:b], np.float64),
            obs_sumsq=np.asarray(osq[:b], np.float64),
            obs_count=np.asarray(ocount[:b], np.float64),
            compile_seconds=compile_seconds,
            eval_seconds=t2 - t1,
            transfer_seconds=(t1 - t0) + (t3 - t2),
            compiled=compile_seconds > 0.0,
            steps_run=int(chunks.max()) * self.chunk_steps,
            executed_steps=int(chunks.sum()) * self.chunk_steps * per_device_slots,
            slots=int(slots),
        )
