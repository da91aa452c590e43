"""Checkpoints with orbax-checkpoint: atomic, digested, restored newest-intact-first.

A checkpoint is one orbax step directory (step = the next generation to evaluate) with an
``arrays`` item (nested numpy arrays) and a ``meta`` item (JSON, with a SHA-256 digest of
both); genomes are packed as flat arrays (:func:`pack_genomes`), generators as their bit
generator's state. Format and recovery rules: ``docs/architecture.md`` ("Module notes").
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import sys
import traceback
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mbeann_jax.formats.checkpoint_items import (  # noqa: F401  (part of this module's API)
    BIT_GENERATORS,
    CheckpointDamaged,
    CheckpointError,
    CheckpointWarning,
    pack_genomes,
    rng_from_json,
    rng_state_to_json,
    unpack_genomes,
)

LOGGER = logging.getLogger("mbeann_jax.formats")

FORMAT = "mbeann_jax.checkpoint"
VERSION = 2
"""The format version this release writes."""

READABLE_VERSIONS = (1, 2)
"""The format versions this release reads (1: the digest covers the arrays only)."""

# ---------------------------------------------------------------------- save / restore


def _flatten(tree: dict[str, Any], prefix: str = "") -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {}
    for k in sorted(tree):
        v = tree[k]
        path = f"{prefix}/{k}" if prefix else str(k)
        if isinstance(v, dict):
            out.update(_flatten(v, path))
        else:
            out[path] = np.asarray(v)
    return out


def _unflatten(flat: dict[str, np.ndarray]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for path, v in flat.items():
        node = out
        parts = path.split("/")
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        node[parts[-1]] = v
    return out


def digest(flat: dict[str, np.ndarray], meta: dict[str, Any] | None = None) -> str:
    """SHA-256 of flattened arrays (names, dtypes, shapes and bytes, in name order) and, from
    format 2 on, of the metadata.

    Args:
        flat: path -> array.
        meta: the metadata (every key but ``digest`` is covered, as canonical JSON: sorted
            keys, no spaces); None digests the arrays only (format 1).

    Returns:
        The hex digest.
    """
    h = hashlib.sha256()
    for path in sorted(flat):
        a = np.ascontiguousarray(flat[path])
        h.update(f"{path}|{a.dtype.str}|{a.shape}|".encode())
        h.update(a.tobytes())
    if meta is not None:
        h.update(b"meta|")
        h.update(_canonical_json({k: v for k, v in meta.items() if k != "digest"}).encode())
    return h.hexdigest()


def _canonical_json(value: Any) -> str:
    return json.dumps(value, sort_keys=True, separators=(",", ":"), allow_nan=True)


def _manager(directory: str | os.PathLike[str], keep: int | None = None, create: bool = False):
    import orbax.checkpoint as ocp  # slow to import: readers of run directories never need it

    options = ocp.CheckpointManagerOptions(
        max_to_keep=keep, create=create, enable_async_checkpointing=False
    )
    return ocp.CheckpointManager(
        os.path.abspath(directory), options=options, item_names=("arrays", "meta")
    )


def save_checkpoint(
    directory: str | os.PathLike[str],
    step: int,
    arrays: dict[str, Any],
    meta: dict[str, Any],
    keep: int = 2,
) -> None:
    """Save one checkpoint atomically (format :data:`VERSION`).

    Args:
        directory: the checkpoints directory (created if needed).
        step: the step number (the next generation to evaluate).
        arrays: nested dict of numpy arrays.
        meta: JSON-serialisable metadata (the keys ``format``, ``version``, ``digest`` and
            ``empty`` are added).
        keep: number of checkpoints to keep.
    """
    import orbax.checkpoint as ocp  # as in _manager

    flat = _flatten(arrays)
    empty = {p: [a.dtype.str, list(a.shape)] for p, a in flat.items() if a.size == 0}
    tree = _unflatten({p: a for p, a in flat.items() if a.size > 0})
    # The digest is of the metadata as it reads back (JSON: tuples become lists), its key
    # order kept (a champion file written from a restored record keeps its layout).
    meta = json.loads(json.dumps(dict(meta, format=FORMAT, version=VERSION, empty=empty)))
    meta["digest"] = digest(flat, meta)
    Path(directory).mkdir(parents=True, exist_ok=True)
    quiet_closed_loop_callbacks()  # a save cut short by Ctrl-C or SIGTERM leaves writes in flight
    mngr = _manager(directory, keep=keep, create=True)
    try:
        mngr.save(
            int(step),
            args=ocp.args.Composite(
                arrays=ocp.args.StandardSave(tree), meta=ocp.args.JsonSave(meta)
            ),
            force=True,
        )
        mngr.wait_until_finished()
    finally:
        mngr.close()


def all_steps(directory: str | os.PathLike[str]) -> list[int]:
    """The complete checkpoint steps in ``directory``, oldest first (empty if none).

    Args:
        directory: the checkpoints directory.

    Returns:
        The steps orbax lists as complete (a step it was still writing is not among them).
    """
    if not Path(directory).is_dir():
        return []
    mngr = _manager(directory)
    try:
        return sorted(int(s) for s in mngr.all_steps())
    finally:
        mngr.close()


def latest_step(directory: str | os.PathLike[str]) -> int | None:
    """The newest complete checkpoint step in ``directory`` (None if there is none).

    Args:
        directory: the checkpoints directory.

    Returns:
        The step or None.
    """
    steps = all_steps(directory)
    return steps[-1] if steps else None


def _closed_loop_callback(unraisable: Any) -> bool:
    """Whether an unraisable error is checkpoint I/O calling into an event loop that has closed."""
    error = unraisable.exc_value
    if unraisable.object is not None or not isinstance(error, RuntimeError):
        return False
    frames = traceback.extract_tb(unraisable.exc_traceback)
    return str(error) == "Event loop is closed" and any(
        f.name == "call_soon_threadsafe" for f in frames
    )


def quiet_closed_loop_callbacks() -> None:
    """Log, instead of printing, the errors of checkpoint I/O that ends after its event loop closed.

    When a restore fails on a damaged file, or a save is cut short by Ctrl-C or SIGTERM, orbax
    closes its asyncio event loop while tensorstore still reads or writes the checkpoint's
    other files; as each of those ends, tensorstore calls the closed loop's
    ``call_soon_threadsafe``, whose ``RuntimeError: Event loop is closed`` Python prints as a
    traceback (dozens of lines around the one message that matters, although the restore's
    result is right and the interrupted save is replaced by the run's own save of its last
    complete generation). Those errors go to :data:`LOGGER` at DEBUG level; every other
    unraisable error keeps its handling. Installed once per process.
    """
    previous = sys.unraisablehook
    if getattr(previous, "_mbeann_closed_loop", False):
        return

    def hook(unraisable: Any) -> None:
        if _closed_loop_callback(unraisable):
            LOGGER.debug(
                "a checkpoint read ended after its event loop closed: %r", unraisable.exc_value
            )
            return
        previous(unraisable)

    hook._mbeann_closed_loop = True  # type: ignore[attr-defined]
    sys.unraisablehook = hook


def restore_checkpoint(
    directory: str | os.PathLike[str], step: int | None = None
) -> tuple[dict[str, Any], dict[str, Any], int]:
    """Restore a checkpoint and check its integrity.

    Args:
        directory: the checkpoints directory.
        step: the step to restore; None for the latest.

    Returns:
        ``(arrays, meta, step)``.

    Raises:
        CheckpointError: if there is no checkpoint (or not that step).
        CheckpointDamaged: if it cannot be read, is of an unknown format or version, or its
            digest does not match its arrays and (format 2) its metadata.
    """
    import orbax.checkpoint as ocp  # as in _manager

    if not Path(directory).is_dir():
        raise CheckpointError(f"no checkpoint directory {directory}")
    steps = all_steps(directory)
    if step is None:
        if not steps:
            raise CheckpointError(f"no complete checkpoint in {directory}")
        step = steps[-1]
    if int(step) not in steps:
        have = ", ".join(map(str, steps)) or "none"
        raise CheckpointError(
            f"no checkpoint of generation {step} in {directory} (complete checkpoints: {have})"
        )
    where = f"checkpoint {step} in {directory}"
    quiet_closed_loop_callbacks()  # a damaged file's restore leaves reads in flight
    mngr = _manager(directory)
    try:
        try:
            restored = mngr.restore(
                int(step),
                args=ocp.args.Composite(
                    arrays=ocp.args.StandardRestore(), meta=ocp.args.JsonRestore()
                ),
            )
            arrays_tree, meta = restored["arrays"], restored["meta"]
        except Exception as e:  # orbax raises many kinds of errors on damaged files
            raise CheckpointDamaged(
                f"{where} is damaged or unreadable: {type(e).__name__}: {_short(e)}"
            ) from e
    finally:
        mngr.close()
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise CheckpointDamaged(f"{where} is not an mbeann_jax checkpoint (its meta/ is not)")
    version = meta.get("version")
    if version not in READABLE_VERSIONS:
        raise CheckpointDamaged(
            f"{where} has format version {version!r}; this release reads versions "
            f"{', '.join(map(str, READABLE_VERSIONS))}"
        )
    try:
        flat = {p: np.asarray(a) for p, a in _flatten(arrays_tree).items()}
        for p, (dt, shape) in meta.get("empty", {}).items():
            flat[p] = np.zeros(shape, np.dtype(dt))
        ok = digest(flat, meta if version >= 2 else None) == meta.get("digest")
    except (TypeError, ValueError, AttributeError) as e:
        raise CheckpointDamaged(f"{where} is damaged: {type(e).__name__}: {e}") from None
    if not ok:
        what = "its arrays and metadata do not" if version >= 2 else "its arrays do not"
        raise CheckpointDamaged(f"{where} is damaged: {what} match their digest")
    return _unflatten(flat), meta, int(step)


def _short(e: BaseException, limit: int = 300) -> str:
    text = " ".join(str(e).split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def damaged_folder(directory: str | os.PathLike[str]) -> Path:
    """Where :func:`restore_intact` moves the damaged checkpoints of ``directory``."""
    d = Path(directory)
    return d.with_name(d.name + ".damaged")


def restore_intact(
    directory: str | os.PathLike[str],
    build: Callable[[dict[str, Any], dict[str, Any], int], Any] | None = None,
    *,
    step: int | None = None,
    remedy: str = "restore the folder from a backup, or move it away to start the run again",
) -> tuple[Any, int] | None:
    """The newest intact checkpoint of ``directory``, built into a run state.

    Without ``step``, the steps are tried newest first: one that is damaged (it cannot be read,
    its digest does not match, or ``build`` finds it damaged: :class:`CheckpointDamaged`) is
    passed over for the next older one. When an older one is used, a
    :class:`CheckpointWarning` names each damaged step, why, and the step used, and the damaged
    steps are moved to :func:`damaged_folder` (so that the resumed run can save those steps
    again, and a later resume does not meet them). Any other error (a checkpoint of another
    run) is raised as it is: it is not damage, and an older checkpoint would not be this run's
    either.

    Args:
        directory: the checkpoints directory.
        build: ``build(arrays, meta, step)`` -> the restored value (default: ``(arrays,
            meta)``); it raises :class:`CheckpointDamaged` for a checkpoint it cannot use.
        step: restore exactly this step (no fallback: a missing or damaged one is an error).
        remedy: what the error says to do when every checkpoint is damaged.

    Returns:
        ``(value, step)``, or None when ``directory`` holds no complete checkpoint.

    Raises:
        CheckpointError: when ``step`` is not there, or every checkpoint is damaged (the
            message names each and what to do).
        CheckpointDamaged: when the given ``step`` is damaged.
    """
    if build is None:

        def build(arrays: dict[str, Any], meta: dict[str, Any], _: int) -> Any:
            return arrays, meta

    if step is not None:
        arrays, meta, got = restore_checkpoint(directory, step)
        return build(arrays, meta, got), got
    steps = all_steps(directory)
    if not steps:
        return None
    damaged: list[tuple[int, str]] = []
    for s in reversed(steps):
        try:
            arrays, meta, _ = restore_checkpoint(directory, s)
            value = build(arrays, meta, s)
        except CheckpointDamaged as e:
            damaged.append((s, str(e)))
            continue
        if damaged:
            _set_aside(directory, [d for d, _ in damaged])
            detail = "; ".join(why for _, why in damaged)  # each names its checkpoint
            warnings.warn(
                f"{directory}: the newest checkpoint{'s' if len(damaged) > 1 else ''} "
                f"{', '.join(str(d) for d, _ in damaged)} "
                f"{'are' if len(damaged) > 1 else 'is'} damaged, resuming from checkpoint {s} "
                f"instead (the damaged ones are moved to {damaged_folder(directory)}); {detail}",
                CheckpointWarning,
                stacklevel=2,
            )
        return value, s
    detail = "; ".join(why for _, why in damaged)  # each names its checkpoint
    raise CheckpointError(f"{directory} holds no intact checkpoint ({detail}); {remedy}")


def _set_aside(directory: str | os.PathLike[str], steps: Sequence[int]) -> None:
    """Move checkpoint steps into :func:`damaged_folder` (a name taken gets a suffix)."""
    target = damaged_folder(directory)
    target.mkdir(parents=True, exist_ok=True)
    for s in steps:
        dst, n = target / str(s), 1
        while dst.exists():
            dst, n = target / f"{s}-{n}", n + 1
        shutil.move(str(Path(directory) / str(s)), str(dst))


def remove_steps_after(directory: str | os.PathLike[str], step: int) -> list[int]:
    """Delete the checkpoints newer than ``step`` (a resume from an earlier generation).

    Args:
        directory: the checkpoints directory.
        step: the generation resumed from.

    Returns:
        The steps deleted.
    """
    gone = [s for s in all_steps(directory) if s > step]
    for s in gone:
        shutil.rmtree(Path(directory) / str(s))
    return gone
