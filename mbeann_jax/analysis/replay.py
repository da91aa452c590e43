"""Replay saved champions: in the real Gymnasium environment (CPU MuJoCo) and in MJX.

:func:`gymnasium_returns` runs a champion in ``gymnasium.make(task)`` with the float64 host
network, :func:`mjx_returns` in the run's own evaluator; :func:`replay_best_champion` and
:func:`replay_trial_champions` replay the champions of pooled runs, as ``report`` does.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from mbeann_jax.bridge.phenotype import HostNetwork, network_inputs, outputs_to_actions, transform
from mbeann_jax.evaluation.interface import EvalBatch, get_evaluator
from mbeann_jax.formats.champion import (  # load_champion re-exported: the one reader
    DEFAULT_OBS_CLIP,
    load_champion,
)
from mbeann_jax.formats.files import NoChampionError
from mbeann_jax.formats.history_io import RunData, read_history
from mbeann_jax.problems import task_kind
from mbeann_jax.settings.config import Config


def load_best_champion(
    run_dir: str | os.PathLike[str] | Sequence[str | os.PathLike[str]], trial: int | None = None
) -> dict[str, Any]:
    """The best-ever champion of a run (of one trial, or the fittest over all trials).

    Args:
        run_dir: the run directory, or several (the pooled runs of one algorithm, as
            ``report`` pools them): the fittest over all of them; a directory without a
            champion file yet is passed over.
        trial: a trial index (of each run: pooled runs number their trials from 0 each), or
            None for the best over trials.

    Returns:
        The champion dict (with ``"path"`` added). Of equally fit champions, the first (in
        the order of ``run_dir``, then of trials) wins.

    Raises:
        ValueError: when none of the directories has a best-champion file (for ``trial``).
    """
    run_dirs = [run_dir] if isinstance(run_dir, (str, os.PathLike)) else list(run_dir)
    paths = []
    for directory in run_dirs:
        champions = Path(directory) / "champions"
        if trial is not None:
            paths.append(champions / f"trial{trial:02d}_best.json")
        else:
            paths.extend(sorted(champions.glob("trial*_best.json")))
    paths = [p for p in paths if p.is_file()]
    if not paths:
        where = ", ".join(str(Path(d) / "champions") for d in run_dirs) or "no run directory"
        why = [w for w in (_no_finite_fitness(d, trial) for d in run_dirs) if w]
        raise NoChampionError(f"no best-champion file in {where}" + "".join(why))
    best = None
    for p in paths:
        c = load_champion(p)
        c["path"] = str(p)
        f = -math.inf if c.get("fitness") is None else float(c["fitness"])
        if best is None or f > best[0]:
            best = (f, c)
    return best[1]


def _no_finite_fitness(run_dir: str | os.PathLike[str], trial: int | None) -> str:
    """Why a run directory has no best champion, when its history says: no finite fitness.

    A trial's best-champion file is written at its first finite fitness; a non-finite one
    (NaN or infinite) counts as ``-inf`` and never becomes a champion. Returns ``""`` when
    the history has a finite fitness for ``trial`` (None: any trial), or cannot be read.
    """
    try:
        h = read_history(Path(run_dir) / "history.csv")
    except (OSError, ValueError):
        return ""
    rows = np.ones(h["trial"].shape, bool) if trial is None else h["trial"] == trial
    if not rows.any() or np.isfinite(h["best"][rows]).any():
        return ""
    who = f"no trial of {run_dir}" if trial is None else f"trial {trial} of {run_dir} never"
    n = int(np.nansum(h["n_diverged"][rows])) if "n_diverged" in h else None
    count = f" ({n:,} episodes)" if n is not None else ""
    generations = int(h["generation"][rows].max()) + 1
    return (
        f": {who} had a finite fitness in its {generations} generation(s), so there "
        f"is no champion to replay: every evaluation was NaN or infinite{count}, which counts "
        "as -inf"
    )


def _inputs(obs: np.ndarray, champion: dict[str, Any]) -> np.ndarray:
    norm = champion.get("normalizer")
    obs = np.asarray(obs, np.float64)
    if norm is None:
        return obs
    clip = champion.get("obs_clip") or DEFAULT_OBS_CLIP  # load_champion always sets it
    return network_inputs(obs, np.asarray(norm["mean"]), np.asarray(norm["std"]), clip)


def gymnasium_returns(
    champion: dict[str, Any],
    episodes: int = 10,
    max_steps: int = 1000,
    seed: int = 0,
    env_options: dict[str, Any] | None = None,
) -> np.ndarray:
    """Returns of a champion in ``gymnasium.make(task)`` (float64 host network).

    Args:
        champion: a champion dict (:func:`load_champion`).
        episodes: number of episodes; episode i resets with ``seed + i``.
        max_steps: time limit.
        seed: first reset seed.
        env_options: Gymnasium keyword options of the task (a run's ``env_options``, e.g.
            ``reset_noise_scale``); default the task's own.

    Returns:
        (episodes,) returns.
    """
    import gymnasium  # an optional dependency (the gymnasium extra), slow to import

    from mbeann_jax.envs.quiet import mujoco_log_off, mujoco_warnings_to_log  # with gymnasium

    with mujoco_warnings_to_log(champion["task"]):  # HalfCheetah's settotalmass warning
        env = gymnasium.make(
            champion["task"], max_episode_steps=int(max_steps), **dict(env_options or {})
        )
    net = HostNetwork(transform([champion["genome"]]))
    out = np.zeros(episodes)
    try:
        with mujoco_log_off():  # a diverging episode's MuJoCo warnings
            for i in range(episodes):
                obs, _ = env.reset(seed=seed + i)
                values = net.initial_values()
                total = 0.0
                for _ in range(int(max_steps)):
                    values, y = net.step(values, _inputs(obs, champion)[None])
                    action = outputs_to_actions(y[0])
                    obs, reward, terminated, truncated, _ = env.step(action)
                    total += float(reward)
                    if terminated or truncated:
                        break
                out[i] = total
    finally:
        env.close()
    return out


def mjx_returns(
    champion: dict[str, Any],
    config: Config,
    episodes: int = 10,
    max_steps: int | None = None,
    seed: int = 0,
    evaluator: Any | None = None,
    batch: int | None = None,
    capacity: int | None = None,
) -> np.ndarray:
    """Returns of a champion in the run's evaluator (MJX; a fitness problem's function), one
    batch of ``episodes``.

    If the evaluator already compiled a program with at least ``episodes`` episodes and a
    large enough capacity (for example the run's own batch), the batch is padded with copies
    of the champion to reuse it instead of compiling a new one.

    Args:
        champion: a champion dict.
        config: the run's configuration (task, env options, normalization).
        episodes: number of episodes; episode i uses reset seed ``seed + i``.
        max_steps: time limit (default ``config.episode_steps``).
        seed: first reset seed.
        evaluator: an evaluator to reuse (default: the cached one of the config).
        batch: run this many episodes (at least ``episodes``; the extra ones are copies whose
            results are dropped), e.g. the run's own batch so that a persistent compilation
            cache can serve the program.
        capacity: node capacity of the compiled network (default: its bucket).

    Returns:
        (episodes,) returns (NaN for diverged episodes).
    """
    backend = "function" if task_kind(config.task) == "fitness" else "mjx"
    ev = get_evaluator(config.eval_spec(backend=backend)) if evaluator is None else evaluator
    genome = champion["genome"]
    shapes = getattr(ev, "compiled_shapes", lambda: [])()
    fitting = [(b, n) for n, b in shapes if b >= episodes and n >= genome.n_nodes]
    if fitting and batch is None and capacity is None:
        batch, capacity = min(fitting)  # reuse a compiled program: pad with copies
    batch = episodes if batch is None else max(int(batch), episodes)
    pop = transform([genome] * batch, capacity=capacity)
    d = ev.observation_size
    norm = champion.get("normalizer")
    if norm is None or not config.normalize:
        mean, std = np.zeros(d), np.ones(d)
    else:
        mean, std = np.asarray(norm["mean"]), np.asarray(norm["std"])
    res = ev.evaluate(
        EvalBatch(
            pop,
            np.broadcast_to(mean.astype(np.float32), (batch, d)),
            np.broadcast_to(std.astype(np.float32), (batch, d)),
            (seed + np.arange(batch)).astype(np.uint32),
            np.zeros(batch, bool),
        ),
        int(config.episode_steps if max_steps is None else max_steps),
    )
    return np.where(res.diverged, np.nan, res.returns)[:episodes]


# ---------------------------------------------------------------------- pooled runs


def _replay_champion(
    run: RunData, champion: dict[str, Any], episodes: int, seed: int
) -> dict[str, Any]:
    """Play ``champion`` (of ``run``) in ``gymnasium.make`` at the run's episode length and
    Gymnasium options; the record that the report's replay tables and JSON hold."""
    returns = gymnasium_returns(
        champion,
        episodes,
        max_steps=int(run.setting("episode_steps", 1000)),
        seed=seed,
        env_options=run.setting("env_options", {}),
    )
    fitness = champion.get("fitness")
    return {
        "run": str(run.path),
        "trial": int(champion["trial"]),
        "generation": int(champion["generation"]),
        "fitness": None if fitness is None else float(fitness),
        "gym_mean": float(np.mean(returns)),
        "gym_std": float(np.std(returns)),
        "returns": returns.tolist(),
    }


def replay_best_champion(
    runs: Sequence[RunData], episodes: int, seed: int = 0
) -> dict[str, Any] | None:
    """Replay the fittest best-ever champion of some runs in ``gymnasium.make``.

    Args:
        runs: the pooled runs of one algorithm on one task.
        episodes: episodes to play; episode i resets with ``seed + i``.
        seed: first reset seed.

    Returns:
        ``{"run", "trial", "generation", "fitness", "gym_mean", "gym_std", "returns"}``, or
        None when no run has a champion file yet.
    """
    try:
        champion = load_best_champion([run.path for run in runs])
    except NoChampionError:  # no run has a champion file yet (a damaged one is an error)
        return None
    champions_dir = Path(champion["path"]).resolve().parent
    run = next(r for r in runs if (Path(r.path) / "champions").resolve() == champions_dir)
    return _replay_champion(run, champion, episodes, seed)


def replay_trial_champions(
    runs: Sequence[RunData], episodes: int, seed: int = 0, progress: str | None = None
) -> list[dict[str, Any]]:
    """Replay the best-ever champion of every trial of some runs in ``gymnasium.make``.

    A champion is chosen on one episode, so the fittest of a long run is increasingly a lucky
    reset (``docs/results.md``). The mean return of each trial's champion over ``episodes``
    resets is the robust counterpart of its fitness, one value per trial.

    Args:
        runs: the pooled runs of one algorithm on one task.
        episodes: episodes per champion; episode i resets with ``seed + i``.
        seed: first reset seed.
        progress: a label for a progress bar (on stderr), or None for none.

    Returns:
        One ``{"run", "trial", "generation", "fitness", "gym_mean", "gym_std", "returns"}`` per
        trial that has a best-champion file, in run order, then trial order.
    """
    jobs = [(run, trial) for run in runs for trial in run.trials.tolist()]  # sorted, distinct
    out: list[dict[str, Any]] = []
    for run, trial in tqdm(jobs, desc=progress, unit="champion", disable=progress is None):
        try:
            champion = load_best_champion(run.path, trial=trial)
        except NoChampionError:  # no champion file yet (a damaged one is an error)
            continue
        out.append(_replay_champion(run, champion, episodes, seed))
    return out
