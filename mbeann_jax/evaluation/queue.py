"""Continuous batching: a queue of episodes run over a fixed set of device slots.

A generation's episodes end at very different steps on tasks with early termination (a Hopper
that falls ends after a few dozen steps, one that hops runs 1000). Stepping the whole batch in
lockstep until its longest episode ends spends most of the physics on episodes that already
ended. Here all E episodes of a call wait in a queue and ``S`` slots each run one of them:

* every chunk of ``chunk_steps`` steps (one ``lax.scan``) steps all S slots with ``vmap``;
  a slot whose episode has ended (termination, truncation at ``max_steps``, divergence) is
  frozen for the rest of the chunk;
* at each chunk boundary the slots whose episode ended write its results to the episode's own
  row of the outputs and take the next episodes of the queue, in slot order: the environment
  starts from that episode's own reset state, the node state is zeroed, and the slot takes the
  episode's network, normalizer and input clip;
* a ``lax.while_loop`` runs chunks until the queue is empty and every slot has finished.

Every episode is reset once, in one batched reset of all E episodes before the loop (from its
own seed, as a lockstep batch resets), and a refill gathers the reset states of the episodes it
starts. Resetting the S slots inside the loop instead would compute S resets at every refill
that starts any episode, most of them discarded: about one reset (an MJX reset is an
``mjx.forward``, roughly a step) per slot per chunk. The reset states take the memory of E
environment states, as the lockstep batch's do; a physics step's temporaries, which are larger,
exist for the S slots only.

An episode's outcome depends only on its own network, seed, normalizer and clip: never on S,
on the queue order or on the slot it ran in (the per-step arithmetic is that of a lockstep
batch, element-wise over slots). With ``S >= E`` every episode starts in the first refill and
the loop is a lockstep batch that stops once all episodes have ended. Refilling only at chunk
boundaries wastes at most ``chunk_steps - 1`` slot-steps per episode, and the final chunks of a
call, when the queue is empty, run with slots idle; both are what ``executed_slot_steps``
against ``active_slot_steps`` measures.

Episode semantics are the evaluator's (``mbeann_jax.evaluation.interface``): the node state
starts at 0; the network sees ``clip((obs - mean) / std, -clip, clip)`` and the action
``2 y - 1`` goes to ``env.step``; a step's reward counts if the episode was running before it
and the step did not diverge; ``lengths`` counts the steps taken, the ending one included; the
recorded observation sums cover the observations the network acted on (finite ones, recorded
episodes only).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from mbeann_jax.bridge.phenotype import Population, forward, network_inputs, outputs_to_actions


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


def _where(mask: jax.Array, new: Any, old: Any) -> Any:
    """``where(mask, new, old)`` on every leaf, ``mask`` broadcast over trailing axes."""

    def pick(n, o):
        return jnp.where(mask.reshape(mask.shape + (1,) * (n.ndim - 1)), n, o)

    return jax.tree_util.tree_map(pick, new, old)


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

    def net_step(params, state, x):
        w, b, m = params
        net = Population(w, b, m, n_inputs=n_inputs, n_outputs=n_outputs, capacity=w.shape[-1])
        return forward(net, state, x)

    def net_init(params):
        return jnp.zeros(params[1].shape, jnp.float32)

    return net_step, net_init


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
    n_slots, n_chunk = int(slots), int(chunk_steps)
    v_net = jax.vmap(net_step)
    v_init = jax.vmap(net_init)
    v_step = jax.vmap(env.step)
    v_reset = jax.vmap(lambda seed: env.reset(jax.random.PRNGKey(seed)))
    f32 = jnp.float32

    def rollout(
        inputs: EpisodeInputs, max_steps: jax.Array, n_valid: jax.Array | None = None
    ) -> tuple[EpisodeOutputs, QueueStats]:
        n_episodes = inputs.seeds.shape[0]
        queued = jnp.asarray(n_episodes if n_valid is None else n_valid, jnp.int32)
        queued = jnp.clip(queued, 0, n_episodes)
        obs_dim = inputs.mean.shape[-1]
        # Row E of every input is a copy of row 0: what an idle slot holds.
        padded = jax.tree_util.tree_map(lambda a: jnp.concatenate([a, a[:1]], axis=0), inputs)
        idle = jnp.full((n_slots,), n_episodes, jnp.int32)
        first = _take(padded, idle)
        reset_states = v_reset(padded.seeds)  # (E + 1) states, every episode reset once
        env0 = _take(reset_states, idle)
        zeros_obs = jnp.zeros((n_slots, obs_dim), f32)
        out = EpisodeOutputs(
            returns=jnp.zeros((n_episodes + 1,), f32),
            lengths=jnp.zeros((n_episodes + 1,), jnp.int32),
            diverged=jnp.zeros((n_episodes + 1,), bool),
            obs_sum=jnp.zeros((n_episodes + 1, obs_dim), f32),
            obs_sumsq=jnp.zeros((n_episodes + 1, obs_dim), f32),
            obs_count=jnp.zeros((n_episodes + 1,), f32),
        )
        carry = _Slots(
            episode=idle,
            running=jnp.zeros((n_slots,), bool),
            env=env0,
            net=v_init(first.params),
            params=first.params,
            mean=first.mean,
            std=first.std,
            clip=first.clip,
            record=first.record,
            ret=jnp.zeros((n_slots,), f32),
            length=jnp.zeros((n_slots,), jnp.int32),
            div=jnp.zeros((n_slots,), bool),
            osum=zeros_obs,
            osq=zeros_obs,
            ocount=jnp.zeros((n_slots,), f32),
            head=jnp.zeros((), jnp.int32),
            chunks=jnp.zeros((), jnp.int32),
            active_steps=jnp.zeros((), jnp.int32),
            out=out,
        )

        def active_of(c: _Slots) -> jax.Array:
            return c.running & (c.length < max_steps)

        def one_step(c: _Slots, _: Any) -> tuple[_Slots, None]:
            obs = c.env.obs
            active = active_of(c)
            x = network_inputs(obs, c.mean, c.std, c.clip[:, None])
            net, y = v_net(c.params, c.net, x.astype(f32))
            nxt = v_step(c.env, outputs_to_actions(y))
            reward = nxt.reward.astype(f32)
            div = (
                (nxt.info["diverged"] > 0)
                | ~jnp.isfinite(reward)
                | ~jnp.all(jnp.isfinite(nxt.obs), axis=-1)
            )
            rec = active & c.record & jnp.all(jnp.isfinite(obs), axis=-1)
            obs_r = jnp.where(rec[:, None], obs, 0.0)
            ended = (nxt.done > 0) | div
            c = c._replace(
                env=_where(active, nxt, c.env),
                net=_where(active, net, c.net),
                running=c.running & ~(active & ended),
                ret=c.ret + jnp.where(active & ~div, reward, 0.0),
                length=c.length + active.astype(jnp.int32),
                div=c.div | (active & div),
                osum=c.osum + obs_r,
                osq=c.osq + obs_r * obs_r,
                ocount=c.ocount + rec.astype(f32),
                active_steps=c.active_steps + jnp.sum(active, dtype=jnp.int32),
            )
            return c, None

        def write_out(c: _Slots, finished: jax.Array) -> EpisodeOutputs:
            row = jnp.where(finished, c.episode, n_episodes)
            o = c.out
            return EpisodeOutputs(
                returns=o.returns.at[row].set(c.ret),
                lengths=o.lengths.at[row].set(c.length),
                diverged=o.diverged.at[row].set(c.div),
                obs_sum=o.obs_sum.at[row].set(c.osum),
                obs_sumsq=o.obs_sumsq.at[row].set(c.osq),
                obs_count=o.obs_count.at[row].set(c.ocount),
            )

        def start(c: _Slots, free: jax.Array) -> _Slots:
            rank = jnp.cumsum(free.astype(jnp.int32)) - 1
            wanted = c.head + rank
            episode = jnp.where(free, jnp.where(wanted < queued, wanted, n_episodes), c.episode)
            starting = free & (episode < n_episodes)
            new = _take(padded, episode)
            fresh_env = _take(reset_states, episode)
            zero_f = jnp.zeros((n_slots,), f32)
            return c._replace(
                episode=episode,
                running=jnp.where(free, starting, c.running),
                env=_where(starting, fresh_env, c.env),
                net=_where(starting, v_init(new.params), c.net),
                params=_where(starting, new.params, c.params),
                mean=_where(starting, new.mean, c.mean),
                std=_where(starting, new.std, c.std),
                clip=_where(starting, new.clip, c.clip),
                record=_where(starting, new.record, c.record),
                ret=jnp.where(free, zero_f, c.ret),
                length=jnp.where(free, 0, c.length),
                div=jnp.where(free, False, c.div),
                osum=_where(free, zeros_obs, c.osum),
                osq=_where(free, zeros_obs, c.osq),
                ocount=jnp.where(free, zero_f, c.ocount),
                head=jnp.minimum(c.head + jnp.sum(free, dtype=jnp.int32), queued),
            )

        def refill(c: _Slots) -> _Slots:
            holding = c.episode < n_episodes
            finished = holding & ~active_of(c)
            c = c._replace(out=write_out(c, finished))
            free = ~holding | finished
            waiting = c.head < queued
            return jax.lax.cond(
                jnp.any(free) & waiting,
                lambda c: start(c, free),
                lambda c: c._replace(
                    episode=jnp.where(free, n_episodes, c.episode),
                    running=c.running & ~free,
                ),
                c,
            )

        def chunk(c: _Slots) -> _Slots:
            c, _ = jax.lax.scan(one_step, c, None, length=n_chunk)
            return refill(c._replace(chunks=c.chunks + 1))

        def busy(c: _Slots) -> jax.Array:
            return (c.head < queued) | jnp.any(c.episode < n_episodes)

        c = jax.lax.while_loop(busy, chunk, refill(carry))
        outputs = jax.tree_util.tree_map(lambda a: a[:n_episodes], c.out)
        stats = QueueStats(
            chunks=c.chunks,
            executed_slot_steps=c.chunks * (n_chunk * n_slots),
            active_slot_steps=c.active_steps,
        )
        return outputs, stats

    return rollout
