"""MBEANN mutations on :class:`~mbeann_jax.genomes.genome.Genome`: parameters, add-node, add-link.

Every function takes an explicit ``numpy.random.Generator`` and returns a NEW genome (the
parent is never modified). :func:`mutate` applies parameter mutation, add-node and add-link in
that order (``topology=False`` skips the last two: SPLIT-MBEANN's parameter-only group). The
mutations are those of ``docs/algorithm.md`` ("Mutations"); the order in which one call draws
its random numbers, which makes a seed give the same genomes, is in ``docs/architecture.md``
("genomes/").
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np

from mbeann_jax.genomes.genome import ROLE_HIDDEN, Genome
from mbeann_jax.genomes.link_pairs import (
    allowed_pairs,
    free_pairs,
    n_allowed_pairs,
    nth_pair,
    operon_hidden,
)

try:  # the clip ufunc itself, without np.clip's Python-level dispatch (small arrays)
    from numpy._core.umath import clip as _clip
except ImportError:  # pragma: no cover
    _clip = np.clip

__all__ = [
    "NEW_NODE_BIAS",
    "SPLIT_WEIGHT",
    "MutationConfig",
    "add_link",
    "add_node",
    "allowed_pairs",
    "mutate",
    "mutate_parameters",
    "mutate_population",
]

NEW_NODE_BIAS = 0.5
SPLIT_WEIGHT = 1.0


def _setting(default: object, help: str, choices: tuple | None = None):  # noqa: A002
    """A field that is a run setting: the command line takes its help text and choices."""
    return dataclasses.field(default=default, metadata={"help": help, "choices": choices})


@dataclasses.dataclass(frozen=True)
class MutationConfig:
    """Mutation rules (the genes live in the genome, the rules here).

    Attributes:
        p_param: probability that each weight and each bias is perturbed.
        step_size: fixed step size ``s`` (0.01 HalfCheetah, 0.005 Hopper/Walker2d).
        p_node: add-node probability (per operon, or per network, see ``probability_mode``).
        p_link: add-link probability.
        probability_mode: ``"operon"`` (the paper) or ``"network"`` (pyMBEANN's MuJoCo example).
        step_mode: ``"fixed"`` or ``"sa_one"`` (self-adaptive single step size).
        sa_min: lower clip of the self-adaptive step size.
        sa_max: upper clip of the self-adaptive step size.
        weight_bounds: (low, high) clip of weights after every mutation.
        bias_bounds: (low, high) clip of biases after every mutation.
        network_node_floor: floor of the add-node probability in ``"network"`` mode.
        network_link_floor: floor of the add-link probability in ``"network"`` mode.
    """

    # The fields with help text are run settings (``Config``, the command line); the rest
    # keep pyMBEANN's values.
    p_param: float = _setting(1.0, "parameter mutation probability")
    step_size: float = _setting(0.01, "parameter mutation step size")
    p_node: float = _setting(0.03, "add-node probability")
    p_link: float = _setting(0.3, "add-link probability")
    probability_mode: str = _setting(
        "operon", "per-operon or per-network topology probabilities", ("operon", "network")
    )
    step_mode: str = _setting("fixed", "fixed or self-adaptive step size", ("fixed", "sa_one"))
    sa_min: float = 0.001
    sa_max: float = 0.1
    weight_bounds: tuple[float, float] = (-1.0, 1.0)
    bias_bounds: tuple[float, float] = (-1.0, 1.0)
    network_node_floor: float = 0.01
    network_link_floor: float = 0.1

    def __post_init__(self) -> None:
        for name in ("p_param", "p_node", "p_link", "network_node_floor", "network_link_floor"):
            v = getattr(self, name)
            if isinstance(v, bool) or not (isinstance(v, int | float) and 0.0 <= v <= 1.0):
                raise ValueError(
                    f"MutationConfig.{name} must be a probability in [0, 1], got {v!r}"
                )
        v = self.step_size
        if isinstance(v, bool) or not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
            raise ValueError(f"MutationConfig.step_size must be >= 0 (a finite number), got {v!r}")
        if self.probability_mode not in ("operon", "network"):
            raise ValueError(
                f"MutationConfig.probability_mode must be 'operon' or 'network', "
                f"got {self.probability_mode!r}"
            )
        if self.step_mode not in ("fixed", "sa_one"):
            raise ValueError(
                f"MutationConfig.step_mode must be 'fixed' or 'sa_one', got {self.step_mode!r}"
            )
        if not (0.0 < self.sa_min <= self.sa_max):
            raise ValueError(
                f"MutationConfig needs 0 < sa_min <= sa_max, got sa_min={self.sa_min!r}, "
                f"sa_max={self.sa_max!r}"
            )
        for name in ("weight_bounds", "bias_bounds"):
            b = tuple(getattr(self, name))
            if len(b) != 2 or not b[0] < b[1]:
                raise ValueError(f"MutationConfig.{name} must be (low, high) with low < high")
            object.__setattr__(self, name, (float(b[0]), float(b[1])))
        lo, hi = self.bias_bounds
        if not lo <= NEW_NODE_BIAS <= hi:
            raise ValueError(f"bias_bounds {self.bias_bounds} must contain the new-node bias 0.5")
        lo, hi = self.weight_bounds
        if not lo <= SPLIT_WEIGHT <= hi or not lo <= 0.0 <= hi:
            raise ValueError(f"weight_bounds {self.weight_bounds} must contain 0 and 1")

    def node_probability(self, n_operons: int) -> float:
        """The add-node probability applied to each operon of a genome with ``n_operons``.

        Args:
            n_operons: number of operons, operon 0 included.

        Returns:
            ``p_node`` (``"operon"`` mode) or the network-normalised probability.
        """
        return _probability(self.p_node, n_operons, self.network_node_floor, self)

    def link_probability(self, n_operons: int) -> float:
        """The add-link probability applied to each operon of a genome with ``n_operons``.

        Args:
            n_operons: number of operons, operon 0 included.

        Returns:
            ``p_link`` (``"operon"`` mode) or the network-normalised probability.
        """
        return _probability(self.p_link, n_operons, self.network_link_floor, self)


def _probability(p: float, n_operons: int, floor: float, config: MutationConfig) -> float:
    if config.probability_mode == "operon":
        return p
    return max(floor, 1.0 - (1.0 - p) ** (1.0 / n_operons))


# ---------------------------------------------------------------------- parameters


def _child(genome: Genome) -> Genome:
    """A copy of ``genome`` whose weight and bias arrays are still shared (to be replaced)."""
    return Genome(
        genome.n_inputs,
        genome.n_outputs,
        genome.node_id.copy(),
        genome.node_role.copy(),
        genome.node_operon.copy(),
        genome.node_bias,
        genome.link_id.copy(),
        genome.link_src.copy(),
        genome.link_dst.copy(),
        genome.link_weight,
        genome.link_operon.copy(),
        genome.next_node_id,
        genome.next_link_id,
        genome.next_operon_id,
        genome.step_size,
    )


def _mutate_parameters(g: Genome, config: MutationConfig, rng: np.random.Generator) -> None:
    """Parameter mutation of ``g``; assigns NEW weight and bias arrays (never writes old ones)."""
    n_in = g.n_inputs
    n_links = g.link_weight.shape[0]
    n_bias = g.node_bias.shape[0] - n_in
    if config.step_mode == "sa_one":
        tau = 1.0 / math.sqrt(g.next_link_id + g.next_node_id - n_in)
        s = g.step_size * math.exp(tau * rng.standard_normal())
        g.step_size = min(max(s, config.sa_min), config.sa_max)
        s = g.step_size
    else:
        s = config.step_size
    p = config.p_param
    if p <= 0.0:
        g.link_weight = g.link_weight.copy()
        g.node_bias = g.node_bias.copy()
        return
    n = n_links + n_bias
    delta = rng.normal(0.0, s, n)
    if p < 1.0:
        delta[rng.random(n) >= p] = 0.0
    w = g.link_weight + delta[:n_links]
    _clip(w, config.weight_bounds[0], config.weight_bounds[1], out=w)
    g.link_weight = w
    b = g.node_bias.copy()
    bb = b[n_in:]
    bb += delta[n_links:]
    _clip(bb, config.bias_bounds[0], config.bias_bounds[1], out=bb)
    g.node_bias = b


def mutate_parameters(genome: Genome, config: MutationConfig, rng: np.random.Generator) -> Genome:
    """Gaussian perturbation of every weight and bias (paper eq. 6), then clipping.

    Args:
        genome: the parent (not modified).
        config: mutation rules (``p_param``, ``step_mode``, ``step_size``, bounds).
        rng: random generator.

    Returns:
        The mutated copy; its topology equals the parent's.

    Example:
        >>> g = Genome.initial(3, 2, np.random.default_rng(0))
        >>> child = mutate_parameters(g, MutationConfig(), np.random.default_rng(1))
    """
    g = _child(genome)
    _mutate_parameters(g, config, rng)
    return g


# ---------------------------------------------------------------------- add-node


def _selected_operons(n_ops: int, p: float, rng: np.random.Generator) -> list[int]:
    """The operons a topology mutation acts on: each of ``n_ops`` with probability ``p``.

    One uniform draw per operon, always ``n_ops`` of them, so the generator advances the same
    way whichever operons are picked.
    """
    u = rng.random(n_ops).tolist()
    return [op for op in range(n_ops) if u[op] < p]


def _add_node(g: Genome, config: MutationConfig, rng: np.random.Generator) -> None:
    """Add-node on ``g``; replaces arrays (never writes into existing ones)."""
    n_ops = g.next_operon_id
    selected = _selected_operons(n_ops, config.node_probability(n_ops), rng)
    if not selected:
        return
    remove: list[int] = []
    new_src: list[int] = []
    new_dst: list[int] = []
    new_w: list[float] = []
    new_op: list[int] = []
    node_op: list[int] = []
    node_id = g.next_node_id
    for op in selected:
        links = (g.link_operon == op).nonzero()[0]
        if links.size == 0:
            continue  # pyMBEANN stops here ("break"); we continue with the next operon.
        k = int(links[min(int(rng.random() * links.size), links.size - 1)])
        remove.append(k)
        if op == 0:
            target_op = g.next_operon_id
            g.next_operon_id += 1
        else:
            target_op = op
        # New link ids in pyMBEANN's order: new -> target first, then source -> new.
        new_src += [node_id, int(g.link_src[k])]
        new_dst += [int(g.link_dst[k]), node_id]
        new_w += [float(g.link_weight[k]), SPLIT_WEIGHT]
        new_op += [target_op, target_op]
        node_op.append(target_op)
        node_id += 1
    if not remove:
        return
    n_new = len(node_op)
    keep = np.ones(g.link_id.shape[0], bool)
    keep[remove] = False
    new_ids = range(g.next_link_id, g.next_link_id + 2 * n_new)
    g.link_id = np.concatenate((g.link_id[keep], new_ids), dtype=np.int64)
    g.link_src = np.concatenate((g.link_src[keep], new_src), dtype=np.int64)
    g.link_dst = np.concatenate((g.link_dst[keep], new_dst), dtype=np.int64)
    g.link_weight = np.concatenate((g.link_weight[keep], new_w), dtype=np.float64)
    g.link_operon = np.concatenate((g.link_operon[keep], new_op), dtype=np.int32)
    g.next_link_id += 2 * n_new
    g.node_id = np.concatenate(
        (g.node_id, range(g.next_node_id, g.next_node_id + n_new)), dtype=np.int64
    )
    g.node_role = np.concatenate((g.node_role, [ROLE_HIDDEN] * n_new), dtype=np.int8)
    g.node_operon = np.concatenate((g.node_operon, node_op), dtype=np.int32)
    g.node_bias = np.concatenate((g.node_bias, [NEW_NODE_BIAS] * n_new), dtype=np.float64)
    g.next_node_id += n_new


def add_node(genome: Genome, config: MutationConfig, rng: np.random.Generator) -> Genome:
    """Add-node mutation: per operon, maybe split one of its links with a new hidden node.

    Args:
        genome: the parent (not modified).
        config: mutation rules (``p_node``, ``probability_mode``).
        rng: random generator.

    Returns:
        The mutated copy.
    """
    g = genome.copy()
    _add_node(g, config, rng)
    return g


# ---------------------------------------------------------------------- add-link
#
# Add-link numbers the allowed pairs of an operon (genomes.link_pairs), samples a number k
# uniformly and rejects linked pairs (exactly uniform over the free pairs); when fewer than 1/8
# of the pairs are free it enumerates the free pairs instead.


def _append(a: np.ndarray, values: list) -> np.ndarray:
    """A new array: ``a`` followed by ``values`` (cheaper than np.concatenate for a few)."""
    n = a.shape[0]
    out = np.empty(n + len(values), a.dtype)
    out[:n] = a
    out[n:] = values
    return out


def _add_link(g: Genome, config: MutationConfig, rng: np.random.Generator) -> None:
    """Add-link on ``g``; replaces arrays (never writes into existing ones)."""
    n_ops = g.next_operon_id
    selected = _selected_operons(n_ops, config.link_probability(n_ops), rng)
    if not selected:
        return
    n_in, n_out = g.n_inputs, g.n_outputs
    stride = g.next_node_id
    keys: np.ndarray | None = None
    counts = np.bincount(g.link_operon, minlength=n_ops).tolist()
    new_src: list[int] = []
    new_dst: list[int] = []
    new_op: list[int] = []
    for op in selected:
        hidden = operon_hidden(g, op)
        n_allowed = n_allowed_pairs(n_in, n_out, hidden.shape[0])
        n_free = n_allowed - counts[op]
        if n_free <= 0:
            continue
        if keys is None:
            keys = g.link_src * stride + g.link_dst
        if 8 * n_free >= n_allowed:
            hid = hidden.tolist()
            while True:
                k = min(int(rng.random() * n_allowed), n_allowed - 1)
                s, d = nth_pair(k, n_in, n_out, hid)
                if not np.count_nonzero(keys == s * stride + d):
                    break
        else:
            src, dst = free_pairs(g, op, hidden, stride, keys)
            k = min(int(rng.random() * src.shape[0]), src.shape[0] - 1)
            s, d = int(src[k]), int(dst[k])
        new_src.append(s)
        new_dst.append(d)
        new_op.append(op)
    if not new_src:
        return
    n_new = len(new_src)
    g.link_id = _append(g.link_id, list(range(g.next_link_id, g.next_link_id + n_new)))
    g.link_src = _append(g.link_src, new_src)
    g.link_dst = _append(g.link_dst, new_dst)
    g.link_weight = _append(g.link_weight, [0.0] * n_new)
    g.link_operon = _append(g.link_operon, new_op)
    g.next_link_id += n_new


def add_link(genome: Genome, config: MutationConfig, rng: np.random.Generator) -> Genome:
    """Add-link mutation: per operon, maybe add one allowed, not yet linked pair (weight 0).

    Args:
        genome: the parent (not modified).
        config: mutation rules (``p_link``, ``probability_mode``).
        rng: random generator.

    Returns:
        The mutated copy (equal to the parent if no operon was selected or none had a free pair).
    """
    g = genome.copy()
    _add_link(g, config, rng)
    return g


# ---------------------------------------------------------------------- all together


def mutate(
    genome: Genome, config: MutationConfig, rng: np.random.Generator, topology: bool = True
) -> Genome:
    """Mutate a copy of ``genome``: parameters, then add-node, then add-link.

    Args:
        genome: the parent (never modified).
        config: mutation rules.
        rng: random generator (its draw order: ``docs/architecture.md``, "genomes/").
        topology: False applies parameter mutation only (SPLIT-MBEANN's parameter group).

    Returns:
        The child genome.

    Example:
        >>> rng = np.random.default_rng(0)
        >>> child = mutate(Genome.initial(17, 6, rng), MutationConfig(), rng)
    """
    g = _child(genome)
    _mutate_parameters(g, config, rng)
    if topology:
        _add_node(g, config, rng)
        _add_link(g, config, rng)
    return g


def mutate_population(
    genomes: Sequence[Genome],
    config: MutationConfig,
    rng: np.random.Generator,
    topology: bool | Sequence[bool] | np.ndarray = True,
) -> list[Genome]:
    """Mutate each genome in turn with the same generator.

    Equivalent to ``[mutate(g, config, rng, t) for g, t in zip(genomes, topology)]``: the
    result for genome ``i`` depends only on the generator's state when its turn comes.

    Args:
        genomes: parents (not modified).
        config: mutation rules.
        rng: random generator, consumed genome by genome.
        topology: one bool for all, or one per genome (SPLIT-MBEANN's topology group mask).

    Returns:
        The children, in order.
    """
    n = len(genomes)
    if isinstance(topology, bool | np.bool_):
        mask = [bool(topology)] * n
    else:
        mask = [bool(t) for t in np.asarray(topology).reshape(-1)]
        if len(mask) != n:
            raise ValueError(f"topology mask has {len(mask)} entries for {n} genomes")
    return [mutate(g, config, rng, t) for g, t in zip(genomes, mask, strict=True)]
