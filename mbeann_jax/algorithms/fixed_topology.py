"""The fixed-topology network of the OpenAI-ES baseline: a genome that never changes shape.

:class:`FixedTopology` is an MBEANN genome with ``H`` hidden nodes, fully connected, run by the
same evaluator; :func:`params_to_population` and :func:`params_to_genome` map a parameter
vector onto it, :func:`init_params` draws the initial one. Layout and initialization:
``docs/architecture.md`` ("Module notes").
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from mbeann_jax.bridge.phenotype import Population, capacity_bucket
from mbeann_jax.genomes.genome import ROLE_HIDDEN, ROLE_INPUT, ROLE_OUTPUT, Genome


@dataclasses.dataclass(frozen=True)
class FixedTopology:
    """The fixed network: inputs -> H hidden (operon 1) -> outputs, plus inputs -> outputs.

    Attributes:
      n_inputs: ``I``.
      n_outputs: ``O``.
      n_hidden: ``H`` (0 gives MBEANN's initial input -> output network).
    """

    n_inputs: int
    n_outputs: int
    n_hidden: int = 8

    def __post_init__(self) -> None:
        for name, minimum in (("n_inputs", 1), ("n_outputs", 1), ("n_hidden", 0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < minimum:
                raise ValueError(f"{name} must be an integer >= {minimum}, got {v!r}")

    @property
    def n_nodes(self) -> int:
        """``I + O + H``."""
        return self.n_inputs + self.n_outputs + self.n_hidden

    @property
    def n_links(self) -> int:
        """``L = I O + I H + H O``."""
        i, o, h = self.n_inputs, self.n_outputs, self.n_hidden
        return i * o + i * h + h * o

    @property
    def n_params(self) -> int:
        """``D = L + O + H`` (weights, output biases, hidden biases)."""
        return self.n_links + self.n_outputs + self.n_hidden

    @property
    def n_operons(self) -> int:
        """2 with hidden nodes (operon 0 and operon 1), else 1."""
        return 2 if self.n_hidden > 0 else 1

    @property
    def capacity(self) -> int:
        """The compiled capacity: ``phenotype.capacity_bucket(n_nodes)``."""
        return capacity_bucket(self.n_nodes)

    def links(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The links in parameter order (see the module docstring).

        Returns:
          ``(src, dst, operon)``: (L,) int64 node ids (= slots) and (L,) int32 operons.
        """
        i, o, h = self.n_inputs, self.n_outputs, self.n_hidden
        k_io = np.arange(i * o, dtype=np.int64)
        k_ih = np.arange(i * h, dtype=np.int64)
        k_ho = np.arange(h * o, dtype=np.int64)
        src = np.concatenate([k_io // o, k_ih // h if h else k_ih, i + o + (k_ho // o)])
        dst = np.concatenate([i + k_io % o, i + o + (k_ih % h if h else k_ih), i + k_ho % o])
        operon = np.concatenate([np.zeros(i * o, np.int32), np.ones(i * h + h * o, np.int32)])
        return src, dst, operon

    def to_json(self) -> dict[str, int]:
        """Sizes for ``config.json``.

        Returns:
          ``{"n_inputs", "n_outputs", "n_hidden", "n_links", "n_params", "capacity"}``.
        """
        return {
            "n_inputs": self.n_inputs,
            "n_outputs": self.n_outputs,
            "n_hidden": self.n_hidden,
            "n_links": self.n_links,
            "n_params": self.n_params,
            "capacity": self.capacity,
        }


def _check_params(topology: FixedTopology, params: Any) -> None:
    if params.ndim < 1 or params.shape[-1] != topology.n_params:
        raise ValueError(
            f"parameter vectors must have shape (..., {topology.n_params}) for {topology}, "
            f"got {tuple(params.shape)}"
        )


def params_to_population(
    topology: FixedTopology, params: jax.Array, capacity: int | None = None
) -> Population:
    """Scatter parameter vectors into a compiled :class:`~mbeann_jax.bridge.phenotype.Population`.

    Pure JAX (jit-able, no host loop): one vectorised write of all links of all networks.

    Args:
      topology: the fixed network.
      params: (..., D) parameter vectors (layout in the module docstring).
      capacity: ``N``; None uses ``topology.capacity``.

    Returns:
      A population with batch shape ``params.shape[:-1]`` and float32 JAX arrays, equal to
      ``transform([params_to_genome(topology, p) for p in params])``.

    Example:
      >>> top = FixedTopology(6, 2, 4)
      >>> pop = params_to_population(top, jnp.zeros((3, top.n_params)))
      >>> pop.weights.shape
      (3, 32, 32)
    """
    params = jnp.asarray(params, jnp.float32)
    _check_params(topology, params)
    n = topology.capacity if capacity is None else int(capacity)
    if n < topology.n_nodes:
        raise ValueError(f"capacity {n} is smaller than the network's {topology.n_nodes} nodes")
    batch = params.shape[:-1]
    src, dst, _ = topology.links()
    n_links = topology.n_links
    flat = jnp.zeros((*batch, n * n), jnp.float32)
    weights = flat.at[..., dst * n + src].set(params[..., :n_links]).reshape(*batch, n, n)
    first, last = topology.n_inputs, topology.n_nodes
    bias = jnp.zeros((*batch, n), jnp.float32).at[..., first:last].set(params[..., n_links:])
    mask = np.zeros(n, bool)
    mask[topology.n_inputs + topology.n_outputs : last] = True
    hidden_mask = jnp.broadcast_to(jnp.asarray(mask), (*batch, n))
    return Population(
        weights,
        bias,
        hidden_mask,
        n_inputs=topology.n_inputs,
        n_outputs=topology.n_outputs,
        capacity=n,
    )


def params_to_genome(topology: FixedTopology, params: np.ndarray) -> Genome:
    """The :class:`~mbeann_jax.genomes.genome.Genome` of one parameter vector (host, numpy).

    Args:
      topology: the fixed network.
      params: (D,) parameters.

    Returns:
      A validated genome: node ids ``0..I+O+H-1``, hidden nodes in operon 1, link ids in
      parameter order, ``next_operon_id = n_operons``.
    """
    params = np.asarray(params, np.float64)
    if params.ndim != 1:
        raise ValueError(f"params_to_genome takes one (D,) vector, got shape {params.shape}")
    _check_params(topology, params)
    i, o, h = topology.n_inputs, topology.n_outputs, topology.n_hidden
    n_nodes, n_links = topology.n_nodes, topology.n_links
    src, dst, operon = topology.links()
    role = np.full(n_nodes, ROLE_HIDDEN, np.int8)
    role[:i] = ROLE_INPUT
    role[i : i + o] = ROLE_OUTPUT
    node_operon = np.zeros(n_nodes, np.int32)
    node_operon[i + o :] = 1
    node_bias = np.zeros(n_nodes, np.float64)
    node_bias[i:] = params[n_links:]
    genome = Genome(
        n_inputs=i,
        n_outputs=o,
        node_id=np.arange(n_nodes, dtype=np.int64),
        node_role=role,
        node_operon=node_operon,
        node_bias=node_bias,
        link_id=np.arange(n_links, dtype=np.int64),
        link_src=src,
        link_dst=dst,
        link_weight=params[:n_links].copy(),
        link_operon=operon,
        next_node_id=n_nodes,
        next_link_id=n_links,
        next_operon_id=topology.n_operons,
    )
    del h
    genome.validate()
    return genome


def init_params(
    topology: FixedTopology,
    rng: np.random.Generator,
    hidden_init_scale: float = 0.5,
    output_init_std: float = 0.01,
) -> np.ndarray:
    """Initial parameters (see the module docstring).

    Args:
      topology: the fixed network.
      rng: the trial's generator.
      hidden_init_scale: norm of each hidden node's input-weight row (normc initialization).
      output_init_std: standard deviation of the weights into the outputs and output biases.

    Returns:
      (D,) float32 parameters.
    """
    i, o, h = topology.n_inputs, topology.n_outputs, topology.n_hidden
    w_io = rng.normal(0.0, output_init_std, i * o)
    w_ih = rng.normal(0.0, 1.0, (i, h))  # [src, hidden]: link k = src * H + hidden
    w_ih *= hidden_init_scale / np.maximum(np.linalg.norm(w_ih, axis=0, keepdims=True), 1e-12)
    w_ho = rng.normal(0.0, output_init_std, h * o)
    b_o = rng.normal(0.0, output_init_std, o)
    b_h = np.zeros(h)
    return np.concatenate([w_io, w_ih.reshape(-1), w_ho, b_o, b_h]).astype(np.float32)
