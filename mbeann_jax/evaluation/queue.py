"""Continuous batching: a queue of episodes run over a fixed set of device slots.

All E episodes of a call wait in a queue and S slots each run one: every chunk of
``chunk_steps`` steps steps all S slots, and at each chunk boundary a slot whose episode ended
writes its results to the episode's own row and takes the next episode (its reset state,
network, normalizer and clip), so finished episodes are not stepped on until the longest one
ends. An episode's outcome never depends on S, the queue order or its slot; when a queue pays
off against the lockstep batch, and how :func:`default_slots` chooses S, is in
``docs/scaling.md``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from mbeann_jax.evaluation.rollout import episode_step, network_step, where_active


class EpisodeInputs(NamedTuple):
    """What the queue runs: E episodes, each with its own network and normalizer.

    Attributes:
        params: pytree of per-episode network parameters, every leaf with leading axis E
            (for the MBEANN network: ``weights (E, N, N)``, ``bias (E, N)``,
            ``hidden_mask (E, N)``).
        mean: (E, obs) float32 normalizer means.
        std: (E, obs) float32 normalizer standard deviations.
        clip: (E,) float32 input clip bounds (inf: none).
        seeds: (E,) uint32 reset seeds: episode e starts from ``env.reset(PRNGKey(seeds[e]))``.
        record: (E,) bool, episodes whose observations are summed.
    """

    params: Any
    mean: jax.Array
    std: jax.Array
    clip: jax.Array
    seeds: jax.Array
    record: jax.Array


class EpisodeOutputs(NamedTuple):
    """Per-episode results, row e for episode e of :class:`EpisodeInputs`.

    Attributes:
        returns: (E,) float32 summed rewards.
        lengths: (E,) int32 steps taken.
        diverged: (E,) bool.
        obs_sum: (E, obs) float32 sum of the recorded observations.
        obs_sumsq: (E, obs) float32 sum of their squares.
        obs_count: (E,) float32 number of recorded observations.
    """

    returns: jax.Array
    lengths: jax.Array
    diverged: jax.Array
    obs_sum: jax.Array
    obs_sumsq: jax.Array
    obs_count: jax.Array


class QueueStats(NamedTuple):
    """How much work a call did.

    Attributes:
        chunks: chunks run.
        executed_slot_steps: ``chunks * chunk_steps * S``, the env steps the device computed
            (int32, as the loop counts; ``MJXEvaluator`` multiplies ``chunks`` out on the
            host, where it cannot overflow).
        active_slot_steps: the steps that belonged to a running episode (the sum of lengths).
    """

    chunks: jax.Array
    executed_slot_steps: jax.Array
    active_slot_steps: jax.Array


class _Slots(NamedTuple):
    """The loop's carry: S slots, the queue head and the outputs (E + 1 rows: the last one
    takes the writes of slots with nothing to write)."""

    episode: jax.Array  # (S,) int32 episode index of the slot, E when idle
    running: jax.Array  # (S,) bool: the episode has not ended
    env: Any  # env state, batch S
    net: Any  # network state, batch S
    params: Any  # network parameters, batch S
    mean: jax.Array
    std: jax.Array
    clip: jax.Array
    record: jax.Array
    ret: jax.Array
    length: jax.Array
    div: jax.Array
    osum: jax.Array
    osq: jax.Array
    ocount: jax.Array
    head: jax.Array  # () int32: the next episode of the queue
    chunks: jax.Array  # () int32
    active_steps: jax.Array  # () int32
    out: EpisodeOutputs


CPU_MIN_SLOTS = 64
"""Fewest slots on a CPU, whose cost is nearly proportional to the slot-steps executed."""

QUEUE_DEPTH = 8
"""Default episodes per slot on a CPU: the final chunks run with the queue empty and slots
idling until the longest remaining episode ends, a waste of up to S x (longest episode)
slot-steps; eight episodes per slot keep it a small part of the call's work."""

MEMORY_FRACTION = 0.5
"""Share of a device's memory the slots may take (the rest: the inputs, outputs, XLA)."""


def default_slots(
    episodes: int,
    n_devices: int = 1,
    platform: str = "cpu",
    slot_bytes: int | None = None,
    memory_bytes: int | None = None,
    multiple: int = 16,
) -> int:
    """The number of slots S for a call of ``episodes`` episodes.

    On a CPU a loop step costs about one episode-step per slot, so fewer slots waste less:
    ``S = max(episodes / QUEUE_DEPTH, CPU_MIN_SLOTS)``. On an accelerator a loop step's cost is
    mostly fixed (the physics' kernel launches and solver iterations) up to about ten thousand
    slots, so the number of loop steps, not the slots, sets the time, and a queue's longer loop
    costs more than the lockstep batch's idle slots save unless nearly every episode is short
    (``docs/scaling.md``, "Lockstep batch or episode queue"): S is the whole batch (lockstep).
    On both, S is at most ``MEMORY_FRACTION x memory_bytes / slot_bytes`` per device when both
    are known, rounded up to a multiple of ``multiple x n_devices`` (whole SIMD blocks on every
    device, so no episode runs in an element-wise kernel's remainder loop) and never more than
    the batch needs (``episodes`` rounded up the same way: a lockstep batch).

    Args:
        episodes: E, the episodes of the call.
        n_devices: devices the slots are spread over.
        platform: ``"cpu"`` or an accelerator's platform name (``"gpu"``, ``"tpu"``).
        slot_bytes: device memory one slot takes (its environment state, network and
            counters), or None.
        memory_bytes: one device's memory, or None.
        multiple: slots per device are a multiple of it.

    Returns:
        S.
    """
    if int(episodes) < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    if int(n_devices) < 1:
        raise ValueError(f"n_devices must be >= 1, got {n_devices}")
    unit = int(multiple) * int(n_devices)
    if platform == "cpu":
        slots = max(-(-int(episodes) // QUEUE_DEPTH), CPU_MIN_SLOTS * int(n_devices))
    else:
        slots = int(episodes)
    if slot_bytes and memory_bytes:
        fits = int(MEMORY_FRACTION * memory_bytes // slot_bytes) * int(n_devices)
        slots = min(slots, max(fits, unit))
    slots = -(-slots // unit) * unit
    return min(slots, -(-int(episodes) // unit) * unit)


def round_slots(slots: int, n_devices: int = 1, multiple: int = 16) -> int:
    """A requested slot count rounded up to whole SIMD blocks on every device.

    Args:
        slots: S as asked for (>= 1).
        n_devices: devices the slots are spread over.
        multiple: slots per device are a multiple of it.

    Returns:
        The slot count that runs.
    """
    if int(slots) < 1:
        raise ValueError(f"slots must be >= 1, got {slots}")
    unit = int(multiple) * int(n_devices)
    return -(-int(slots) // unit) * unit


def _take(tree: Any, index: jax.Array) -> Any:
    return jax.tree_util.tree_map(lambda a: a[index], tree)


def mbeann_network(
    n_inputs: int, n_outputs: int
) -> tuple[Callable[[Any, Any, jax.Array], tuple[Any, jax.Array]], Callable[[Any], Any]]:
    """``(net_step, net_init)`` of the MBEANN network for :func:`build_queue_rollout`.

    The parameters of one episode are ``(weights (N, N), bias (N,), hidden_mask (N,))`` of a
    compiled :class:`~mbeann_jax.bridge.phenotype.Population`; the step is the bridge's
    :func:`~mbeann_jax.bridge.phenotype.forward`.

    Args:
        n_inputs: I.
        n_outputs: O.

    Returns:
        ``(net_step, net_init)``.
    """

    def net_init(params):
        return jnp.zeros(params[1].shape, jnp.float32)

    return network_step(n_inputs, n_outputs), net_init


def build_queue_rollout(
    env: Any,
    net_step: Callable[[Any, Any, jax.Array], tuple[Any, jax.Array]],
    net_init: Callable[[Any], Any],
    slots: int,
    chunk_steps: int,
) -> Callable[[EpisodeInputs, jax.Array], tuple[EpisodeOutputs, QueueStats]]:
    """The (unjitted) queue rollout of ``env``.

    Args:
        env: a brax-style env (``reset(key)``, ``step(state, action)``, ``State.obs``,
            ``.reward``, ``.done`` and ``.info["diverged"]``).
        net_step: ``(params, state, x) -> (state, y)`` of ONE network (``y`` in [0, 1]).
        net_init: ``params -> state``: the initial (zero) node state of ONE network.
        slots: S, the number of episodes stepped at once.
        chunk_steps: steps between refills.

    Returns:
        ``rollout(inputs, max_steps, n_valid=None) -> (EpisodeOutputs, QueueStats)``: the
        queue holds the first ``n_valid`` episodes of ``inputs`` (a traced () int32; None:
        all E), so that padding rows that keep the program's shapes fixed are never run (their
        output rows stay zero).
    """
    if int(slots) < 1:
        raise ValueError(f"slots must be >= 1, got {slots}")
    if int(chunk_steps) < 1:
        raise ValueError(f"chunk_steps must be >= 1, got {chunk_steps}")
    program = _Program(
        jax.vmap(net_step),
        jax.vmap(net_init),
        jax.vmap(env.step),
        jax.vmap(lambda seed: env.reset(jax.random.PRNGKey(seed))),
        int(slots),
        int(chunk_steps),
    )

    def rollout(
        inputs: EpisodeInputs, max_steps: jax.Array, n_valid: jax.Array | None = None
    ) -> tuple[EpisodeOutputs, QueueStats]:
        n_episodes = inputs.seeds.shape[0]
        queued = jnp.asarray(n_episodes if n_valid is None else n_valid, jnp.int32)
        # Row E of every input is a copy of row 0: what an idle slot holds.
        padded = jax.tree_util.tree_map(lambda a: jnp.concatenate([a, a[:1]], axis=0), inputs)
        call = _Call(
            program,
            max_steps,
            jnp.clip(queued, 0, n_episodes),
            n_episodes,
            padded,
            program.v_reset(padded.seeds),  # (E + 1) states, every episode reset once
            jnp.zeros((program.n_slots, inputs.mean.shape[-1]), jnp.float32),
        )
        c = jax.lax.while_loop(call.busy, call.chunk, call.refill(call.initial()))
        outputs = jax.tree_util.tree_map(lambda a: a[:n_episodes], c.out)
        stats = QueueStats(
            chunks=c.chunks,
            executed_slot_steps=c.chunks * (program.n_chunk * program.n_slots),
            active_slot_steps=c.active_steps,
        )
        return outputs, stats

    return rollout


class _Program(NamedTuple):
    """What a queue program is built from: the batched functions and its sizes."""

    v_net: Any
    v_init: Any
    v_step: Any
    v_reset: Any
    n_slots: int
    n_chunk: int


class _Call(NamedTuple):
    """One traced call of a queue program: its inputs and the loop's pieces."""

    program: _Program
    max_steps: jax.Array
    queued: jax.Array  # () int32: the episodes of the queue (padding rows excluded)
    n_episodes: int
    padded: EpisodeInputs  # E + 1 rows
    reset_states: Any  # E + 1 env states
    zeros_obs: jax.Array  # (S, obs)

    def initial(self) -> _Slots:
        """Every slot idle, holding row E; the outputs zero."""
        n_slots, n_episodes, f32 = self.program.n_slots, self.n_episodes, jnp.float32
        obs_dim = self.zeros_obs.shape[-1]
        idle = jnp.full((n_slots,), n_episodes, jnp.int32)
        first = _take(self.padded, idle)
        out = EpisodeOutputs(
            returns=jnp.zeros((n_episodes + 1,), f32),
            lengths=jnp.zeros((n_episodes + 1,), jnp.int32),
            diverged=jnp.zeros((n_episodes + 1,), bool),
            obs_sum=jnp.zeros((n_episodes + 1, obs_dim), f32),
            obs_sumsq=jnp.zeros((n_episodes + 1, obs_dim), f32),
            obs_count=jnp.zeros((n_episodes + 1,), f32),
        )
        return _Slots(
            episode=idle,
            running=jnp.zeros((n_slots,), bool),
            env=_take(self.reset_states, idle),
            net=self.program.v_init(first.params),
            params=first.params,
            mean=first.mean,
            std=first.std,
            clip=first.clip,
            record=first.record,
            ret=jnp.zeros((n_slots,), f32),
            length=jnp.zeros((n_slots,), jnp.int32),
            div=jnp.zeros((n_slots,), bool),
            osum=self.zeros_obs,
            osq=self.zeros_obs,
            ocount=jnp.zeros((n_slots,), f32),
            head=jnp.zeros((), jnp.int32),
            chunks=jnp.zeros((), jnp.int32),
            active_steps=jnp.zeros((), jnp.int32),
            out=out,
        )

    def active(self, c: _Slots) -> jax.Array:
        return c.running & (c.length < self.max_steps)

    def one_step(self, c: _Slots, _: Any) -> tuple[_Slots, None]:
        active = self.active(c)
        p = self.program
        normalizer = (c.mean, c.std, c.clip)
        r = episode_step(p.v_net, p.v_step, c.params, c.net, c.env, normalizer, c.record, active)
        c = c._replace(
            env=where_active(active, r.env, c.env),
            net=where_active(active, r.net, c.net),
            running=c.running & ~(active & r.ended),
            ret=c.ret + jnp.where(active & ~r.diverged, r.reward, 0.0),
            length=c.length + active.astype(jnp.int32),
            div=c.div | (active & r.diverged),
            osum=c.osum + r.obs,
            osq=c.osq + r.obs * r.obs,
            ocount=c.ocount + r.recorded.astype(jnp.float32),
            active_steps=c.active_steps + jnp.sum(active, dtype=jnp.int32),
        )
        return c, None

    def write_out(self, c: _Slots, finished: jax.Array) -> EpisodeOutputs:
        """The outputs with the finished slots' episodes written to their rows."""
        row = jnp.where(finished, c.episode, self.n_episodes)
        o = c.out
        return EpisodeOutputs(
            returns=o.returns.at[row].set(c.ret),
            lengths=o.lengths.at[row].set(c.length),
            diverged=o.diverged.at[row].set(c.div),
            obs_sum=o.obs_sum.at[row].set(c.osum),
            obs_sumsq=o.obs_sumsq.at[row].set(c.osq),
            obs_count=o.obs_count.at[row].set(c.ocount),
        )

    def start(self, c: _Slots, free: jax.Array) -> _Slots:
        """The free slots take the next episodes of the queue, in slot order."""
        n_episodes = self.n_episodes
        rank = jnp.cumsum(free.astype(jnp.int32)) - 1
        wanted = c.head + rank
        episode = jnp.where(free, jnp.where(wanted < self.queued, wanted, n_episodes), c.episode)
        starting = free & (episode < n_episodes)
        new = _take(self.padded, episode)
        fresh_env = _take(self.reset_states, episode)
        zero_f = jnp.zeros((self.program.n_slots,), jnp.float32)
        return c._replace(
            episode=episode,
            running=jnp.where(free, starting, c.running),
            env=where_active(starting, fresh_env, c.env),
            net=where_active(starting, self.program.v_init(new.params), c.net),
            params=where_active(starting, new.params, c.params),
            mean=where_active(starting, new.mean, c.mean),
            std=where_active(starting, new.std, c.std),
            clip=where_active(starting, new.clip, c.clip),
            record=where_active(starting, new.record, c.record),
            ret=jnp.where(free, zero_f, c.ret),
            length=jnp.where(free, 0, c.length),
            div=jnp.where(free, False, c.div),
            osum=where_active(free, self.zeros_obs, c.osum),
            osq=where_active(free, self.zeros_obs, c.osq),
            ocount=jnp.where(free, zero_f, c.ocount),
            head=jnp.minimum(c.head + jnp.sum(free, dtype=jnp.int32), self.queued),
        )

    def refill(self, c: _Slots) -> _Slots:
        """Write out the slots whose episode ended and start the next ones."""
        holding = c.episode < self.n_episodes
        finished = holding & ~self.active(c)
        c = c._replace(out=self.write_out(c, finished))
        free = ~holding | finished
        waiting = c.head < self.queued
        return jax.lax.cond(
            jnp.any(free) & waiting,
            lambda c: self.start(c, free),
            lambda c: c._replace(
                episode=jnp.where(free, self.n_episodes, c.episode),
                running=c.running & ~free,
            ),
            c,
        )

    def chunk(self, c: _Slots) -> _Slots:
        c, _ = jax.lax.scan(self.one_step, c, None, length=self.program.n_chunk)
        return self.refill(c._replace(chunks=c.chunks + 1))

    def busy(self, c: _Slots) -> jax.Array:
        return (c.head < self.queued) | jnp.any(c.episode < self.n_episodes)
