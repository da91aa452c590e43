"""The checkpoint of an OpenAI-ES run's state: :class:`~mbeann_jax.algorithms.openai_es.ESRunState`
<-> orbax items (ES parameters, Adam state, JAX keys, numpy generator states, normalizer sums,
generation, per-trial env steps and budget flags; :mod:`mbeann_jax.formats.checkpoint`). The
run's own records (history rows, best-ever) are the run's; :func:`legacy_best` reads them from
a checkpoint of 0.1.0, which kept them in the state.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax

from mbeann_jax.algorithms.fixed_topology import params_to_genome
from mbeann_jax.algorithms.openai_es import ESRunState, final_centers
from mbeann_jax.formats import checkpoint as ckpt
from mbeann_jax.formats.champion import Champion
from mbeann_jax.formats.history_io import run_difference
from mbeann_jax.genomes.normalizer import RunningStat
from mbeann_jax.runs.run_dir import RunSpec

CHECKPOINT_KIND = "mbeann_jax.openai_es_state"
"""``meta["kind"]`` of an OpenAI-ES checkpoint (``meta["format"]`` is ``checkpoint.FORMAT``)."""


def _identity(state: ESRunState) -> dict[str, Any]:
    return RunSpec(state.config, state.trials, state.seed, state.env_step_budget).identity()


def _stat_arrays(stats: list[Any]) -> dict[str, np.ndarray]:
    return {
        "sum": np.stack([st.sum for st in stats]).astype(np.float64),
        "sumsq": np.stack([st.sumsq for st in stats]).astype(np.float64),
        "count": np.array([st.count for st in stats], np.float64),
    }


def _stats_from(a: dict[str, Any], k_trials: int, obs_dim: int) -> list[Any]:
    s, sq, c = (np.asarray(a[n], np.float64) for n in ("sum", "sumsq", "count"))
    if s.shape != (k_trials, obs_dim) or sq.shape != s.shape or c.shape != (k_trials,):
        raise ckpt.CheckpointError(
            f"normalizer statistics of shapes {s.shape}, {sq.shape}, {c.shape} in the "
            f"checkpoint, expected ({k_trials}, {obs_dim})"
        )
    return [RunningStat(s[k].copy(), sq[k].copy(), float(c[k])) for k in range(k_trials)]


def state_to_checkpoint(state: ESRunState) -> tuple[dict[str, Any], dict[str, Any]]:
    """Split the run state into orbax items: ``(arrays, meta)``."""
    leaves, treedef = jax.tree_util.tree_flatten(state.es)
    arrays: dict[str, Any] = {
        "es": {f"leaf{i:03d}": np.asarray(x) for i, x in enumerate(leaves)},
        "keys": np.asarray(state.keys),
        "env_steps_total": np.asarray(state.env_steps_total, np.int64),
        "active": np.asarray(state.active, np.int8),
    }
    if state.stats[0] is not None:
        arrays["stat"] = _stat_arrays(state.stats)
    meta = {
        "kind": CHECKPOINT_KIND,
        "run": _identity(state),
        "generation": int(state.generation),
        "es_treedef": str(treedef),
        "rngs": [ckpt.rng_state_to_json(r) for r in state.rngs],
    }
    return arrays, meta


def _check_run(meta: dict[str, Any], template: ESRunState, free: tuple[str, ...]) -> None:
    """Refuse a checkpoint that is no OpenAI-ES one, or another run's."""
    if meta.get("kind") != CHECKPOINT_KIND:
        raise ckpt.CheckpointDamaged("it is not an OpenAI-ES checkpoint")
    identity = _identity(template)
    saved = meta.get("run")
    saved = {} if not isinstance(saved, dict) else saved
    mine = identity["config"]
    stored = type(template.config).normalized_json(saved.get("config"), mine)
    if isinstance(stored, dict):
        stored = {**stored, **{k: mine[k] for k in free if k in stored}}
    diff = run_difference(dict(saved, config=stored), identity)
    if diff:
        raise ckpt.CheckpointError(f"it belongs to another run ({'; '.join(diff)})")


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


def _es_state(arrays: dict[str, Any], meta: dict[str, Any], template: ESRunState) -> Any:
    """The trials' strategy state, checked against the template's structure."""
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
    return jax.tree_util.tree_unflatten(treedef, restored)


def _vector(arrays: dict[str, Any], name: str, dtype: Any, shape: tuple[int, ...]) -> np.ndarray:
    v = np.asarray(arrays[name]).astype(dtype)
    if v.shape != shape:
        raise ckpt.CheckpointError(
            f"{name} has shape {v.shape} in the checkpoint, expected {shape}"
        )
    return v


def state_from_checkpoint(
    arrays: dict[str, Any],
    meta: dict[str, Any],
    spec: RunSpec,
    init: Callable[[], ESRunState],
    *,
    free: tuple[str, ...] = (),
) -> ESRunState:
    """Rebuild the run state; ``init()`` (``OpenAIES.init`` of the run ``spec``) gives the
    settings, shapes and structure.

    Raises:
        CheckpointError: a checkpoint of another run, or of other shapes.
        CheckpointDamaged: an incomplete or inconsistent one.
    """
    template = init()
    _check_run(meta, template, free)
    k_trials = template.trials
    try:
        es = _es_state(arrays, meta, template)
        keys = np.asarray(arrays["keys"])
        if keys.shape != template.keys.shape or keys.dtype != template.keys.dtype:
            raise ckpt.CheckpointError(f"JAX keys of shape {keys.shape} in the checkpoint")
        env_steps = _vector(arrays, "env_steps_total", np.int64, (k_trials,))
        active = _vector(arrays, "active", np.int8, (k_trials,)).astype(bool)
        stats: list[RunningStat | None] = [None] * k_trials
        if template.config.normalize:
            stats = _stats_from(arrays["stat"], k_trials, template.topology.n_inputs)
        rngs = [ckpt.rng_from_json(r) for r in meta["rngs"]]
        if len(rngs) != k_trials:
            raise ckpt.CheckpointError(
                f"{len(rngs)} generators in the checkpoint, {k_trials} trials"
            )
        generation = int(meta["generation"])
    except ckpt.CheckpointError:
        raise
    except KeyError as e:
        raise ckpt.CheckpointDamaged(f"the checkpoint is incomplete: missing {e}") from None
    except (TypeError, ValueError) as e:
        raise ckpt.CheckpointDamaged(f"the checkpoint is inconsistent: {e}") from None
    return dataclasses.replace(
        template,
        es=es,
        keys=jnp.asarray(keys),
        rngs=rngs,
        stats=stats,
        generation=generation,
        env_steps_total=env_steps,
        active=active,
    )


def legacy_best(
    arrays: dict[str, Any], meta: dict[str, Any], state: ESRunState
) -> list[Champion | None]:
    """The best-ever records of a checkpoint that kept them in the state's arrays (0.1.0)."""
    k_trials, obs_dim = state.trials, state.topology.n_inputs
    fitness = _vector(arrays, "best_fitness", np.float64, (k_trials,))
    generation = _vector(arrays, "best_generation", np.int64, (k_trials,))
    params = _vector(arrays, "best_params", np.float32, (k_trials, state.topology.n_params))
    stats: list[Any] = [None] * k_trials
    if state.config.normalize:
        stats = _stats_from(arrays["best_stat"], k_trials, obs_dim)
    return [
        None
        if generation[k] < 0
        else Champion(
            k,
            int(generation[k]),
            float(fitness[k]),
            params_to_genome(state.topology, params[k]),
            None if stats[k] is None else stats[k].to_json(),
        )
        for k in range(k_trials)
    ]


def record(state: ESRunState) -> dict[str, Any]:
    """The algorithm's own entries of ``config.json``: the fixed network and episodes per
    generation."""
    return {
        "network": state.topology.to_json(),
        "episodes_per_generation": state.config.episodes_per_generation,
    }


def final_champions(state: ESRunState) -> list[tuple[str, Champion]]:
    """The files written when the run ends: every trial's final centre
    (``trial{k:02d}_final_center``)."""
    return [(f"trial{c.trial:02d}_final_center", c) for c in final_centers(state)]
