"""The links an operon allows, numbered without a table: what add-link samples from.

The allowed pairs of an operon are numbered k = 0 .. n_allowed - 1:

* operon 0: k < I*O: input k // O -> output I + k % O; then the output self-loops;
* operon i >= 1, with hidden set H (h nodes, id order) and sources S = (inputs, outputs, H):
  k < (I+O+h)*h: S[k // h] -> H[k % h]; then, with k2 = k - (I+O+h)*h, H[k2 // O] -> output
  I + k2 % O.

:func:`nth_pair` is the k-th pair, :func:`operon_pairs` all of them in k order,
:func:`free_pairs` those not yet linked; :func:`allowed_pairs` is the public view of one
operon of a genome. Node ids are positions (``Genome``'s invariant).
"""

from __future__ import annotations

import numpy as np

from mbeann_jax.genomes.genome import Genome

__all__ = [
    "allowed_pairs",
    "free_pairs",
    "n_allowed_pairs",
    "nth_pair",
    "operon_hidden",
    "operon_pairs",
]


def n_allowed_pairs(n_in: int, n_out: int, h: int) -> int:
    """How many pairs an operon allows.

    Args:
        n_in: input nodes I.
        n_out: output nodes O.
        h: the operon's hidden nodes (0 for operon 0).

    Returns:
        I*O + O for operon 0, (I + O + h)*h + h*O for an operon with h hidden nodes.
    """
    if h == 0:
        return n_in * n_out + n_out
    return (n_in + n_out + h) * h + h * n_out


def nth_pair(k: int, n_in: int, n_out: int, hidden: list[int]) -> tuple[int, int]:
    """The k-th allowed pair of an operon (scalar version).

    Args:
        k: the pair number, 0 <= k < `n_allowed_pairs`.
        n_in: input nodes I.
        n_out: output nodes O.
        hidden: the operon's hidden node ids in id order (empty for operon 0).

    Returns:
        ``(source, target)`` node ids.
    """
    h = len(hidden)
    if h == 0:
        if k < n_in * n_out:
            return k // n_out, n_in + k % n_out
        o = n_in + k - n_in * n_out
        return o, o
    n_io = n_in + n_out
    a = (n_io + h) * h
    if k < a:
        s = k // h
        return (s if s < n_io else hidden[s - n_io]), hidden[k % h]
    k -= a
    return hidden[k // n_out], n_in + k % n_out


def operon_pairs(n_in: int, n_out: int, hidden: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """All allowed pairs of an operon, in k order (vector version of :func:`nth_pair`).

    Args:
        n_in: input nodes I.
        n_out: output nodes O.
        hidden: the operon's hidden node ids in id order (empty for operon 0).

    Returns:
        ``(src, dst)`` int64 arrays of node ids.
    """
    h = hidden.shape[0]
    n_io = n_in + n_out
    outputs = np.arange(n_in, n_io, dtype=np.int64)
    if h == 0:
        src = np.concatenate([np.repeat(np.arange(n_in, dtype=np.int64), n_out), outputs])
        dst = np.concatenate([np.tile(outputs, n_in), outputs])
        return src, dst
    sources = np.concatenate([np.arange(n_io, dtype=np.int64), hidden])
    src = np.concatenate([np.repeat(sources, h), np.repeat(hidden, n_out)])
    dst = np.concatenate([np.tile(hidden, n_io + h), np.tile(outputs, h)])
    return src, dst


def allowed_pairs(genome: Genome, operon: int) -> tuple[np.ndarray, np.ndarray]:
    """All allowed (source, target) pairs of one operon, linked or not.

    Operon 0: input -> output and output self-loops. Operon ``i >= 1`` with hidden nodes H:
    (input | output | H) -> H and H -> output (self-loops on H included).

    Args:
        genome: the genome.
        operon: the operon id.

    Returns:
        ``(src, dst)`` int64 arrays of node ids.
    """
    if not 0 <= operon < genome.next_operon_id:
        raise ValueError(f"operon {operon} does not exist (genome has {genome.n_operons})")
    hidden = operon_hidden(genome, operon)
    return operon_pairs(genome.n_inputs, genome.n_outputs, hidden)


def operon_hidden(g: Genome, op: int) -> np.ndarray:
    """Ids of the hidden nodes of operon ``op`` (ids are positions; inputs/outputs are in 0).

    Args:
        g: the genome.
        op: the operon id.

    Returns:
        An int64 array of node ids in id order (empty for operon 0).
    """
    if op == 0:
        return np.zeros(0, np.int64)
    return (g.node_operon == op).nonzero()[0]


_OPERON0_GRID: dict[tuple[int, int], np.ndarray] = {}


def _operon0_grid(n_in: int, n_out: int) -> np.ndarray:
    """Allowed cells of operon 0's (I + O) x O grid (cell ``s * O + d - I``), flattened."""
    grid = _OPERON0_GRID.get((n_in, n_out))
    if grid is None:
        grid = np.zeros((n_in + n_out, n_out), bool)
        grid[:n_in] = True
        grid[n_in + np.arange(n_out), np.arange(n_out)] = True
        grid = grid.reshape(-1)
        grid.flags.writeable = False
        _OPERON0_GRID[(n_in, n_out)] = grid
    return grid


def free_pairs(
    g: Genome, op: int, hidden: np.ndarray, stride: int, keys: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The allowed, not yet linked (source, target) pairs of one operon, in pair-number order.

    Args:
        g: the genome.
        op: the operon id.
        hidden: `operon_hidden(g, op)`.
        stride: the key stride, at least ``g.next_node_id``.
        keys: ``g.link_src * stride + g.link_dst``, the keys of the existing links.

    Returns:
        ``(src, dst)`` int64 arrays of node ids.
    """
    n_in, n_out = g.n_inputs, g.n_outputs
    if op == 0:
        mine = g.link_operon == 0
        taken = np.zeros((n_in + n_out) * n_out, bool)
        taken[g.link_src[mine] * n_out + (g.link_dst[mine] - n_in)] = True
        cells = (_operon0_grid(n_in, n_out) > taken).nonzero()[0]
        return cells // n_out, n_in + cells % n_out
    src, dst = operon_pairs(n_in, n_out, hidden)
    free = ~np.isin(src * stride + dst, keys)
    return src[free], dst[free]
