"""The files of an MBEANN run: ``config.json``, ``history.csv``, champions, checkpoints.

What :mod:`mbeann_jax.runs.evolution` writes and reads back: the run directory (the
configuration, the history rows, every generation's and the best-ever champions) and the
checkpoint of the whole :class:`~mbeann_jax.algorithms.mbeann.MBEANNState` (genomes packed as
flat arrays, normalizer sums, generator states, best-ever records, history rows;
:mod:`mbeann_jax.formats.checkpoint`).
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import sys
from pathlib import Path
from typing import Any

import numpy as np

from mbeann_jax.algorithms.mbeann import Champion, History, MBEANNState, TrialState, append_csv
from mbeann_jax.envs import TaskImportError, env_options_problem
from mbeann_jax.formats import checkpoint as ckpt
from mbeann_jax.formats.files import OPENAI_ES_FORMAT, FileError, run_record
from mbeann_jax.genomes.genome import Genome
from mbeann_jax.genomes.normalizer import RunningStat
from mbeann_jax.problems import register_recorded, task_record
from mbeann_jax.settings.config import Config

# ---------------------------------------------------------------------- run directory


def _versions() -> dict[str, str]:
    """The versions of the run's libraries; the installed ones, read without importing them
    (importing brax would import mujoco-mjx, slow, and noisy without Warp)."""
    from importlib import metadata

    import jax

    from mbeann_jax import __version__

    out = {"mbeann_jax": __version__, "jax": jax.__version__, "numpy": np.__version__}
    for mod, dist in (
        ("mujoco", "mujoco"),
        ("brax", "brax"),
        ("orbax.checkpoint", "orbax-checkpoint"),
    ):
        try:
            out[mod] = metadata.version(dist)
        except metadata.PackageNotFoundError:  # pragma: no cover
            pass
    out["python"] = sys.version.split()[0]
    return out


def _write_json(path: Path, data: Any) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    with open(tmp, "w") as f:
        json.dump(data, f, indent=1, allow_nan=False)
    os.replace(tmp, path)


def _finite_or_none(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def champion_json(
    config: Config,
    trial: int,
    generation: int,
    fitness: float,
    genome: Genome,
    normalizer: dict[str, Any] | None,
) -> dict[str, Any]:
    """A champion file's content (format in ``docs/architecture.md``).

    Args:
        config: the configuration.
        trial: trial index.
        generation: generation of the individual.
        fitness: its fitness (None in the file if not finite).
        genome: the genome.
        normalizer: the normalizer it was evaluated with (JSON form) or None.

    Returns:
        The JSON dict.
    """
    return {
        "task": config.task,
        "algorithm": config.algorithm,
        "trial": int(trial),
        "generation": int(generation),
        "fitness": _finite_or_none(fitness),
        "genome": genome.to_json(),
        "normalizer": normalizer,
        "obs_clip": config.obs_clip if config.normalize else None,
    }


def read_run_config(run_dir: str | os.PathLike[str]) -> tuple[Config, int, int]:
    """``(Config, trials, seed)`` of an MBEANN-family run directory's ``config.json``.

    Args:
        run_dir: the run directory.

    Returns:
        ``(config, trials, seed)``.

    Raises:
        FileError: as :func:`~mbeann_jax.formats.files.run_record`, and when ``config.json``
            is an OpenAI-ES run's, lacks an entry, or holds an invalid setting (an unknown
            ``env_options`` key included).
        ValueError: when the task's module (a ``module:attr`` task of the user's) cannot be
            imported here; the message names the module and says where it was looked for.
    """
    data = run_record(run_dir)
    path = Path(run_dir) / "config.json"
    if data.get("format") == OPENAI_ES_FORMAT or data.get("algorithm") == "openai-es":
        raise FileError(
            path,
            "is an OpenAI-ES baseline run's (format 'mbeann_jax.openai_es_run'): `evaluate` "
            "and `resume` take MBEANN-family run directories; replay its champion with "
            "`mbeann-jax report <experiment directory> --gymnasium-episodes N`, and continue it "
            "by running its `mbeann-jax experiment` command again",
        )
    missing = [k for k in ("config", "trials", "seed") if k not in data]
    if missing:
        raise FileError(path, f"lacks the entr{'y' if len(missing) == 1 else 'ies'} {missing}")
    try:
        trials, seed = _int(data["trials"], "trials"), _int(data["seed"], "seed")
        if isinstance(data["config"], dict):
            register_recorded(data["config"].get("task"), data)
        config = Config.from_json(data["config"])
    except TaskImportError as e:  # the record is fine; the task's module is not found here
        raise ValueError(
            f"{run_dir} is a run of the task {e.task!r}, which cannot be loaded here: {e.reason}"
        ) from None
    except (ValueError, TypeError, OverflowError) as e:
        raise FileError(path, f"holds an invalid run configuration: {e}") from None
    problem = env_options_problem(config.task, config.env_options)
    if problem:
        raise FileError(path, f"holds an invalid run configuration: {problem}")
    return config, trials, seed


def _int(value: Any, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    return value


_GENERATION_CHAMPION = re.compile(r"trial\d+_gen(\d+)\.json")


class RunDirectory:
    """Writes the run directory's files."""

    def __init__(self, out: str | os.PathLike[str], config: Config, trials: int, seed: int):
        self.path = Path(out)
        self.config = config
        self.champions = self.path / "champions"
        self.checkpoints = self.path / "checkpoints"
        self.history = self.path / "history.csv"
        self.trials, self.seed = trials, seed

    def start(self, history: History) -> None:
        self.champions.mkdir(parents=True, exist_ok=True)
        _write_json(
            self.path / "config.json",
            {
                "format": "mbeann_jax.run",
                "config": self.config.to_json(),
                "trials": self.trials,
                "seed": self.seed,
                **task_record(self.config.task),
                "versions": _versions(),
            },
        )
        history.to_csv(self.history)

    def append(self, rows: list[dict[str, Any]]) -> None:
        append_csv(self.history, rows)

    def champions_of(
        self, champions: list[tuple[Champion, Champion | None]], final: bool = False
    ) -> None:
        """Write a generation's champion files (``mbeann.champions``): per trial its best
        (with ``save_generation_champions``, and always for the ``final`` generation, the
        run's configured last one) and, when it improved, the new best-ever."""
        for gen_best, ever in champions:
            if self.config.save_generation_champions or final:
                name = f"trial{gen_best.trial:02d}_gen{gen_best.generation:04d}.json"
                _write_json(self.champions / name, self._champion(gen_best))
            if ever is not None:
                _write_json(
                    self.champions / f"trial{ever.trial:02d}_best.json", self._champion(ever)
                )

    def clear(self) -> None:
        """Before a new run: remove the champion files and checkpoints a run that completed
        no generation may have left (``start`` then rewrites ``config.json`` and
        ``history.csv``)."""
        if self.checkpoints.exists():
            shutil.rmtree(self.checkpoints)
        if self.champions.is_dir():
            for f in self.champions.iterdir():
                if f.is_file():
                    f.unlink()

    def drop_after(self, state: MBEANNState) -> None:
        """Before a resume from ``state``: delete what the directory holds of generations
        ``state.generation`` and later, which the resumed run writes again: the newer
        checkpoints (all of them when it starts again at generation 0) and the generation
        champion files. (``start`` then rewrites ``history.csv`` from the state's rows.)"""
        g = state.generation
        if g == 0:
            if self.checkpoints.exists():
                shutil.rmtree(self.checkpoints)
        else:
            ckpt.remove_steps_after(self.checkpoints, g)
        if self.champions.is_dir():
            for f in self.champions.iterdir():
                m = _GENERATION_CHAMPION.fullmatch(f.name)
                if m and int(m.group(1)) >= g:
                    f.unlink()

    def restore_champions(self, state: MBEANNState) -> None:
        """Write each trial's best-ever champion file from the state's records (a resume from
        an earlier generation may have a later best on disk), or remove it when the trial has
        none yet."""
        for ts in state.trials:
            path = self.champions / f"trial{ts.trial:02d}_best.json"
            if ts.best_genome is None:
                path.unlink(missing_ok=True)
                continue
            c = Champion(
                ts.trial, ts.best_generation, ts.best_fitness, ts.best_genome, ts.best_normalizer
            )
            _write_json(path, self._champion(c))

    def _champion(self, c: Champion) -> dict[str, Any]:
        return champion_json(self.config, c.trial, c.generation, c.fitness, c.genome, c.normalizer)


# ---------------------------------------------------------------------- checkpoints


def state_to_checkpoint(state: MBEANNState) -> tuple[dict[str, Any], dict[str, Any]]:
    """Split a run state into orbax items: arrays and JSON metadata.

    Args:
        state: the run state.

    Returns:
        ``(arrays, meta)``.
    """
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
            {
                "trial": ts.trial,
                "seed": ts.seed,
                "rng": ckpt.rng_state_to_json(ts.rng),
                "best_fitness": _finite_or_none(ts.best_fitness),
                "best_generation": ts.best_generation,
                "best_genome": None if ts.best_genome is None else ts.best_genome.to_json(),
                "best_normalizer": ts.best_normalizer,
            }
        )
    meta = {
        "config": state.config.to_json(),
        "seed": state.seed,
        "n_trials": len(state.trials),
        "generation": state.generation,
        "trials": trials_meta,
        "history": [_json_row(r) for r in state.history.rows],
    }
    return arrays, meta


def _json_row(r: dict[str, Any]) -> dict[str, Any]:
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in r.items()}


def _row_from_json(r: dict[str, Any]) -> dict[str, Any]:
    return {k: (math.nan if v is None else v) for k, v in r.items()}


def state_from_checkpoint(
    arrays: dict[str, Any],
    meta: dict[str, Any],
    config: Config,
    trials: int,
    seed: int,
    *,
    free: tuple[str, ...] = (),
) -> MBEANNState:
    """Rebuild a run state, checking that it belongs to this configuration.

    Args:
        arrays: restored arrays.
        meta: restored metadata.
        config: the configuration of the run being resumed (the state gets it).
        trials: its number of trials.
        seed: its seed.
        free: settings that may differ from the checkpoint's (``("generations",)``: a run
            extended or shortened by ``resume(out, generations=N)``).

    Returns:
        The run state.

    Raises:
        CheckpointError: when the checkpoint is another run's (configuration, trials, seed).
        CheckpointDamaged: when it is incomplete or inconsistent.
    """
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
    if meta.get("n_trials") != trials or meta.get("seed") != seed:
        raise ckpt.CheckpointError(
            f"the checkpoint has {meta.get('n_trials')} trials with seed {meta.get('seed')}, "
            f"this run has {trials} trials with seed {seed}"
        )
    states = []
    try:
        for tm in meta["trials"]:
            k = int(tm["trial"])
            a = arrays[f"trial{k:02d}"]
            population = ckpt.unpack_genomes(a["population"])
            if len(population) != config.population:
                raise ckpt.CheckpointDamaged(
                    f"trial {k} holds {len(population)} genomes, the config says "
                    f"{config.population}"
                )
            best = tm["best_fitness"]
            states.append(
                TrialState(
                    trial=k,
                    seed=int(tm["seed"]),
                    rng=ckpt.rng_from_json(tm["rng"]),
                    population=population,
                    stat=RunningStat(
                        np.asarray(a["stat_sum"], np.float64),
                        np.asarray(a["stat_sumsq"], np.float64),
                        float(np.asarray(a["stat_count"])),
                    ),
                    fitness=np.asarray(a["fitness"], np.float64),
                    best_fitness=-math.inf if best is None else float(best),
                    best_generation=int(tm["best_generation"]),
                    best_genome=None
                    if tm["best_genome"] is None
                    else Genome.from_json(tm["best_genome"]),
                    best_normalizer=tm["best_normalizer"],
                )
            )
        history = History([_row_from_json(r) for r in meta["history"]])
        generation = int(meta["generation"])
    except ckpt.CheckpointError:
        raise
    except KeyError as e:
        raise ckpt.CheckpointDamaged(f"the checkpoint is incomplete: missing {e}") from None
    except (TypeError, ValueError, OverflowError) as e:
        raise ckpt.CheckpointDamaged(f"the checkpoint is inconsistent: {e}") from None
    if [ts.trial for ts in states] != list(range(trials)):
        raise ckpt.CheckpointDamaged(
            f"the checkpoint holds trials {[ts.trial for ts in states]}, expected 0..{trials - 1}"
        )
    if len(history) != generation * trials:
        raise ckpt.CheckpointDamaged(
            f"the checkpoint is of generation {generation} but holds {len(history)} history "
            f"rows, expected {generation * trials}"
        )
    return MBEANNState(config, seed, generation, states, history)
