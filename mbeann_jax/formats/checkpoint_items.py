"""What a checkpoint holds besides plain arrays: genomes packed into flat arrays, numpy
generators as JSON, and the errors of reading a checkpoint back.

Part of :mod:`mbeann_jax.formats.checkpoint`, which re-exports every name.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from mbeann_jax.formats.files import FileWarning
from mbeann_jax.genomes.genome import Genome

BIT_GENERATORS: dict[str, type[np.random.BitGenerator]] = {
    "PCG64": np.random.PCG64,
    "PCG64DXSM": np.random.PCG64DXSM,
    "MT19937": np.random.MT19937,
    "Philox": np.random.Philox,
    "SFC64": np.random.SFC64,
}
"""The numpy bit generators a checkpoint may name (``default_rng`` uses PCG64)."""

_NODE_FIELDS = ("node_id", "node_role", "node_operon", "node_bias")
_LINK_FIELDS = ("link_id", "link_src", "link_dst", "link_weight", "link_operon")
_NODE_DTYPES = (np.int64, np.int8, np.int32, np.float64)
_LINK_DTYPES = (np.int64, np.int64, np.int64, np.float64, np.int32)


class CheckpointError(ValueError):
    """A checkpoint is missing, damaged, or belongs to another configuration."""


class CheckpointDamaged(CheckpointError):
    """A checkpoint that cannot be read back as it was written (unreadable files, a digest
    mismatch, missing or inconsistent entries): an older checkpoint may still be intact."""


class CheckpointWarning(FileWarning):
    """A resume passed over a damaged checkpoint (the command line prints it as a warning)."""


# ---------------------------------------------------------------------- genome packing


def pack_genomes(genomes: Sequence[Genome]) -> dict[str, np.ndarray]:
    """Flatten genomes into concatenated arrays plus per-genome sizes and scalars.

    Args:
        genomes: the genomes (any sizes).

    Returns:
        A dict: ``n_nodes``, ``n_links`` (G,) int64; the node and link fields concatenated;
        ``scalars`` (G, 5) int64 (n_inputs, n_outputs, next_node_id, next_link_id,
        next_operon_id); ``step_size`` (G,) float64.
    """
    genomes = list(genomes)
    out: dict[str, np.ndarray] = {
        "n_nodes": np.array([g.n_nodes for g in genomes], np.int64),
        "n_links": np.array([g.n_links for g in genomes], np.int64),
        "scalars": np.array(
            [
                [g.n_inputs, g.n_outputs, g.next_node_id, g.next_link_id, g.next_operon_id]
                for g in genomes
            ],
            np.int64,
        ).reshape(len(genomes), 5),
        "step_size": np.array([g.step_size for g in genomes], np.float64),
    }
    for name, dt in zip(_NODE_FIELDS + _LINK_FIELDS, _NODE_DTYPES + _LINK_DTYPES, strict=True):
        parts = [getattr(g, name) for g in genomes]
        out[name] = np.concatenate(parts).astype(dt) if parts else np.zeros(0, dt)
    return out


def unpack_genomes(arrays: dict[str, np.ndarray], validate: bool = True) -> list[Genome]:
    """Inverse of :func:`pack_genomes`.

    Args:
        arrays: the packed arrays.
        validate: run ``Genome.validate`` on each genome.

    Returns:
        The genomes.

    Raises:
        CheckpointError: if the arrays are inconsistent.
    """
    try:
        n_nodes = np.asarray(arrays["n_nodes"], np.int64)
        n_links = np.asarray(arrays["n_links"], np.int64)
        scalars = np.asarray(arrays["scalars"], np.int64).reshape(-1, 5)
        step = np.asarray(arrays["step_size"], np.float64)
        fields = {
            name: np.asarray(arrays[name], dt)
            for name, dt in zip(
                _NODE_FIELDS + _LINK_FIELDS, _NODE_DTYPES + _LINK_DTYPES, strict=True
            )
        }
    except KeyError as e:
        raise CheckpointDamaged(f"packed genomes lack the array {e.args[0]!r}") from None
    g_count = n_nodes.shape[0]
    if not (n_links.shape[0] == scalars.shape[0] == step.shape[0] == g_count):
        raise CheckpointDamaged("packed genome arrays have inconsistent genome counts")
    for name in _NODE_FIELDS:
        if fields[name].shape[0] != int(n_nodes.sum()):
            raise CheckpointDamaged(
                f"packed {name} has {fields[name].shape[0]} entries, expected {int(n_nodes.sum())}"
            )
    for name in _LINK_FIELDS:
        if fields[name].shape[0] != int(n_links.sum()):
            raise CheckpointDamaged(
                f"packed {name} has {fields[name].shape[0]} entries, expected {int(n_links.sum())}"
            )
    node_off = np.concatenate([[0], np.cumsum(n_nodes)])
    link_off = np.concatenate([[0], np.cumsum(n_links)])
    out = []
    for i in range(g_count):
        ns, ne = node_off[i], node_off[i + 1]
        ls, le = link_off[i], link_off[i + 1]
        s = scalars[i]
        g = Genome(
            n_inputs=int(s[0]),
            n_outputs=int(s[1]),
            **{name: fields[name][ns:ne].copy() for name in _NODE_FIELDS},
            **{name: fields[name][ls:le].copy() for name in _LINK_FIELDS},
            next_node_id=int(s[2]),
            next_link_id=int(s[3]),
            next_operon_id=int(s[4]),
            step_size=float(step[i]),
        )
        if validate:
            try:
                g.validate()
            except ValueError as e:
                raise CheckpointDamaged(f"genome {i} in the checkpoint is invalid: {e}") from None
        out.append(g)
    return out


# ---------------------------------------------------------------------- RNG state


def rng_state_to_json(rng: np.random.Generator) -> dict[str, Any]:
    """A numpy Generator's ``bit_generator.state`` with integers as strings (JSON-safe).

    Args:
        rng: the generator.

    Returns:
        The state dict.
    """
    return _ints_to_str(rng.bit_generator.state)


def rng_from_json(state: dict[str, Any]) -> np.random.Generator:
    """Rebuild a Generator from :func:`rng_state_to_json` output.

    The bit generator is one of :data:`BIT_GENERATORS`, chosen by the name in ``state``; any
    other name is an error (a name read from a file is never looked up in a module).

    Args:
        state: the state dict.

    Returns:
        A generator in exactly that state.

    Raises:
        CheckpointDamaged: for a name outside the table, or a state its bit generator rejects.
    """
    if not isinstance(state, dict):
        raise CheckpointDamaged(f"a generator state in the checkpoint is a {type(state).__name__}")
    try:
        state = _str_to_ints(state)
    except (TypeError, ValueError) as e:
        raise CheckpointDamaged(f"a generator state in the checkpoint is damaged: {e}") from None
    name = state.get("bit_generator")
    bit_gen_cls = BIT_GENERATORS.get(name) if isinstance(name, str) else None
    if bit_gen_cls is None:
        raise CheckpointDamaged(
            f"unknown numpy bit generator {name!r} in the checkpoint (known: "
            f"{', '.join(BIT_GENERATORS)})"
        )
    bg = bit_gen_cls()
    try:
        bg.state = state
    except (TypeError, ValueError, KeyError, OverflowError) as e:
        raise CheckpointDamaged(
            f"the {name} generator state in the checkpoint is damaged: {type(e).__name__}: {e}"
        ) from None
    return np.random.Generator(bg)


def _ints_to_str(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _ints_to_str(v) for k, v in x.items()}
    if isinstance(x, bool):
        return x
    if isinstance(x, int | np.integer):
        return {"__int__": str(int(x))}
    if isinstance(x, np.ndarray):
        return {"__array__": x.tolist(), "dtype": str(x.dtype)}
    return x


def _str_to_ints(x: Any) -> Any:
    if isinstance(x, dict):
        if set(x) == {"__int__"}:
            return int(x["__int__"])
        if set(x) == {"__array__", "dtype"}:
            return np.asarray(x["__array__"], dtype=x["dtype"])
        return {k: _str_to_ints(v) for k, v in x.items()}
    return x
