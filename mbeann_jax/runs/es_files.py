"""The files of an OpenAI-ES run: ``config.json``, ``history.csv``, champions, checkpoints.

What :mod:`mbeann_jax.runs.es_run` writes and reads back: the run's identity (the settings a resume
must match), the history and champion writer, the checkpoint of the whole loop state (ES
parameters, Adam state, JAX keys, numpy generator states, normalizer sums, generation,
per-trial env steps, best-ever records, history rows) and a run directory's status.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import platform
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax

from mbeann_jax.algorithms.fixed_topology import FixedTopology, params_to_genome
from mbeann_jax.algorithms.openai_es import ESRunState
from mbeann_jax.formats import checkpoint as ckpt
from mbeann_jax.formats.history_io import HISTORY_COLUMNS as DOCUMENTED_COLUMNS
from mbeann_jax.formats.history_io import check_same_run, run_difference
from mbeann_jax.settings.es_config import (
    ALGORITHM,
    OpenAIESConfig,
)

RUN_FORMAT = "mbeann_jax.openai_es_run"
"""``config.json``'s ``format``; the settings are under ``"config"`` as in ``evolution``'s."""

HISTORY_COLUMNS: tuple[str, ...] = (
    *DOCUMENTED_COLUMNS,
    "n_diverged",
    "best_ever",
    "center",
    "env_steps_total",
)
"""``history.csv`` columns: architecture.md's, then ``n_diverged`` and ``best_ever`` (as
``evolution``), ``center`` (NaN without ``eval_center``) and ``env_steps_total``."""


def versions() -> dict[str, str]:
    import mbeann_jax

    out = {
        "python": platform.python_version(),
        "mbeann_jax": mbeann_jax.__version__,
        "jax": jax.__version__,
        "optax": optax.__version__,
        "numpy": np.__version__,
    }
    try:
        import mujoco

        out["mujoco"] = mujoco.__version__
    except ImportError:  # pragma: no cover
        pass
    out["device"] = str(jax.devices()[0].device_kind)
    return out


class RunWriter:
    """Writes a run directory: ``config.json``, ``history.csv`` (flushed per generation; it
    starts with ``rows``, a resumed run's earlier rows) and champion files (MBEANN's format)."""

    def __init__(
        self,
        out: Path,
        config: OpenAIESConfig,
        topology: FixedTopology,
        meta: dict[str, Any],
        rows: Sequence[dict[str, Any]] = (),
    ) -> None:
        self.out, self.config, self.topology = out, config, topology
        (out / "champions").mkdir(parents=True, exist_ok=True)
        data = {"format": RUN_FORMAT, "config": config.to_json()}
        data.update(meta)
        _write_json(out / "config.json", data)
        self._file = (out / "history.csv").open("w", newline="")
        self._csv = csv.DictWriter(self._file, fieldnames=list(HISTORY_COLUMNS))
        self._csv.writeheader()
        for r in rows:  # the rows of a resumed run's checkpoint
            self._csv.writerow(r)
        self._file.flush()

    def row(self, row: dict[str, Any]) -> None:
        """Append one history row."""
        self._csv.writerow(row)

    def champion(
        self, name: str, trial: int, generation: int, fitness: float | None, params, stat
    ) -> None:
        """Write ``champions/{name}.json`` for a parameter vector."""
        data = {
            "task": self.config.task,
            "algorithm": ALGORITHM,
            "trial": int(trial),
            "generation": int(generation),
            "fitness": None if fitness is None else float(fitness),
            "genome": params_to_genome(self.topology, params).to_json(),
            "normalizer": None if stat is None else stat.to_json(),
        }
        _write_json(self.out / "champions" / f"{name}.json", data)

    def flush(self) -> None:
        """Flush the history file (once per generation)."""
        self._file.flush()

    def close(self) -> None:
        """Close the history file."""
        self._file.close()


def _write_json(path: Path, data: dict[str, Any]) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(data, indent=1))
    tmp.replace(path)


# ---------------------------------------------------------------------- checkpoints

DEFAULT_CHECKPOINT_EVERY = 10
""":func:`run_openai_es`'s default checkpoint interval (generations), as MBEANN's ``Config``."""

KEEP_CHECKPOINTS = 2
"""How many checkpoints a run directory keeps (the newest)."""

CHECKPOINT_KIND = "mbeann_jax.openai_es_state"
"""``meta["kind"]`` of an OpenAI-ES checkpoint (``meta["format"]`` is ``checkpoint.FORMAT``)."""


def run_identity(
    config: OpenAIESConfig, trials: int, seed: int, env_step_budget: int | None
) -> dict[str, Any]:
    """What makes two runs the same run: settings, trials, seed and budget."""
    budget = None if env_step_budget is None else int(env_step_budget)
    return {
        "config": config.to_json(),
        "trials": int(trials),
        "seed": int(seed),
        "env_step_budget": budget,
    }


def latest_checkpoint(run_dir: str | Path) -> int | None:
    """The newest complete checkpoint step of an OpenAI-ES run directory.

    Args:
      run_dir: the run directory (its checkpoints are in ``checkpoints/``).

    Returns:
      The step (the number of generations it holds), or None without a complete checkpoint.
    """
    directory = Path(run_dir) / "checkpoints"
    try:
        return ckpt.latest_step(directory)
    except Exception as e:  # orbax on an unreadable directory
        raise ckpt.CheckpointError(f"cannot read the checkpoints in {directory}: {e}") from e


def _stat_arrays(stats: list[Any]) -> dict[str, np.ndarray]:
    return {
        "sum": np.stack([st.sum for st in stats]).astype(np.float64),
        "sumsq": np.stack([st.sumsq for st in stats]).astype(np.float64),
        "count": np.array([st.count for st in stats], np.float64),
    }


def _stats_from(a: dict[str, Any], k_trials: int, obs_dim: int) -> list[Any]:
    from mbeann_jax.genomes.normalizer import RunningStat

    s, sq, c = (np.asarray(a[n], np.float64) for n in ("sum", "sumsq", "count"))
    if s.shape != (k_trials, obs_dim) or sq.shape != s.shape or c.shape != (k_trials,):
        raise ckpt.CheckpointError(
            f"normalizer statistics of shapes {s.shape}, {sq.shape}, {c.shape} in the "
            f"checkpoint, expected ({k_trials}, {obs_dim})"
        )
    return [RunningStat(s[k].copy(), sq[k].copy(), float(c[k])) for k in range(k_trials)]


def _json_value(v: Any) -> Any:
    """A history value for JSON: numpy scalars as Python ones, NaN / inf as None."""
    if isinstance(v, np.generic):
        v = v.item()
    return None if isinstance(v, float) and not math.isfinite(v) else v


def state_identity(state: ESRunState) -> dict[str, Any]:
    """:func:`run_identity` of a run state."""
    return run_identity(state.config, state.trials, state.seed, state.env_step_budget)


def state_to_checkpoint(state: ESRunState) -> tuple[dict[str, Any], dict[str, Any]]:
    """Split the run state into orbax items (arrays, JSON metadata)."""
    leaves, treedef = jax.tree_util.tree_flatten(state.es)
    arrays: dict[str, Any] = {
        "es": {f"leaf{i:03d}": np.asarray(x) for i, x in enumerate(leaves)},
        "keys": np.asarray(state.keys),
        "env_steps_total": np.asarray(state.env_steps_total, np.int64),
        "active": np.asarray(state.active, np.int8),
        "best_fitness": np.asarray(state.best_fit, np.float64),
        "best_generation": np.asarray(state.best_gen, np.int64),
        "best_params": np.asarray(state.best_params, np.float32),
    }
    if state.stats[0] is not None:
        arrays["stat"] = _stat_arrays(state.stats)
        arrays["best_stat"] = _stat_arrays(state.best_stats)
    meta = {
        "kind": CHECKPOINT_KIND,
        "run": state_identity(state),
        "generation": int(state.generation),
        "es_treedef": str(treedef),
        "rngs": [ckpt.rng_state_to_json(r) for r in state.rngs],
        "history": [{k: _json_value(v) for k, v in r.items()} for r in state.rows],
    }
    return arrays, meta


def restore_latest(
    path: Path, identity: dict[str, Any]
) -> tuple[dict[str, Any], dict[str, Any]] | None:
    """The newest intact checkpoint of ``path`` (None if the run has none), checked to be this
    run's; a damaged newer one is passed over with a warning
    (:func:`mbeann_jax.formats.checkpoint.restore_intact`).

    Raises:
      CheckpointError: every checkpoint damaged, a checkpoint directory with no complete
        step, or a checkpoint of another run.
    """
    directory = path / "checkpoints"

    def build(arrays: dict[str, Any], meta: dict[str, Any], step: int) -> Any:
        if meta.get("kind") != CHECKPOINT_KIND:
            raise ckpt.CheckpointDamaged(
                f"checkpoint {step} in {directory} is not an OpenAI-ES one"
            )
        saved = meta.get("run")
        saved = {} if not isinstance(saved, dict) else saved
        stored = OpenAIESConfig.normalized_json(saved.get("config"), identity.get("config"))
        saved = dict(saved, config=stored)
        diff = run_difference(saved, identity)
        if diff:
            raise ckpt.CheckpointError(
                f"checkpoint {step} in {directory} belongs to another run ({'; '.join(diff)})"
            )
        if meta.get("generation") != step:
            raise ckpt.CheckpointDamaged(
                f"checkpoint {step} in {directory} holds generation {meta.get('generation')!r}"
            )
        return arrays, meta

    try:
        got = ckpt.restore_intact(directory, build)
    except ckpt.CheckpointError:
        raise
    except Exception as e:  # orbax on an unreadable directory
        raise ckpt.CheckpointError(f"cannot read the checkpoints in {directory}: {e}") from e
    if got is None:
        if directory.is_dir() and any(directory.iterdir()):
            raise ckpt.CheckpointError(
                f"{directory} holds no complete checkpoint (damaged or partial); move it away "
                "to start the run again"
            )
        return None
    return got[0]


def format1_es_treedef(es: Any) -> str:
    """The structure string of ``es`` (the trials' ``OpenAIESState``) as format-1 checkpoints
    of the release before the L2 step joined the optax chain wrote it: ``opt_state`` was the
    Adam state alone, where it is now ``(EmptyState(), adam_state)``. The leaves (parameters,
    Adam's count, mu and nu, the tell counter) are the same, in the same order, so such a
    checkpoint's leaves restore into the current structure unchanged."""
    empty, adam_state = es.opt_state
    if not isinstance(empty, optax.EmptyState):
        raise TypeError(f"unexpected optimizer state structure {type(empty).__name__}")
    return str(jax.tree_util.tree_structure(es._replace(opt_state=adam_state)))


def state_from_checkpoint(
    arrays: dict[str, Any], meta: dict[str, Any], template: ESRunState
) -> ESRunState:
    """Rebuild the run state; ``template`` (``OpenAIES.init`` of the same run) gives the
    settings, shapes and structure."""
    k_trials, d = template.best_params.shape
    obs_dim = None if template.stats[0] is None else template.stats[0].sum.shape[0]
    normalize = template.config.normalize
    try:
        leaves, treedef = jax.tree_util.tree_flatten(template.es)
        known = (str(treedef), format1_es_treedef(template.es))
        if meta["es_treedef"] not in known or len(arrays["es"]) != len(leaves):
            raise ckpt.CheckpointError(
                f"the checkpoint's ES state has structure {meta['es_treedef']}, this run {treedef}"
            )
        restored = []
        for i, ref in enumerate(leaves):
            a = np.asarray(arrays["es"][f"leaf{i:03d}"])
            if a.shape != ref.shape or a.dtype != ref.dtype:
                raise ckpt.CheckpointError(
                    f"ES state leaf {i} is {a.dtype}{a.shape} in the checkpoint, this run "
                    f"needs {ref.dtype}{ref.shape}"
                )
            restored.append(jnp.asarray(a))
        keys = np.asarray(arrays["keys"])
        if keys.shape != template.keys.shape or keys.dtype != template.keys.dtype:
            raise ckpt.CheckpointError(f"JAX keys of shape {keys.shape} in the checkpoint")
        vectors = {
            "env_steps_total": (np.int64, (k_trials,)),
            "active": (np.int8, (k_trials,)),
            "best_fitness": (np.float64, (k_trials,)),
            "best_generation": (np.int64, (k_trials,)),
            "best_params": (np.float32, (k_trials, d)),
        }
        v = {}
        for name, (dt, shape) in vectors.items():
            v[name] = np.asarray(arrays[name]).astype(dt)
            if v[name].shape != shape:
                raise ckpt.CheckpointError(
                    f"{name} has shape {v[name].shape} in the checkpoint, expected {shape}"
                )
        if normalize:
            stats = _stats_from(arrays["stat"], k_trials, obs_dim)
            best_stats = _stats_from(arrays["best_stat"], k_trials, obs_dim)
        else:
            stats, best_stats = [None] * k_trials, [None] * k_trials
        rngs = [ckpt.rng_from_json(r) for r in meta["rngs"]]
        if len(rngs) != k_trials:
            raise ckpt.CheckpointError(
                f"{len(rngs)} generators in the checkpoint, {k_trials} trials"
            )
        rows = [{k: (math.nan if x is None else x) for k, x in r.items()} for r in meta["history"]]
        generation = int(meta["generation"])
    except ckpt.CheckpointError:
        raise
    except KeyError as e:
        raise ckpt.CheckpointDamaged(f"the checkpoint is incomplete: missing {e}") from None
    except (TypeError, ValueError) as e:
        raise ckpt.CheckpointDamaged(f"the checkpoint is inconsistent: {e}") from None
    return dataclasses.replace(
        template,
        es=jax.tree_util.tree_unflatten(treedef, restored),
        keys=jnp.asarray(keys),
        rngs=rngs,
        stats=stats,
        generation=generation,
        env_steps_total=v["env_steps_total"],
        active=v["active"].astype(bool),
        best_fit=v["best_fitness"],
        best_gen=v["best_generation"],
        best_params=v["best_params"],
        best_stats=best_stats,
        rows=rows,
    )


def run_status(
    run_dir: str | Path,
    config: OpenAIESConfig,
    trials: int,
    seed: int,
    env_step_budget: int | None = None,
) -> str:
    """Whether an OpenAI-ES run directory is new, partial or complete for these settings.

    Mirrors ``experiment.run_status``. A partial run is resumable: ``run_openai_es(...,
    resume=True)`` continues it from its latest checkpoint (:func:`latest_checkpoint`), or
    starts it again when it has none (a run interrupted before its first checkpoint, or
    written by a version without checkpoints).

    Args:
      run_dir: the run directory.
      config: the requested settings.
      trials: the requested number of trials.
      seed: the requested seed.
      env_step_budget: the requested budget (None: ``config.generations`` generations).

    Returns:
      ``"new"`` (no ``config.json``, or no completed generation: the directory of a run that
      failed before its first one, which the new run replaces), ``"partial"`` or
      ``"complete"`` (every trial has all generations, or with a budget, reached it; and, in
      a run with checkpoints, its ``final_center`` files are written).

    Raises:
      ValueError: if the directory holds a run of other settings, trials, seed or budget
        that completed a generation.
    """
    from mbeann_jax.formats.files import holds_no_generation
    from mbeann_jax.formats.history_io import load_config, read_history

    path = Path(run_dir)
    if holds_no_generation(path):
        return "new"
    saved = load_config(path)
    if not saved:
        return "new"
    identity = run_identity(config.resolved(), trials, seed, env_step_budget)
    budget = identity["env_step_budget"]
    stored = type(config).normalized_json(saved.get("config"), config.to_json())
    saved = dict(saved, config=stored)
    check_same_run(path, saved, identity)
    if not (path / "history.csv").exists():
        return "partial"
    h = read_history(path / "history.csv")
    for k in range(int(trials)):
        mine = h["trial"] == k
        if budget is None:
            if not set(range(config.generations)) <= set(h["generation"][mine].tolist()):
                return "partial"
        elif not mine.any() or h["env_steps_total"][mine].max() < budget:
            return "partial"
    finals = [path / "champions" / f"trial{k:02d}_final_center.json" for k in range(int(trials))]
    if not all(p.exists() for p in finals) and (path / "checkpoints").is_dir():
        # Stopped after the last rows, before the final files: the last checkpoint has them.
        if latest_checkpoint(path) is not None:
            return "partial"
    return "complete"


def env_steps_of_run(run_dir: str | Path, reduce: str = "mean") -> int:
    """The env-step cost of a finished run (e.g. an MBEANN run) from its ``history.csv``.

    Args:
      run_dir: a run directory (``env_steps`` is per generation and trial, as ``evolution``
        and :func:`run_openai_es` write it).
      reduce: how to combine the trials' total env steps (the sum of their ``env_steps``):
        ``"mean"``, ``"max"`` or ``"min"``.

    Returns:
      The budget, to pass as ``env_step_budget``.
    """
    from mbeann_jax.formats.history_io import read_history

    reducers = {"mean": np.mean, "max": np.max, "min": np.min}
    if reduce not in reducers:
        raise ValueError(f"reduce must be one of {sorted(reducers)}, got {reduce!r}")
    hist = read_history(Path(run_dir) / "history.csv")
    if "env_steps" not in hist:
        raise ValueError(f"{run_dir}/history.csv has no env_steps column")
    finals = [hist["env_steps"][hist["trial"] == k].sum() for k in np.unique(hist["trial"])]
    return int(round(float(reducers[reduce](finals))))
