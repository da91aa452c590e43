"""The bridge between genomes and networks: ``transform`` (host) and ``forward`` (device).

A genome is variable-size and lives on the host; a network is a padded dense tensor that the
evaluators run. :func:`transform` compiles genomes into a :class:`Population` (numpy);
:func:`forward` is the one device network step (JAX, float32, summed in an order padding
cannot change) and :class:`HostNetwork` the one host step (numpy, float64); :data:`GAIN`,
:func:`network_inputs` and :func:`outputs_to_actions` are shared by both. A node's slot in a
compiled network is its id; the slot layout, the capacity buckets and the summation order are
in ``docs/architecture.md`` ("bridge/phenotype"), the network update in ``docs/algorithm.md``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from scipy.special import expit

from mbeann_jax.genomes.genome import Genome

GAIN = 4.629740
"""The sigmoid gain ``g`` (the paper's alpha), of every network implementation."""

CAPACITY_BUCKETS: tuple[int, ...] = (32, 48, 64, 96, 128, 192, 256, 384, 512, 768, 1024)
_LARGE_STEP = 1024


def capacity_bucket(n_nodes: int) -> int:
    """The smallest capacity bucket holding ``n_nodes`` nodes.

    Args:
        n_nodes: number of nodes (inputs + outputs + hidden) of the largest network.

    Returns:
        A capacity from :data:`CAPACITY_BUCKETS`, or a multiple of 1024 beyond it.

    Example:
        >>> capacity_bucket(23), capacity_bucket(33), capacity_bucket(2000)
        (32, 48, 2048)
    """
    n_nodes = int(n_nodes)
    if n_nodes < 1:
        raise ValueError(f"n_nodes must be >= 1, got {n_nodes}")
    for c in CAPACITY_BUCKETS:
        if n_nodes <= c:
            return c
    return -(-n_nodes // _LARGE_STEP) * _LARGE_STEP


@dataclasses.dataclass(frozen=True)
class Population:
    """A batch of compiled networks (a JAX pytree; static fields are metadata).

    Leading batch dimensions ``B...`` (usually one, ``P``) may be reshaped freely with
    :meth:`reshape`; :func:`forward` works on a single network (no batch dimension),
    obtained with ``jax.vmap`` or :meth:`take`.

    Attributes:
        weights: (B..., N, N) float32, ``weights[..., dst, src]``.
        bias: (B..., N) float32, 0 for inputs and padding.
        hidden_mask: (B..., N) bool, True on the hidden slots.
        n_inputs: static, number of inputs ``I``.
        n_outputs: static, number of outputs ``O``.
        capacity: static, ``N``.
    """

    weights: np.ndarray | jax.Array
    bias: np.ndarray | jax.Array
    hidden_mask: np.ndarray | jax.Array
    n_inputs: int = dataclasses.field(metadata=dict(static=True), default=0)
    n_outputs: int = dataclasses.field(metadata=dict(static=True), default=0)
    capacity: int = dataclasses.field(metadata=dict(static=True), default=0)

    @property
    def batch_shape(self) -> tuple[int, ...]:
        """The leading batch dimensions (``()`` for a single network)."""
        return tuple(self.bias.shape[:-1])

    def reshape(self, *shape: int) -> Population:
        """Reshape the batch dimensions, e.g. ``(K * P,) -> (K, P)``.

        Args:
            *shape: the new batch shape (``-1`` allowed).

        Returns:
            A population with the same networks in row-major order.
        """
        n = self.capacity
        return dataclasses.replace(
            self,
            weights=self.weights.reshape(*shape, n, n),
            bias=self.bias.reshape(*shape, n),
            hidden_mask=self.hidden_mask.reshape(*shape, n),
        )

    def take(self, index: int | tuple[int, ...]) -> Population:
        """One network (or a sub-batch) by index over the batch dimensions.

        Args:
            index: an index into the batch dimensions.

        Returns:
            The indexed population.
        """
        return dataclasses.replace(
            self,
            weights=self.weights[index],
            bias=self.bias[index],
            hidden_mask=self.hidden_mask[index],
        )


jax.tree_util.register_dataclass(Population)


def transform(genomes: Sequence[Genome], capacity: int | None = None) -> Population:
    """Compile genomes into one padded dense :class:`Population` (numpy arrays, on the host).

    One fancy-indexed write puts every link of every genome in place; the caller moves the
    result to the device (``jax.device_put``) or lets ``jit`` do it.

    Args:
        genomes: the genomes, all with the same ``n_inputs`` and ``n_outputs``.
        capacity: ``N``; None picks :func:`capacity_bucket` of the largest genome.

    Returns:
        A population with batch shape ``(len(genomes),)`` and numpy fields.

    Raises:
        ValueError: on an empty list, mixed input/output sizes, a genome (named by index) with
          more nodes than ``capacity``, or a link to a node its genome does not have. Other
          invariants are not re-checked here (see ``Genome.validate``).

    Example:
        >>> pop = transform([Genome.initial(17, 6, np.random.default_rng(0))])
        >>> pop.weights.shape
        (1, 32, 32)
    """
    genomes = list(genomes)
    n_pop = len(genomes)
    if n_pop == 0:
        raise ValueError("transform needs at least one genome")
    n_in, n_out = genomes[0].n_inputs, genomes[0].n_outputs
    n_nodes = np.fromiter((g.node_id.shape[0] for g in genomes), np.int64, n_pop)
    for i, g in enumerate(genomes):
        if g.n_inputs != n_in or g.n_outputs != n_out:
            raise ValueError(
                f"genome {i} has {g.n_inputs} inputs and {g.n_outputs} outputs; genome 0 has "
                f"{n_in} and {n_out}"
            )
    largest = int(n_nodes.max())
    if capacity is None:
        capacity = capacity_bucket(largest)
    capacity = int(capacity)
    if largest > capacity:
        i = int(np.argmax(n_nodes))
        raise ValueError(f"genome {i} has {largest} nodes, more than the capacity {capacity}")
    n = capacity

    # Node ids are 0..n_nodes-1 in array order (Genome invariant), so a node's id is its slot.
    node_bias = np.concatenate([g.node_bias for g in genomes])
    n_links = np.fromiter((g.link_id.shape[0] for g in genomes), np.int64, n_pop)
    src = np.concatenate([g.link_src for g in genomes])
    dst = np.concatenate([g.link_dst for g in genomes])
    w = np.concatenate([g.link_weight for g in genomes])

    # Cheap guard against invalid genes (full checks: Genome.validate): a link to a node that
    # the genome does not have would otherwise land in another genome's weights.
    limit = np.repeat(n_nodes, n_links)
    bad = (np.maximum(src, dst) >= limit) | (np.minimum(src, dst) < 0)
    if bad.any():
        k = int(np.argmax(bad))
        ends = np.cumsum(n_links)
        i = int(np.searchsorted(ends, k, side="right"))
        j = k - int(ends[i] - n_links[i])
        raise ValueError(
            f"genome {i}: link {int(genomes[i].link_id[j])} ({int(src[k])} -> {int(dst[k])}) "
            "refers to a node the genome does not have"
        )
    link_base = np.repeat(np.arange(0, n_pop * n * n, n * n, dtype=np.int64), n_links)
    dst *= n
    link_base += dst
    link_base += src
    weights = np.zeros((n_pop, n, n), np.float32)
    weights.reshape(-1)[link_base] = w
    node_genome = np.repeat(np.arange(0, n_pop * n, n, dtype=np.int64), n_nodes)
    node_start = np.cumsum(n_nodes) - n_nodes
    node_slot = np.arange(node_bias.shape[0], dtype=np.int64) - np.repeat(node_start, n_nodes)
    flat = node_genome + node_slot
    bias = np.zeros((n_pop, n), np.float32)
    bias.reshape(-1)[flat] = node_bias
    hidden_mask = np.zeros((n_pop, n), bool)
    hidden_mask.reshape(-1)[flat[node_slot >= n_in + n_out]] = True
    return Population(weights, bias, hidden_mask, n_inputs=n_in, n_outputs=n_out, capacity=n)


def slot_node_ids(genomes: Sequence[Genome], capacity: int) -> np.ndarray:
    """Slot -> node id maps of compiled genomes.

    Args:
        genomes: the genomes, as passed to :func:`transform`.
        capacity: the population's capacity ``N``.

    Returns:
        (P, N) int64, the node id in each slot, -1 for padding.
    """
    out = np.full((len(genomes), int(capacity)), -1, np.int64)
    for i, g in enumerate(genomes):
        if g.n_nodes > capacity:
            raise ValueError(f"genome {i} has {g.n_nodes} nodes, more than the capacity {capacity}")
        out[i, : g.n_nodes] = g.node_id
    return out


def node_slots(genome: Genome) -> dict[int, int]:
    """Node id -> slot map of one genome (the same at every capacity).

    Args:
        genome: the genome.

    Returns:
        A dict from node id to slot index.
    """
    return {int(k): i for i, k in enumerate(genome.node_id.tolist())}


compile_population = transform
"""The former name of :func:`transform`."""


def pad_population(population: Population, capacity: int) -> Population:
    """The same networks at a larger capacity (zero padding; numpy arrays).

    The network is padding-invariant (:func:`forward`), so the padded networks compute
    exactly what the originals do.

    Args:
        population: a population with batch shape (B,).
        capacity: the new capacity (>= the population's).

    Returns:
        The population itself when its capacity is ``capacity``, else a padded copy.
    """
    n, m = int(population.capacity), int(capacity)
    if m == n:
        return population
    if m < n:
        raise ValueError(f"cannot pad a population of capacity {n} down to {m}")
    pad = m - n
    weights = np.pad(np.asarray(population.weights), ((0, 0), (0, pad), (0, pad)))
    bias = np.pad(np.asarray(population.bias), ((0, 0), (0, pad)))
    mask = np.pad(np.asarray(population.hidden_mask), ((0, 0), (0, pad)))
    return dataclasses.replace(population, weights=weights, bias=bias, hidden_mask=mask, capacity=m)


def concatenate_populations(populations: Sequence[Population]) -> Population:
    """One population of all the given networks, in order, at the largest capacity.

    Args:
        populations: populations of batch shape (B_i,) with one input and output size.

    Returns:
        The concatenated population (numpy arrays; the only one itself when there is one).
    """
    populations = list(populations)
    shapes = {(p.n_inputs, p.n_outputs) for p in populations}
    if len(shapes) != 1:
        raise ValueError(f"populations of one batch need one input/output size, got {shapes}")
    if len(populations) == 1:
        return populations[0]
    capacity = max(int(p.capacity) for p in populations)
    padded = [pad_population(p, capacity) for p in populations]
    return dataclasses.replace(
        padded[0],
        weights=np.concatenate([np.asarray(p.weights) for p in padded]),
        bias=np.concatenate([np.asarray(p.bias) for p in padded]),
        hidden_mask=np.concatenate([np.asarray(p.hidden_mask) for p in padded]),
    )


def init_state(capacity: int) -> jax.Array:
    """The node state of one network at the start of an episode: all zeros.

    Args:
        capacity: the network's capacity ``N``.

    Returns:
        (N,) float32 zeros.
    """
    return jnp.zeros((int(capacity),), jnp.float32)


FIXED_ORDER_BLOCK = 16
"""Block size of :func:`fixed_order_matvec` (capacity buckets are multiples of it)."""


def fixed_order_matvec(w: jax.Array, v: jax.Array) -> jax.Array:
    """``w @ v`` summed in a fixed order that trailing zero padding cannot change.

    The source axis is cut into blocks of :data:`FIXED_ORDER_BLOCK` (zero-padded to a multiple
    of it). Each block's 16 products are summed in index order (vectorised over blocks), then
    the block sums are added in block order: ``acc = ((b_0 + b_1) + b_2) + ...``. Extra
    trailing zero slots only append exact-zero blocks at the end, so the result is bitwise the
    same at every capacity. (A ``matmul`` makes no such promise: its summation order may
    depend on the padded size.)

    Args:
        w: (R, N) weights ``w[dst, src]``.
        v: (N,) source values.

    Returns:
        (R,) ``sum_j w[:, j] * v[j]``.
    """
    rows, n = w.shape
    pad = (-n) % FIXED_ORDER_BLOCK
    if pad:
        w = jnp.pad(w, ((0, 0), (0, pad)))
        v = jnp.pad(v, (0, pad))
    nb = (n + pad) // FIXED_ORDER_BLOCK
    wb = w.reshape(rows, nb, FIXED_ORDER_BLOCK)
    vb = v.reshape(nb, FIXED_ORDER_BLOCK)
    part = wb[:, :, 0] * vb[:, 0]
    for i in range(1, FIXED_ORDER_BLOCK):
        part = part + wb[:, :, i] * vb[:, i]
    acc = part[:, 0]
    for k in range(1, nb):
        acc = acc + part[:, k]
    return acc


def forward(net: Population, state: jax.Array, x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """One synchronous two-phase update of ONE network (pure; ``jit`` and ``vmap`` it).

    The device network: the MJX rollout runs ``jax.vmap(forward)``. Sums are taken in the
    padding-invariant order of :func:`fixed_order_matvec`.

    Args:
        net: a single network (no batch dimension): weights (N, N), bias (N,), hidden_mask (N,).
        state: (N,) float32 node values after the previous step (0 at episode start).
        x: (I,) float32 inputs (see :func:`network_inputs`).

    Returns:
        ``(new_state, y)`` with ``new_state`` (N,) float32 and ``y`` (O,) output values in [0, 1].

    Example:
        >>> net = transform([Genome.initial(3, 2, np.random.default_rng(0))]).take(0)
        >>> state, y = forward(net, init_state(net.capacity), jnp.ones(3))
    """
    n_in, n_io = net.n_inputs, net.n_inputs + net.n_outputs
    weights = jnp.asarray(net.weights, jnp.float32)
    bias = jnp.asarray(net.bias, jnp.float32)
    v = jnp.asarray(state, jnp.float32).at[:n_in].set(jnp.asarray(x, jnp.float32))
    # (2) hidden slots from current inputs and previous hidden/output values.
    pre_h = fixed_order_matvec(weights[n_io:], v) - bias[n_io:]
    h = jnp.where(net.hidden_mask[n_io:], jax.nn.sigmoid(GAIN * pre_h), 0.0)
    v_mid = jnp.concatenate([v[:n_io], h])
    # (3) outputs from current inputs, new hidden values and previous outputs.
    pre_o = fixed_order_matvec(weights[n_in:n_io], v_mid) - bias[n_in:n_io]
    y = jax.nn.sigmoid(GAIN * pre_o)
    return v_mid.at[n_in:n_io].set(y), y


def network_inputs(obs: Any, mean: Any = None, std: Any = None, clip: Any = None) -> Any:
    """The network input of an observation: ``clip((obs - mean) / std, -clip, clip)``.

    Works on numpy and JAX arrays alike (the device rollout and the host paths share it).

    Args:
        obs: (..., I) raw observations.
        mean: normalizer mean (broadcastable), or None for the raw observation.
        std: normalizer standard deviation (with ``mean``).
        clip: clip bound(s), broadcastable (``inf``: none), or None for no clipping.

    Returns:
        The inputs, of the dtype the arithmetic gives.
    """
    x = obs if mean is None else (obs - mean) / std
    return x if clip is None else x.clip(-clip, clip)


def outputs_to_actions(y: Any, low: Any = -1.0, high: Any = 1.0) -> Any:
    """Map output values in [0, 1] to a Box action: ``a = y * (high - low) + low``.

    The action mapping of every evaluator, the replay and the renderer (numpy or JAX).

    Args:
        y: (..., O) output values.
        low: lower action bound(s).
        high: upper action bound(s).

    Returns:
        Actions of the same shape (``2 y - 1`` for the default bounds).
    """
    return y * (high - low) + low


class HostNetwork:
    """B compiled networks stepped in float64 over their links only (numpy, on the host).

    The host network: the native MuJoCo backend, the replay of champions in Gymnasium and the
    renderer run it. Built from the dense compiled arrays (``weights[b, dst, src]``): every
    nonzero weight is a link. Phase (2) sums the links into hidden slots, phase (3) the links
    into output slots, each with one ``numpy.bincount`` over all networks at once, so a step
    costs O(links), not O(B N^2). A network's sums run in the same order whatever the batch,
    so its outputs do not depend on which other networks share it.

    Args:
        population: a :class:`Population` with batch shape (B,) (numpy or JAX arrays).
        rows: optional (R,) indices: step only those networks of the population.

    Example:
        >>> net = HostNetwork(transform([Genome.initial(3, 2, np.random.default_rng(0))]))
        >>> values, y = net.step(net.initial_values(), np.ones((1, 3)))
        >>> y.shape
        (1, 2)
    """

    def __init__(self, population: Population, rows: np.ndarray | None = None) -> None:
        weights = np.asarray(population.weights)
        bias = np.asarray(population.bias, dtype=np.float64)
        hidden_mask = np.asarray(population.hidden_mask, dtype=bool)
        if weights.ndim != 3 or weights.shape[1] != weights.shape[2]:
            raise ValueError(f"weights must have shape (B, N, N), got {weights.shape}")
        if bias.shape != weights.shape[:2] or hidden_mask.shape != weights.shape[:2]:
            raise ValueError(
                f"bias {bias.shape} and hidden_mask {hidden_mask.shape} must be {weights.shape[:2]}"
            )
        i, o = int(population.n_inputs), int(population.n_outputs)
        if i + o > weights.shape[1]:
            raise ValueError(
                f"capacity {weights.shape[1]} is smaller than n_inputs + n_outputs = {i + o}"
            )
        if rows is not None:
            weights, bias, hidden_mask = weights[rows], bias[rows], hidden_mask[rows]
        b, n, _ = weights.shape
        self.batch_size, self.capacity, self.n_inputs, self.n_outputs = b, n, i, o
        net, dst, src = np.nonzero(weights)
        w = weights[net, dst, src].astype(np.float64)
        into_hidden = hidden_mask[net, dst]
        into_output = (dst >= i) & (dst < i + o)
        self._src_h = net[into_hidden] * n + src[into_hidden]
        self._dst_h = net[into_hidden] * n + dst[into_hidden]
        self._w_h = w[into_hidden]
        self._src_o = net[into_output] * n + src[into_output]
        self._dst_o = net[into_output] * o + (dst[into_output] - i)
        self._w_o = w[into_output]
        self._hidden = np.flatnonzero(hidden_mask.reshape(-1))
        self._bias_h = bias.reshape(-1)[self._hidden]
        self._bias_o = bias[:, i : i + o].reshape(-1)

    def initial_values(self) -> np.ndarray:
        """Node values at the start of an episode.

        Returns:
            (B, N) float64 zeros.
        """
        return np.zeros((self.batch_size, self.capacity))

    def step(self, values: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One synchronous two-phase update of every network (pure: ``values`` is not changed).

        Args:
            values: (B, N) node values after the previous step.
            x: (B, I) network inputs.

        Returns:
            ``(new_values (B, N), y (B, O))`` with y in [0, 1].
        """
        b, n, i, o = self.batch_size, self.capacity, self.n_inputs, self.n_outputs
        x = np.asarray(x)
        if values.shape != (b, n) or x.shape != (b, i):
            raise ValueError(
                f"values and x must have shapes {(b, n)} and {(b, i)}, got {values.shape} and "
                f"{x.shape}"
            )
        v = np.array(values, dtype=np.float64)
        v[:, :i] = x
        flat = v.reshape(-1)
        pre_h = np.bincount(self._dst_h, self._w_h * flat[self._src_h], minlength=b * n)
        flat[self._hidden] = expit(GAIN * (pre_h[self._hidden] - self._bias_h))
        pre_o = np.bincount(self._dst_o, self._w_o * flat[self._src_o], minlength=b * o)
        y = expit(GAIN * (pre_o - self._bias_o)).reshape(b, o)
        v[:, i : i + o] = y
        return v, y
