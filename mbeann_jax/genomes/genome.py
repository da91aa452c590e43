"""MBEANN genomes as flat numpy arrays.

A :class:`Genome` holds one network's node and link genes in a few flat numpy arrays (no
object graph), so a copy is a few array copies and the phenotype compiler reads the arrays
directly. MBEANN's operons are an operon id per node and per link: operon 0 holds the inputs,
the outputs and the links among them; every hidden node lives in one operon ``i >= 1``.
:meth:`Genome.validate` checks the invariants; :meth:`Genome.to_json` writes the genome format
of ``docs/formats.md``.
"""

from __future__ import annotations

import dataclasses
import json
from typing import Any

import numpy as np

ROLE_INPUT = 0
ROLE_HIDDEN = 1
ROLE_OUTPUT = 2

JSON_FORMAT = "mbeann_jax.genome"
JSON_VERSION = 1

INITIAL_STD = 0.01
INITIAL_STEP_SIZE = 0.01

_NODE_FIELDS = ("node_id", "node_role", "node_operon", "node_bias")
_LINK_FIELDS = ("link_id", "link_src", "link_dst", "link_weight", "link_operon")
_DTYPES = {
    "node_id": np.int64,
    "node_role": np.int8,
    "node_operon": np.int32,
    "node_bias": np.float64,
    "link_id": np.int64,
    "link_src": np.int64,
    "link_dst": np.int64,
    "link_weight": np.float64,
    "link_operon": np.int32,
}


@dataclasses.dataclass(eq=False)
class Genome:
    """One MBEANN genome: node and link genes as flat numpy arrays.

    ``==`` is identity (numpy arrays have no single truth value); compare genes with
    :meth:`equals`. Mutation functions never write into a genome's arrays: they build new
    arrays for the child.

    Attributes:
        n_inputs: number of input nodes ``I`` (ids ``0..I-1``).
        n_outputs: number of output nodes ``O`` (ids ``I..I+O-1``).
        node_id: (n_nodes,) int64, sorted ascending.
        node_role: (n_nodes,) int8, ``ROLE_INPUT``, ``ROLE_HIDDEN`` or ``ROLE_OUTPUT``.
        node_operon: (n_nodes,) int32, 0 for inputs and outputs, >= 1 for hidden nodes.
        node_bias: (n_nodes,) float64, 0 and unused for inputs.
        link_id: (n_links,) int64, sorted ascending, never reused.
        link_src: (n_links,) int64 source node ids.
        link_dst: (n_links,) int64 target node ids.
        link_weight: (n_links,) float64.
        link_operon: (n_links,) int32 operon of each link.
        next_node_id: next unused node id.
        next_link_id: next unused link id.
        next_operon_id: next unused operon id (equals the number of operons, operon 0 included).
        step_size: self-adaptive mutation step size (``step_mode="sa_one"``); unused otherwise.
    """

    n_inputs: int
    n_outputs: int
    node_id: np.ndarray
    node_role: np.ndarray
    node_operon: np.ndarray
    node_bias: np.ndarray
    link_id: np.ndarray
    link_src: np.ndarray
    link_dst: np.ndarray
    link_weight: np.ndarray
    link_operon: np.ndarray
    next_node_id: int
    next_link_id: int
    next_operon_id: int
    step_size: float = INITIAL_STEP_SIZE

    # ------------------------------------------------------------------ construction

    @classmethod
    def initial(
        cls,
        n_inputs: int,
        n_outputs: int,
        rng: np.random.Generator,
        *,
        std: float = INITIAL_STD,
        bound: float = 1.0,
        step_size: float = INITIAL_STEP_SIZE,
    ) -> Genome:
        """The MBEANN initial genome: operon 0 only, every input linked to every output.

        Output biases are drawn first, then the weights in (input, output) product order
        (link ``k`` joins input ``k // O`` to output ``I + k % O``); all from
        ``N(0, std**2)`` clipped to ``[-bound, bound]``.

        Args:
            n_inputs: number of inputs ``I`` (>= 1).
            n_outputs: number of outputs ``O`` (>= 1).
            rng: the random generator to draw biases and weights from.
            std: standard deviation of the initial weights and biases (0.01 in the paper).
            bound: clip bound of the initial values.
            step_size: initial self-adaptive step size (``sa_one``).

        Returns:
            A new genome with ``I * O`` links and no hidden node.

        Example:
            >>> g = Genome.initial(17, 6, np.random.default_rng(0))
            >>> g.n_links, g.n_hidden, g.n_operons
            (102, 0, 1)
        """
        n_inputs, n_outputs = int(n_inputs), int(n_outputs)
        if n_inputs < 1 or n_outputs < 1:
            raise ValueError(
                f"n_inputs and n_outputs must be >= 1, got n_inputs={n_inputs}, "
                f"n_outputs={n_outputs}"
            )
        n_io = n_inputs + n_outputs
        bias = np.clip(rng.normal(0.0, std, n_outputs), -bound, bound)
        weight = np.clip(rng.normal(0.0, std, n_inputs * n_outputs), -bound, bound)
        node_bias = np.zeros(n_io, np.float64)
        node_bias[n_inputs:] = bias
        node_role = np.full(n_io, ROLE_OUTPUT, np.int8)
        node_role[:n_inputs] = ROLE_INPUT
        n_links = n_inputs * n_outputs
        k = np.arange(n_links, dtype=np.int64)
        return cls(
            n_inputs=n_inputs,
            n_outputs=n_outputs,
            node_id=np.arange(n_io, dtype=np.int64),
            node_role=node_role,
            node_operon=np.zeros(n_io, np.int32),
            node_bias=node_bias,
            link_id=k,
            link_src=k // n_outputs,
            link_dst=n_inputs + k % n_outputs,
            link_weight=weight.astype(np.float64),
            link_operon=np.zeros(n_links, np.int32),
            next_node_id=n_io,
            next_link_id=n_links,
            next_operon_id=1,
            step_size=float(step_size),
        )

    def copy(self) -> Genome:
        """A deep copy (array copies; counters and step size are immutable scalars).

        Returns:
            A new genome that shares no array with this one.
        """
        return Genome(
            self.n_inputs,
            self.n_outputs,
            self.node_id.copy(),
            self.node_role.copy(),
            self.node_operon.copy(),
            self.node_bias.copy(),
            self.link_id.copy(),
            self.link_src.copy(),
            self.link_dst.copy(),
            self.link_weight.copy(),
            self.link_operon.copy(),
            self.next_node_id,
            self.next_link_id,
            self.next_operon_id,
            self.step_size,
        )

    # ------------------------------------------------------------------ sizes

    @property
    def n_nodes(self) -> int:
        """Number of nodes (inputs, outputs and hidden)."""
        return int(self.node_id.shape[0])

    @property
    def n_hidden(self) -> int:
        """Number of hidden nodes."""
        return int(self.node_id.shape[0]) - self.n_inputs - self.n_outputs

    @property
    def n_links(self) -> int:
        """Number of links."""
        return int(self.link_id.shape[0])

    @property
    def n_operons(self) -> int:
        """Number of operons, operon 0 included."""
        return int(self.next_operon_id)

    # ------------------------------------------------------------------ comparison

    def equals(self, other: Genome) -> bool:
        """Exact equality of every gene, counter and the step size.

        Args:
            other: the genome to compare with.

        Returns:
            True if both genomes are identical (dtypes included).
        """
        if not isinstance(other, Genome):
            return False
        for f in dataclasses.fields(self):
            a, b = getattr(self, f.name), getattr(other, f.name)
            if isinstance(a, np.ndarray):
                if a.dtype != b.dtype or a.shape != b.shape or not np.array_equal(a, b):
                    return False
            elif a != b:
                return False
        return True

    # ------------------------------------------------------------------ JSON

    def to_json(self) -> dict[str, Any]:
        """A JSON-serialisable dict (the genome format of ``docs/formats.md``).

        Returns:
            A dict of Python ints, floats and lists; ``json.dumps`` of it round-trips exactly.
        """
        return {
            "format": JSON_FORMAT,
            "version": JSON_VERSION,
            "n_inputs": int(self.n_inputs),
            "n_outputs": int(self.n_outputs),
            "next_node_id": int(self.next_node_id),
            "next_link_id": int(self.next_link_id),
            "next_operon_id": int(self.next_operon_id),
            "step_size": float(self.step_size),
            "nodes": {
                "id": self.node_id.tolist(),
                "role": self.node_role.tolist(),
                "operon": self.node_operon.tolist(),
                "bias": self.node_bias.tolist(),
            },
            "links": {
                "id": self.link_id.tolist(),
                "src": self.link_src.tolist(),
                "dst": self.link_dst.tolist(),
                "weight": self.link_weight.tolist(),
                "operon": self.link_operon.tolist(),
            },
        }

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> Genome:
        """Rebuild a genome from :meth:`to_json` output and validate it.

        Args:
            data: the dict produced by :meth:`to_json` (possibly via ``json.loads``).

        Returns:
            The genome.

        Raises:
            ValueError: on an unknown format or version, missing keys, or an invalid genome.
        """
        if not isinstance(data, dict):
            raise ValueError(f"genome JSON must be an object, got {type(data).__name__}")
        if data.get("format") != JSON_FORMAT:
            raise ValueError(f"not a genome: format is {data.get('format')!r}, not {JSON_FORMAT!r}")
        if data.get("version") != JSON_VERSION:
            raise ValueError(
                f"unsupported genome JSON version {data.get('version')!r} "
                f"(this code reads version {JSON_VERSION})"
            )
        try:
            nodes, links = data["nodes"], data["links"]
            genome = cls(
                n_inputs=int(data["n_inputs"]),
                n_outputs=int(data["n_outputs"]),
                node_id=np.asarray(nodes["id"], np.int64).reshape(-1),
                node_role=np.asarray(nodes["role"], np.int8).reshape(-1),
                node_operon=np.asarray(nodes["operon"], np.int32).reshape(-1),
                node_bias=np.asarray(nodes["bias"], np.float64).reshape(-1),
                link_id=np.asarray(links["id"], np.int64).reshape(-1),
                link_src=np.asarray(links["src"], np.int64).reshape(-1),
                link_dst=np.asarray(links["dst"], np.int64).reshape(-1),
                link_weight=np.asarray(links["weight"], np.float64).reshape(-1),
                link_operon=np.asarray(links["operon"], np.int32).reshape(-1),
                next_node_id=int(data["next_node_id"]),
                next_link_id=int(data["next_link_id"]),
                next_operon_id=int(data["next_operon_id"]),
                step_size=float(data["step_size"]),
            )
        except KeyError as e:
            raise ValueError(f"genome JSON is missing the key {e.args[0]!r}") from None
        genome.validate()
        return genome

    def to_json_str(self, **kwargs: Any) -> str:
        """``json.dumps(self.to_json(), **kwargs)``.

        Args:
            **kwargs: passed to ``json.dumps``.

        Returns:
            The JSON text.
        """
        return json.dumps(self.to_json(), **kwargs)

    @classmethod
    def from_json_str(cls, text: str) -> Genome:
        """Parse :meth:`to_json_str` output.

        Args:
            text: JSON text.

        Returns:
            The validated genome.
        """
        return cls.from_json(json.loads(text))

    # ------------------------------------------------------------------ validation

    def validate(self) -> None:
        """Check the genome's invariants, which mutation keeps and the phenotype relies on.

        * every gene array is 1-d with its dtype, node and link arrays of equal lengths;
        * node ids are exactly ``0..n_nodes-1`` (inputs, outputs, then hidden nodes in creation
          order; nodes are never deleted), so ``next_node_id == n_nodes`` and a node's id is
          its position and its slot in a compiled network; roles follow the ids;
        * inputs and outputs are in operon 0, hidden nodes in operons ``1..next_operon_id-1``,
          each of which holds a hidden node; input biases are 0, every bias and weight finite;
        * links are sorted by id, ids below ``next_link_id``; no dangling node id, no link into
          an input, from an output to another output or across the hidden nodes of two
          operons, no two links with the same (source, target); a link's operon is that of
          its hidden endpoint (0 without one);
        * the step size is positive and finite.

        Raises:
            ValueError: naming the first violated invariant and the offending gene.
        """
        self._check_arrays()
        self._check_nodes()
        self._check_links()
        if not (np.isfinite(self.step_size) and self.step_size > 0):
            raise ValueError(f"step_size must be positive and finite, got {self.step_size!r}")

    def _check_arrays(self) -> None:
        """The gene arrays' types, dtypes and lengths."""
        n_in, n_out = self.n_inputs, self.n_outputs
        if n_in < 1 or n_out < 1:
            raise ValueError(f"n_inputs and n_outputs must be >= 1, got {n_in}, {n_out}")
        for name in _NODE_FIELDS + _LINK_FIELDS:
            a = getattr(self, name)
            if not isinstance(a, np.ndarray) or a.ndim != 1:
                raise ValueError(f"{name} must be a 1-d numpy array")
            if a.dtype != _DTYPES[name]:
                raise ValueError(f"{name} must have dtype {np.dtype(_DTYPES[name])}, got {a.dtype}")
        n_nodes = self.node_id.shape[0]
        for name in _NODE_FIELDS:
            if getattr(self, name).shape[0] != n_nodes:
                raise ValueError(f"{name} has length {getattr(self, name).shape[0]}, not {n_nodes}")
        n_links = self.link_id.shape[0]
        for name in _LINK_FIELDS:
            if getattr(self, name).shape[0] != n_links:
                raise ValueError(f"{name} has length {getattr(self, name).shape[0]}, not {n_links}")

    def _check_nodes(self) -> None:
        """Node ids, roles, operons and biases."""
        n_in, n_io = self.n_inputs, self.n_inputs + self.n_outputs
        n_nodes = self.node_id.shape[0]
        nid, role, op = self.node_id, self.node_role, self.node_operon
        if n_nodes < n_io:
            raise ValueError(f"genome has {n_nodes} nodes, fewer than I + O = {n_io}")
        if n_nodes > 1 and np.any(np.diff(nid) <= 0):
            k = int(np.flatnonzero(np.diff(nid) <= 0)[0])
            kind = "duplicate node id" if nid[k] == nid[k + 1] else "nodes not sorted by id"
            raise ValueError(f"{kind}: node {int(nid[k + 1])} follows node {int(nid[k])}")
        if not np.array_equal(nid[:n_io], np.arange(n_io)):
            raise ValueError(f"the first {n_io} node ids must be 0..{n_io - 1} (inputs, outputs)")
        if int(nid[-1]) != n_nodes - 1:
            k = int(np.flatnonzero(nid != np.arange(n_nodes))[0])
            raise ValueError(
                f"node ids must be 0..{n_nodes - 1} without gaps (nodes are never deleted); "
                f"id {k} is missing"
            )
        if self.next_node_id != n_nodes:
            raise ValueError(
                f"next_node_id is {self.next_node_id} but the genome has {n_nodes} nodes "
                "(ids are issued one per node)"
            )
        expected_role = np.full(n_nodes, ROLE_HIDDEN, np.int8)
        expected_role[:n_in] = ROLE_INPUT
        expected_role[n_in:n_io] = ROLE_OUTPUT
        if np.any(role != expected_role):
            k = int(np.flatnonzero(role != expected_role)[0])
            raise ValueError(
                f"node {int(nid[k])} has role {int(role[k])}, expected {int(expected_role[k])} "
                f"(ids 0..{n_in - 1} inputs, {n_in}..{n_io - 1} outputs, then hidden)"
            )
        if np.any(op[:n_io] != 0):
            k = int(np.flatnonzero(op[:n_io] != 0)[0])
            raise ValueError(f"input/output node {int(nid[k])} is in operon {int(op[k])}, not 0")
        if np.any(op[n_io:] < 1):
            k = n_io + int(np.flatnonzero(op[n_io:] < 1)[0])
            raise ValueError(f"hidden node {int(nid[k])} is in operon {int(op[k])}; must be >= 1")
        if np.any(op >= self.next_operon_id):
            k = int(np.flatnonzero(op >= self.next_operon_id)[0])
            raise ValueError(
                f"node {int(nid[k])} is in operon {int(op[k])} >= next_operon_id "
                f"{self.next_operon_id}"
            )
        if self.next_operon_id < 1:
            raise ValueError(f"next_operon_id must be >= 1, got {self.next_operon_id}")
        used = np.zeros(self.next_operon_id, bool)
        used[0] = True
        used[op[n_io:]] = True
        if not used.all():
            k = int(np.flatnonzero(~used)[0])
            raise ValueError(f"operon {k} has no hidden node (operons are never empty)")
        if np.any(self.node_bias[:n_in] != 0.0):
            k = int(np.flatnonzero(self.node_bias[:n_in] != 0.0)[0])
            raise ValueError(f"input node {k} has bias {float(self.node_bias[k])!r}; must be 0")
        if not np.all(np.isfinite(self.node_bias)):
            k = int(np.flatnonzero(~np.isfinite(self.node_bias))[0])
            raise ValueError(f"node {int(nid[k])} has a non-finite bias")

    def _check_links(self) -> None:
        """Link ids, endpoints, the allowed pairs and the links' operons."""
        n_nodes, n_links = self.node_id.shape[0], self.link_id.shape[0]
        nid, role, op = self.node_id, self.node_role, self.node_operon
        lid, src, dst = self.link_id, self.link_src, self.link_dst
        if n_links > 1 and np.any(np.diff(lid) <= 0):
            k = int(np.flatnonzero(np.diff(lid) <= 0)[0])
            kind = "duplicate link id" if lid[k] == lid[k + 1] else "links not sorted by id"
            raise ValueError(f"{kind}: link {int(lid[k + 1])} follows link {int(lid[k])}")
        if n_links and (int(lid[0]) < 0 or int(lid[-1]) >= self.next_link_id):
            bad = int(lid[0]) if lid[0] < 0 else int(lid[-1])
            raise ValueError(f"link id {bad} outside [0, next_link_id={self.next_link_id})")
        if not np.all(np.isfinite(self.link_weight)):
            k = int(np.flatnonzero(~np.isfinite(self.link_weight))[0])
            raise ValueError(f"link {int(lid[k])} has a non-finite weight")
        si = np.searchsorted(nid, src)
        di = np.searchsorted(nid, dst)
        si_c = np.minimum(si, n_nodes - 1)
        di_c = np.minimum(di, n_nodes - 1)
        missing = (nid[si_c] != src) | (nid[di_c] != dst)
        if np.any(missing):
            k = int(np.flatnonzero(missing)[0])
            which = int(src[k]) if nid[si_c[k]] != src[k] else int(dst[k])
            raise ValueError(
                f"link {int(lid[k])} ({int(src[k])} -> {int(dst[k])}) refers to node {which}, "
                "which does not exist (dangling node id)"
            )
        rs, rd = role[si], role[di]
        bad = rd == ROLE_INPUT
        if np.any(bad):
            k = int(np.flatnonzero(bad)[0])
            raise ValueError(
                f"link {int(lid[k])} ({int(src[k])} -> {int(dst[k])}) goes into input node "
                f"{int(dst[k])}"
            )
        bad = (rs == ROLE_OUTPUT) & (rd == ROLE_OUTPUT) & (src != dst)
        if np.any(bad):
            k = int(np.flatnonzero(bad)[0])
            raise ValueError(
                f"link {int(lid[k])} ({int(src[k])} -> {int(dst[k])}) joins two different "
                "outputs (only output self-loops are allowed)"
            )
        os_, od = op[si], op[di]
        bad = (rs == ROLE_HIDDEN) & (rd == ROLE_HIDDEN) & (os_ != od)
        if np.any(bad):
            k = int(np.flatnonzero(bad)[0])
            raise ValueError(
                f"link {int(lid[k])} ({int(src[k])} -> {int(dst[k])}) joins hidden nodes of "
                f"different operons ({int(os_[k])} and {int(od[k])})"
            )
        expected_op = np.maximum(os_, od)
        bad = self.link_operon != expected_op
        if np.any(bad):
            k = int(np.flatnonzero(bad)[0])
            raise ValueError(
                f"link {int(lid[k])} ({int(src[k])} -> {int(dst[k])}) is booked in operon "
                f"{int(self.link_operon[k])}, but its endpoints put it in operon "
                f"{int(expected_op[k])}"
            )
        if n_links > 1:
            key = si.astype(np.int64) * n_nodes + di
            order = np.sort(key)
            dup = order[1:] == order[:-1]
            if np.any(dup):
                kk = int(order[1:][dup][0])
                s, d = int(nid[kk // n_nodes]), int(nid[kk % n_nodes])
                raise ValueError(f"duplicate link: more than one link {s} -> {d}")
