"""The checkpoint of an MBEANN run's state: :class:`~mbeann_jax.algorithms.mbeann.MBEANNState`
<-> orbax items (genomes packed as flat arrays, normalizer sums, generator states;
:mod:`mbeann_jax.formats.checkpoint`). The run's own records (history rows, best-ever) are
the run's (``mbeann_jax.runs.algorithm_run``); :func:`legacy_best` reads them from a
checkpoint of 0.1.0, which kept them in the state.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from mbeann_jax.algorithms.mbeann import MBEANNState, TrialState
from mbeann_jax.formats import checkpoint as ckpt
from mbeann_jax.formats.champion import Champion
from mbeann_jax.genomes.genome import Genome
from mbeann_jax.genomes.normalizer import RunningStat
from mbeann_jax.runs.run_dir import RunSpec


def state_to_checkpoint(state: MBEANNState) -> tuple[dict[str, Any], dict[str, Any]]:
    """Split a run state into orbax items: ``(arrays, meta)``."""
    arrays: dict[str, Any] = {}
    trials_meta = []
    for ts in state.trials:
        arrays[f"trial{ts.trial:02d}"] = {
            "population": ckpt.pack_genomes(ts.population),
            "stat_sum": ts.stat.sum,
            "stat_sumsq": ts.stat.sumsq,
            "stat_count": np.asarray(ts.stat.count, np.float64),
            "fitness": np.asarray(ts.fitness, np.float64),
        }
        trials_meta.append(
            {"trial": ts.trial, "seed": ts.seed, "rng": ckpt.rng_state_to_json(ts.rng)}
        )
    meta = {
        "config": state.config.to_json(),
        "seed": state.seed,
        "n_trials": len(state.trials),
        "generation": state.generation,
        "trials": trials_meta,
    }
    return arrays, meta


def _check_run(meta: dict[str, Any], spec: RunSpec, free: tuple[str, ...]) -> None:
    """Refuse a checkpoint of another configuration, trial count or seed."""
    config = spec.config
    mine = config.to_json()
    saved = type(config).normalized_json(meta.get("config"), mine)
    if isinstance(saved, dict):
        saved = {**saved, **{k: mine[k] for k in free if k in saved}}
    if saved != mine:
        if isinstance(saved, dict):
            diff = sorted(k for k in set(saved) | set(mine) if saved.get(k) != mine.get(k))
            detail = ", ".join(f"{k}: {saved.get(k)!r} vs {mine.get(k)!r}" for k in diff)
        else:
            detail = "no configuration stored"
        raise ckpt.CheckpointError(
            f"the checkpoint belongs to another configuration (checkpoint vs this run: {detail})"
        )
    if meta.get("n_trials") != spec.trials or meta.get("seed") != spec.seed:
        raise ckpt.CheckpointError(
            f"the checkpoint has {meta.get('n_trials')} trials with seed {meta.get('seed')}, "
            f"this run has {spec.trials} trials with seed {spec.seed}"
        )


def _trial_state(tm: dict[str, Any], arrays: dict[str, Any], population: int) -> TrialState:
    k = int(tm["trial"])
    a = arrays[f"trial{k:02d}"]
    genomes = ckpt.unpack_genomes(a["population"])
    if len(genomes) != population:
        raise ckpt.CheckpointDamaged(
            f"trial {k} holds {len(genomes)} genomes, the config says {population}"
        )
    stat = RunningStat(
        np.asarray(a["stat_sum"], np.float64),
        np.asarray(a["stat_sumsq"], np.float64),
        float(np.asarray(a["stat_count"])),
    )
    fitness = np.asarray(a["fitness"], np.float64)
    return TrialState(k, int(tm["seed"]), ckpt.rng_from_json(tm["rng"]), genomes, stat, fitness)


def state_from_checkpoint(
    arrays: dict[str, Any],
    meta: dict[str, Any],
    spec: RunSpec,
    init: Callable[[], MBEANNState] | None = None,
    *,
    free: tuple[str, ...] = (),
) -> MBEANNState:
    """Rebuild a run state, checking that it belongs to the run ``spec``.

    Args:
        arrays: restored arrays.
        meta: restored metadata.
        spec: the run being resumed (the state gets its configuration).
        init: unused (the state is rebuilt from the checkpoint alone).
        free: settings that may differ from the checkpoint's (``("generations",)``: a run
            extended or shortened by ``resume(out, generations=N)``).

    Raises:
        CheckpointError: when the checkpoint is another run's (configuration, trials, seed).
        CheckpointDamaged: when it is incomplete or inconsistent.
    """
    _check_run(meta, spec, free)
    try:
        trials = [_trial_state(tm, arrays, spec.config.population) for tm in meta["trials"]]
        generation = int(meta["generation"])
        rows = len(meta["history"])
    except ckpt.CheckpointError:
        raise
    except KeyError as e:
        raise ckpt.CheckpointDamaged(f"the checkpoint is incomplete: missing {e}") from None
    except (TypeError, ValueError, OverflowError) as e:
        raise ckpt.CheckpointDamaged(f"the checkpoint is inconsistent: {e}") from None
    if [ts.trial for ts in trials] != list(range(spec.trials)):
        raise ckpt.CheckpointDamaged(
            f"the checkpoint holds trials {[ts.trial for ts in trials]}, expected "
            f"0..{spec.trials - 1}"
        )
    if rows != generation * spec.trials:
        raise ckpt.CheckpointDamaged(
            f"the checkpoint is of generation {generation} but holds {rows} history "
            f"rows, expected {generation * spec.trials}"
        )
    return MBEANNState(spec.config, spec.seed, generation, trials)


def legacy_best(
    arrays: dict[str, Any], meta: dict[str, Any], state: MBEANNState
) -> list[Champion | None]:
    """The best-ever records of a checkpoint that kept them in each trial's metadata (0.1.0)."""
    out: list[Champion | None] = []
    for tm in meta["trials"]:
        if tm.get("best_genome") is None:
            out.append(None)
            continue
        fitness = tm["best_fitness"]
        out.append(
            Champion(
                int(tm["trial"]),
                int(tm["best_generation"]),
                -math.inf if fitness is None else float(fitness),
                Genome.from_json(tm["best_genome"]),
                tm["best_normalizer"],
            )
        )
    return out


def record(state: MBEANNState) -> dict[str, Any]:
    """The algorithm's own entries of ``config.json`` (none for MBEANN)."""
    return {}


def final_champions(state: MBEANNState) -> list[tuple[str, Champion]]:
    """Files written when the run ends, besides the generation's (none for MBEANN)."""
    return []
