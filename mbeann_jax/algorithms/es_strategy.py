"""The OpenAI-ES strategy (Salimans et al. 2017) over one parameter vector, in pure JAX.

:func:`openai_es` returns ``ESStrategy(init, ask, tell)``: antithetic Gaussian candidates,
centered ranks, the gradient estimate and an optax ``add_decayed_weights`` + ``adam`` step
(:func:`optimizer`); jit-able and ``vmap``-able over trials. The update rule:
``docs/architecture.md`` ("Module notes").
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax


def centered_ranks(x: jax.Array) -> jax.Array:
    """Centered ranks in [-0.5, 0.5] along the last axis (the starter's fitness shaping).

    The smallest value gets -0.5, the largest 0.5, equal steps between (ties are broken by
    position, as ``argsort`` does). NaN counts as -inf.

    Args:
      x: (..., M) values, M >= 2.

    Returns:
      (..., M) float32 centered ranks.

    Example:
      >>> centered_ranks(jnp.array([3.0, -1.0, 10.0]))
      Array([ 0. , -0.5,  0.5], dtype=float32)
    """
    x = jnp.asarray(x)
    m = x.shape[-1]
    if m < 2:
        raise ValueError(f"centered_ranks needs at least 2 values, got {m}")
    x = jnp.where(jnp.isnan(x), -jnp.inf, x)
    ranks = jnp.argsort(jnp.argsort(x, axis=-1, stable=True), axis=-1, stable=True)
    return ranks.astype(jnp.float32) / (m - 1) - 0.5


def antithetic_gradient(noise: jax.Array, fitness: jax.Array) -> jax.Array:
    """The starter's ascent direction from antithetic pairs and centered ranks.

    Args:
      noise: (n, D) perturbation directions ``eps_i``.
      fitness: (2n,) fitness, ``fitness[2i]`` of ``theta + sigma eps_i`` and
        ``fitness[2i + 1]`` of ``theta - sigma eps_i``; non-finite values rank lowest.

    Returns:
      (D,) ``sum_i (r[2i] - r[2i + 1]) eps_i / 2n`` with ``r = centered_ranks(fitness)``
      (an estimate of the fitness gradient's direction; not divided by sigma).
    """
    n = noise.shape[0]
    fitness = jnp.where(jnp.isfinite(fitness), fitness, -jnp.inf)
    ranks = centered_ranks(fitness).reshape(n, 2)
    return (ranks[:, 0] - ranks[:, 1]) @ noise / (2 * n)


class OpenAIESState(NamedTuple):
    """State of one OpenAI-ES search (a pytree; ``vmap`` adds a leading trial axis).

    Attributes:
      params: (D,) float32 the current parameters theta.
      opt_state: the state of :func:`optimizer`: ``(EmptyState(), adam_state)``, the L2
        step's (it has none) then Adam's. Checkpoints of format 1 hold ``adam_state`` alone,
        the same leaves (``runs/es_checkpoint`` reads either).
      generation: () int32 number of ``tell`` calls so far.
    """

    params: jax.Array
    opt_state: optax.OptState
    generation: jax.Array


class ESStrategy(NamedTuple):
    """The strategy as pure functions over one parameter vector (see :func:`openai_es`).

    Attributes:
      init: ``init(params (D,)) -> OpenAIESState``.
      ask: ``ask(state, key) -> (noise (n, D), candidates (2n, D))``.
      tell: ``tell(state, noise (n, D), fitness (2n,)) -> (state, info)``; ``info`` has the
        scalars ``grad_norm`` and ``update_norm``.
      pairs: ``n``.
    """

    init: Callable[[jax.Array], OpenAIESState]
    ask: Callable[[OpenAIESState, jax.Array], tuple[jax.Array, jax.Array]]
    tell: Callable[[OpenAIESState, jax.Array, jax.Array], tuple[OpenAIESState, dict]]
    pairs: int


def optimizer(
    learning_rate: float, l2_coeff: float, b1: float, b2: float, eps: float
) -> optax.GradientTransformation:
    """The update of the parameters from the ascent direction's negative ``-g``.

    ``optax.chain(optax.add_decayed_weights(l2_coeff), optax.adam(...))``: the loss gradient
    ``-g + l2_coeff theta`` (an L2 penalty ``l2_coeff / 2 |theta|^2`` on the loss, as the
    starter code adds it), then Adam.

    Args:
      learning_rate: Adam step size.
      l2_coeff: the L2 coefficient.
      b1: Adam's first-moment decay.
      b2: Adam's second-moment decay.
      eps: Adam's epsilon.

    Returns:
      The optax transformation (``update(-g, state, params)``).
    """
    return optax.chain(
        optax.add_decayed_weights(l2_coeff), optax.adam(learning_rate, b1=b1, b2=b2, eps=eps)
    )


def openai_es(
    pairs: int,
    sigma: float = 0.02,
    learning_rate: float = 0.01,
    l2_coeff: float = 0.005,
    b1: float = 0.9,
    b2: float = 0.999,
    eps: float = 1e-8,
) -> ESStrategy:
    """OpenAI-ES (Salimans et al. 2017) as an optax-style triple of pure functions.

    Args:
      pairs: ``n``, antithetic pairs per generation (``2 n`` candidates).
      sigma: perturbation standard deviation.
      learning_rate: Adam step size.
      l2_coeff: L2 coefficient added to the loss gradient (``l2_coeff * theta``).
      b1: Adam's first-moment decay.
      b2: Adam's second-moment decay.
      eps: Adam's epsilon.

    Returns:
      The :class:`ESStrategy` functions (hyperparameters closed over).

    Example:
      >>> es = openai_es(pairs=50)
      >>> state = es.init(jnp.zeros(3))
      >>> noise, cand = es.ask(state, jax.random.PRNGKey(0))
      >>> state, info = es.tell(state, noise, -jnp.sum((cand - 1.0) ** 2, axis=-1))
    """
    if isinstance(pairs, bool) or not isinstance(pairs, int | np.integer) or pairs < 1:
        raise ValueError(f"pairs must be an integer >= 1, got {pairs!r}")
    for name, v in (("sigma", sigma), ("learning_rate", learning_rate)):
        if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
            raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
    if not (isinstance(l2_coeff, int | float) and math.isfinite(l2_coeff) and l2_coeff >= 0):
        raise ValueError(f"l2_coeff must be a finite number >= 0, got {l2_coeff!r}")
    pairs = int(pairs)
    update = optimizer(learning_rate, l2_coeff, b1, b2, eps)

    def init(params: jax.Array) -> OpenAIESState:
        params = jnp.asarray(params, jnp.float32)
        if params.ndim != 1:
            raise ValueError(f"init takes one (D,) parameter vector, got shape {params.shape}")
        return OpenAIESState(params, update.init(params), jnp.zeros((), jnp.int32))

    def ask(state: OpenAIESState, key: jax.Array) -> tuple[jax.Array, jax.Array]:
        noise = jax.random.normal(key, (pairs, state.params.shape[-1]), jnp.float32)
        plus = state.params + sigma * noise
        minus = state.params - sigma * noise
        candidates = jnp.stack([plus, minus], axis=1).reshape(2 * pairs, -1)
        return noise, candidates

    def tell(
        state: OpenAIESState, noise: jax.Array, fitness: jax.Array
    ) -> tuple[OpenAIESState, dict]:
        if fitness.shape != (2 * pairs,) or noise.shape != (pairs, state.params.shape[-1]):
            raise ValueError(
                f"tell needs noise ({pairs}, D) and fitness ({2 * pairs},), got "
                f"{tuple(noise.shape)} and {tuple(fitness.shape)}"
            )
        g = antithetic_gradient(noise, fitness)
        updates, opt_state = update.update(-g, state.opt_state, state.params)
        params = optax.apply_updates(state.params, updates)
        info = {"grad_norm": jnp.linalg.norm(g), "update_norm": jnp.linalg.norm(updates)}
        return OpenAIESState(params, opt_state, state.generation + 1), info

    return ESStrategy(init, ask, tell, pairs)
