"""The lockstep MJX rollout and its building blocks: env, batched reset, padding, devices.

``build_rollout`` is the program of a lockstep batch: ``vmap`` over the B episodes, a
``lax.while_loop`` over chunks of ``chunk_steps`` steps (each a ``lax.scan``) that stops as
soon as every episode has ended, carrying a :class:`RolloutCarry`. ``build_reset`` is the
batched reset from per-episode seeds, ``pad_batch`` pads a batch to whole blocks of
:data:`LANE_MULTIPLE` episodes per device, ``select_devices`` picks the devices a batch is
sharded over. The batched reset is a separate program (an MJX reset, which runs
``mjx.forward``, takes a sizeable share of the compile time), so batches whose episodes all
terminated early do not pay for the full episode length and a new capacity bucket compiles
only the rollout. :class:`~mbeann_jax.evaluation.mjx.MJXEvaluator` compiles and runs them (and the
episode queue of :mod:`mbeann_jax.evaluation.queue`); see its module for the guarantees.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mbeann_jax import envs
from mbeann_jax.bridge.phenotype import Population, forward, network_inputs, outputs_to_actions


def make_env(task: str, **options: Any) -> Any:
    """``envs.make(task, **options)``.

    Args:
        task: task name.
        **options: environment options.

    Returns:
        The brax-style environment.
    """
    return envs.make(task, **options)


# ---------------------------------------------------------------------- MJX evaluator


def build_reset(env: Any):
    """The (unjitted) batched reset: ``(B,)`` uint32 seeds -> env states of ``PRNGKey(seed)``.

    Args:
        env: a brax-style env.

    Returns:
        ``reset(seeds) -> State`` with batch dimension B.
    """
    v_reset = jax.vmap(env.reset)

    def reset(seeds):
        return v_reset(jax.vmap(jax.random.PRNGKey)(seeds))

    return reset


class RolloutCarry(NamedTuple):
    """The state of a batched rollout between two steps (a pytree; B episodes).

    Attributes:
        t: () int32 steps run so far.
        env: the batched environment state.
        net: (B, N) float32 node values of the networks.
        alive: (B,) bool, the episode has not ended.
        ret: (B,) float32 returns so far.
        length: (B,) int32 steps taken.
        div: (B,) bool, the episode diverged.
        osum: (B, D) float32 sums of the recorded observations.
        osq: (B, D) float32 sums of their squares.
        ocount: (B,) float32 recorded observations.
    """

    t: jax.Array
    env: Any
    net: jax.Array
    alive: jax.Array
    ret: jax.Array
    length: jax.Array
    div: jax.Array
    osum: jax.Array
    osq: jax.Array
    ocount: jax.Array


class StepResult(NamedTuple):
    """One step of a batch of episodes (:func:`episode_step`).

    Attributes:
        net: the networks' new node values.
        env: the stepped env states (of every episode, ended ones included).
        reward: (B,) float32 rewards.
        diverged: (B,) bool: the step diverged (a flag, a non-finite reward or observation).
        recorded: (B,) bool: the observation acted on enters the statistics.
        obs: (B, D) that observation where recorded, else 0.
        ended: (B,) bool: the episode ended (termination or divergence).
    """

    net: Any
    env: Any
    reward: jax.Array
    diverged: jax.Array
    recorded: jax.Array
    obs: jax.Array
    ended: jax.Array


def episode_step(
    v_net: Any,
    v_step: Any,
    params: Any,
    net: Any,
    env_state: Any,
    normalizer: tuple[jax.Array, jax.Array, jax.Array],
    record: jax.Array,
    active: jax.Array,
) -> StepResult:
    """The step of the episode semantics (``evaluation.types.Evaluator``), for B episodes.

    Args:
        v_net: ``(params, net, x) -> (net, y)`` of the B networks.
        v_step: the batched ``env.step``.
        params: the networks' parameters.
        net: their node values.
        env_state: the B env states.
        normalizer: ``(mean (B, D), std (B, D), clip (B,))`` of the network inputs.
        record: (B,) bool, the recorded episodes.
        active: (B,) bool, the episodes still running.

    Returns:
        The :class:`StepResult`.
    """
    mean, std, clip = normalizer
    obs = env_state.obs
    x = network_inputs(obs, mean, std, clip[:, None])  # inf bounds change nothing
    net, y = v_net(params, net, x.astype(jnp.float32))
    nxt = v_step(env_state, outputs_to_actions(y))
    reward = nxt.reward.astype(jnp.float32)
    finite = jnp.isfinite(reward) & jnp.all(jnp.isfinite(nxt.obs), axis=-1)
    div = (nxt.info["diverged"] > 0) | ~finite
    rec = active & record & jnp.all(jnp.isfinite(obs), axis=-1)
    return StepResult(
        net=net,
        env=nxt,
        reward=reward,
        diverged=div,
        recorded=rec,
        obs=jnp.where(rec[:, None], obs, 0.0),
        ended=(nxt.done > 0) | div,
    )


def where_active(mask: jax.Array, new: Any, old: Any) -> Any:
    """``where(mask, new, old)`` on every leaf, ``mask`` (B,) broadcast over trailing axes."""

    def pick(n, o):
        return jnp.where(mask.reshape(mask.shape + (1,) * (n.ndim - 1)), n, o)

    return jax.tree_util.tree_map(pick, new, old)


def network_step(n_inputs: int, n_outputs: int) -> Any:
    """``net_step((weights, bias, hidden_mask), state, x) -> (state, y)`` of ONE MBEANN network
    (the bridge's :func:`~mbeann_jax.bridge.phenotype.forward`)."""

    def net_step(params, state, x):
        w, b, m = params
        net = Population(w, b, m, n_inputs=n_inputs, n_outputs=n_outputs, capacity=w.shape[-1])
        return forward(net, state, x)

    return net_step


def build_rollout(
    env: Any,
    n_inputs: int,
    n_outputs: int,
    chunk_steps: int,
    obs_clip: float | None,
    freeze_ended: bool = True,
):
    """The (unjitted) batched episode function of ``env``, from reset states.

    Args:
        env: a brax-style env.
        n_inputs: observation size I.
        n_outputs: action size O.
        chunk_steps: steps per ``lax.scan`` chunk.
        obs_clip: clip bound of the network inputs; None for none.
        freeze_ended: keep an ended episode's environment state (it is still stepped, as
            ``vmap`` must, but the result is dropped), so that it never wanders into states
            that make the physics solver work harder for the whole batch.

    Returns:
        ``rollout(weights, bias, hidden_mask, mean, std, clip, env_state, record, max_steps)``
        returning ``(returns, lengths, diverged, obs_sum, obs_sumsq, obs_count, steps_run)``
        device arrays; ``clip`` is the ``(B,)`` per-episode input clip (inf: none; the
        ``obs_clip`` argument is only the documented default of :class:`MJXEvaluator`).
    """
    v_net = jax.vmap(network_step(n_inputs, n_outputs))
    v_step = jax.vmap(env.step)

    def rollout(weights, bias, hidden_mask, mean, std, clip, env_state, record, max_steps):
        batch, capacity = bias.shape
        obs_dim = env_state.obs.shape[-1]
        f32 = jnp.float32
        carry = RolloutCarry(
            t=jnp.zeros((), jnp.int32),
            env=env_state,
            net=jnp.zeros((batch, capacity), f32),
            alive=jnp.ones((batch,), bool),
            ret=jnp.zeros((batch,), f32),
            length=jnp.zeros((batch,), jnp.int32),
            div=jnp.zeros((batch,), bool),
            osum=jnp.zeros((batch, obs_dim), f32),
            osq=jnp.zeros((batch, obs_dim), f32),
            ocount=jnp.zeros((batch,), f32),
        )
        params, normalizer = (weights, bias, hidden_mask), (mean, std, clip)

        def one_step(c: RolloutCarry, _):
            active = c.alive & (c.t < max_steps)
            r = episode_step(v_net, v_step, params, c.net, c.env, normalizer, record, active)
            out = RolloutCarry(
                t=c.t + 1,
                env=where_active(active, r.env, c.env) if freeze_ended else r.env,
                net=r.net,
                alive=active & ~r.ended,
                ret=c.ret + jnp.where(active & ~r.diverged, r.reward, 0.0),
                length=c.length + active.astype(jnp.int32),
                div=c.div | (active & r.diverged),
                osum=c.osum + r.obs,
                osq=c.osq + r.obs * r.obs,
                ocount=c.ocount + r.recorded.astype(f32),
            )
            return out, None

        def chunk(c):
            c, _ = jax.lax.scan(one_step, c, None, length=chunk_steps)
            return c

        def running(c):
            return (c.t < max_steps) & jnp.any(c.alive)

        c = jax.lax.while_loop(running, chunk, carry)
        return c.ret, c.length, c.div, c.osum, c.osq, c.ocount, c.t

    return rollout


def select_devices(devices: int | None) -> list[Any]:
    """The first ``devices`` of this process's devices (``jax.local_devices()``).

    Local devices, not ``jax.devices()``: in a multi-process run (``mbeann_jax.runs.distributed``)
    every process evaluates its own trials on its own devices.

    Args:
        devices: how many (None: all of them).

    Returns:
        The devices.

    Raises:
        ValueError: if more devices are asked for than are visible, or fewer than one.
    """
    local = jax.local_devices()
    if devices is None:
        return list(local)
    if isinstance(devices, bool) or not isinstance(devices, int) or devices < 1:
        raise ValueError(f"devices must be an integer >= 1 or None, got {devices!r}")
    if devices > len(local):
        raise ValueError(
            f"devices={devices} asked for, but only {len(local)} {local[0].platform} device(s) "
            f"are visible to this process"
        )
    return list(local[:devices])


LANE_MULTIPLE = 16
"""Episodes per device are padded to a multiple of this (see :meth:`MJXEvaluator.padded_batch`),
and queue slots per device are a multiple of it too."""


def can_terminate(env: Any) -> bool:
    """Whether an env's episodes can end before the step limit other than by divergence.

    The ``envs`` MuJoCo tasks say so in their rules (``terminate_when_unhealthy``: Hopper and
    Walker2d by default, never HalfCheetah); any other env (the toy task, which ends when the
    point leaves the arena) is assumed to.

    Args:
        env: a brax-style env.

    Returns:
        False only for a task whose rules never terminate an episode.
    """
    rules = getattr(env, "rules", None)
    options = getattr(rules, "options", None)
    if not isinstance(options, dict):
        return True
    return bool(options.get("terminate_when_unhealthy", False))


def pad_batch(arrays: tuple[np.ndarray, ...], padded: int, record_index: int) -> tuple:
    """Pad batch-leading arrays to ``padded`` rows by repeating their last row.

    The array at ``record_index`` (the record mask) is padded with False instead, so padded
    episodes never enter the observation statistics.

    Args:
        arrays: numpy arrays with the same leading batch size B.
        padded: the padded batch size (>= B).
        record_index: position of the record mask in ``arrays``.

    Returns:
        The padded arrays (the inputs themselves when ``padded == B``).
    """
    b = arrays[0].shape[0]
    if padded == b:
        return arrays
    out = []
    for i, a in enumerate(arrays):
        if i == record_index:
            fill = np.zeros((padded - b,) + a.shape[1:], a.dtype)
        else:
            fill = np.repeat(a[-1:], padded - b, axis=0)
        out.append(np.concatenate([a, fill], axis=0))
    return tuple(out)
