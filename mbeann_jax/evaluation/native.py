"""The native MuJoCo evaluator (``backend="mujoco"``): Gymnasium's exact float64 physics on a CPU.

:class:`NativeEvaluator` runs the batch's episodes in one ``envs.native.NativeBatchEnv``
(``mujoco.batch``, stepped on ``threads`` threads, bit-identical at any thread count) and the
networks on the host (``phenotype.HostNetwork``, the network that the replay of champions in
Gymnasium runs too, so an episode here equals its replay bit for bit). It steps only the
running episodes, so results never depend on ``threads``, on the spec's ``slots`` (ignored) or
on which other episodes share the batch. :func:`replay_native` re-evaluates one genome.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from mbeann_jax.bridge.phenotype import (
    HostNetwork,
    Population,
    network_inputs,
    outputs_to_actions,
    transform,
)
from mbeann_jax.envs.native import NativeBatchEnv, default_threads
from mbeann_jax.envs.tasks import TASK_NAMES
from mbeann_jax.evaluation.spec import EvalSpec
from mbeann_jax.evaluation.types import EvalBatch, EvalResult

__all__ = ["NativeEvaluator", "replay_native", "supports"]

# Shrink the network to the running episodes once they are at most this share of its rows.
_SHRINK = 0.75


class _RunningNetworks:
    """The host network of a batch, restricted to (a superset of) its running episodes."""

    def __init__(self, population: Population) -> None:
        self._population = population
        self._rows = np.arange(np.shape(population.bias)[0])
        self._net = HostNetwork(population)
        self.values = self._net.initial_values()

    def keep(self, rows: np.ndarray) -> None:
        """Restrict to ``rows`` (global episode ids, a subset of the current ones)."""
        if rows.shape[0] <= _SHRINK * self._rows.shape[0]:
            values = self.values[np.searchsorted(self._rows, rows)]
            self._rows = rows
            self._net = HostNetwork(self._population, rows)
            self.values = values

    def act(self, x: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """Step the networks of ``rows`` (inputs ``x`` in that order) and return actions."""
        local = np.searchsorted(self._rows, rows)
        full = rows.shape[0] == self._rows.shape[0]
        xin = x if full else np.zeros((self._rows.shape[0], x.shape[1]))
        if not full:
            xin[local] = x
        self.values, y = self._net.step(self.values, xin)
        return outputs_to_actions(y if full else y[local])


def supports(task: str) -> bool:
    """Whether the native backend can run a task (the Gymnasium v5 MuJoCo tasks).

    Args:
        task: a task name.

    Returns:
        True for "HalfCheetah-v5", "Hopper-v5" and "Walker2d-v5".
    """
    return task in TASK_NAMES


# MJX-only environment options, meaningless here: native MuJoCo is float64, the evaluator owns
# the episode length.
_IGNORED_OPTIONS = ("precision", "max_episode_steps")


class NativeEvaluator:
    """Evaluates compiled populations on native MuJoCo (float64, Gymnasium's exact physics).

    An :class:`~mbeann_jax.evaluation.types.Evaluator` (``backend = "mujoco"``).

    Args:
        spec: an :class:`~mbeann_jax.evaluation.spec.EvalSpec` (its task, ``env_options``:
            Gymnasium's keyword arguments of the task plus ``solver_iterations`` /
            ``ls_iterations``, whose absence keeps Gymnasium's 100 and 50, the exact task; the
            MJX-only "precision" and "max_episode_steps" are ignored; ``obs_clip`` and
            ``threads``), or a task name
            for a spec of Gymnasium's defaults built from the keyword arguments.
        threads: native physics threads (overrides the spec's); None for every core.
        obs_clip: input clip bound when ``spec`` is a task name (5 in OpenAI-ES); None for none.
        **task_options: Gymnasium's keyword arguments of the task, when ``spec`` is a task name.

    Attributes:
        spec: the evaluation spec (built from the task name when one is given).
        task: the task name.
        backend: ``"mujoco"``.
        observation_size: the observation length.
        action_size: the action length.
        threads: the physics threads in use.
        obs_clip: the default input clip (None: none).
        n_compiles: programs compiled so far (always 0: nothing here compiles).

    Example:
        >>> ev = NativeEvaluator("HalfCheetah-v5", threads=1)            # doctest: +SKIP
        >>> res = ev.evaluate(EvalBatch.of(pop, seeds, (mean, std)), 1000)  # doctest: +SKIP
    """

    backend = "mujoco"

    def __init__(
        self,
        spec: EvalSpec | str,
        *,
        threads: int | None = None,
        obs_clip: float | None = 5.0,
        **task_options: Any,
    ) -> None:
        if isinstance(spec, str):
            spec = EvalSpec(spec, env_options=dict(task_options), obs_clip=obs_clip)
        elif task_options:
            raise ValueError("task options go into the EvalSpec's env_options")
        if not isinstance(spec, EvalSpec):
            raise ValueError(f"NativeEvaluator takes an EvalSpec or a task name, got {spec!r}")
        task = spec.task
        if not supports(task):
            raise ValueError(
                f"the mujoco backend runs only {', '.join(TASK_NAMES)}, not {task!r}; "
                "use backend='mjx'"
            )
        options = dict(spec.env_options)
        for key in _IGNORED_OPTIONS:
            options.pop(key, None)
        if threads is None:
            threads = spec.threads
        self.spec = spec
        self.task = task
        self.threads = default_threads() if threads is None else int(threads)
        if self.threads < 1:
            raise ValueError(f"threads must be >= 1 (or None for all cores), got {threads}")
        self.obs_clip = None if spec.obs_clip is None else float(spec.obs_clip)
        self.task_options = options
        self.n_compiles = 0
        self._env: NativeBatchEnv | None = None
        probe = NativeBatchEnv(task, 1, threads=1, **self.task_options)
        self.observation_size = probe.observation_size
        self.action_size = probe.action_size

    def env(self, nsim: int) -> NativeBatchEnv:
        """The batch environment for ``nsim`` episodes (rebuilt only when the size changes).

        Args:
            nsim: number of simulations.

        Returns:
            The environment.
        """
        if self._env is None or self._env.nsim != nsim:
            self._env = NativeBatchEnv(self.task, nsim, threads=self.threads, **self.task_options)
        return self._env

    def evaluate(self, batch: EvalBatch, max_steps: int) -> EvalResult:
        """Run one episode per network (the :class:`~mbeann_jax.evaluation.types.Evaluator`
        contract): episode b starts from the state of
        ``gymnasium.make(task).reset(seed=batch.reset_seeds[b])``.

        Args:
            batch: the episodes (numpy or JAX arrays; computed in float64).
            max_steps: episode length limit (truncation), >= 1.

        Returns:
            A :class:`~mbeann_jax.evaluation.types.EvalResult`.
        """
        _, clip = batch.validate(self, max_steps, np.float64)
        population = batch.population
        b, d = len(batch), self.observation_size
        mean = np.asarray(batch.norm_mean, np.float64)
        std = np.asarray(batch.norm_std, np.float64)
        seeds = np.asarray(batch.reset_seeds)
        record = np.asarray(batch.record_mask, dtype=bool)
        start = time.perf_counter()
        env = self.env(b)
        net = _RunningNetworks(population)
        returns = np.zeros(b)
        lengths = np.zeros(b, np.int64)
        diverged = np.zeros(b, bool)
        obs_sum = np.zeros((b, d))
        obs_sumsq = np.zeros((b, d))
        obs_count = np.zeros(b)

        rows = np.arange(b)
        obs = env.reset(seeds)
        for _ in range(int(max_steps)):
            rec = record[rows]
            if rec.any():
                recorded, seen = rows[rec], obs[rec]
                obs_sum[recorded] += seen
                obs_sumsq[recorded] += np.square(seen)
                obs_count[recorded] += 1.0
            x = network_inputs(obs, mean[rows], std[rows], clip[rows, None])
            action = net.act(x, rows)
            out = env.step(action, ids=None if rows.shape[0] == b else rows)
            reward = np.where(out.diverged, 0.0, out.reward["reward"])
            returns[rows] += reward
            lengths[rows] += 1
            done = out.terminated | out.diverged
            if done.any():
                diverged[rows[out.diverged]] = True
                running = ~done
                rows, obs = rows[running], out.obs[running]
                if rows.shape[0] == 0:
                    break
                net.keep(rows)
            else:
                obs = out.obs
        return EvalResult(
            returns=returns,
            lengths=lengths,
            diverged=diverged,
            obs_sum=obs_sum,
            obs_sumsq=obs_sumsq,
            obs_count=obs_count,
            eval_seconds=time.perf_counter() - start,
        )


def replay_native(
    genome: Any,
    normalizer: Any,
    task: str,
    episodes: int,
    seed: int,
    max_steps: int = 1000,
    threads: int | None = None,
    obs_clip: float | None = 5.0,
    **task_options: Any,
) -> EvalResult:
    """Re-evaluate one genome exactly: ``episodes`` episodes of Gymnasium's float64 physics.

    Episode k starts from the state of ``gymnasium.make(task).reset(seed=seed + k)``. The
    network is ``phenotype.HostNetwork``, so the returns equal those of
    ``mbeann_jax.analysis.replay.gymnasium_returns`` (the same genome played in
    ``gymnasium.make(task)`` one episode at a time) bit for bit, only faster: the episodes run
    as one batch on ``threads`` threads.

    Args:
        genome: the champion ``Genome``.
        normalizer: a ``normalizer.RunningStat``, an object with ``mean`` and ``std``, a dict
            with "mean" and "std" (a champion file's ``normalizer``), or None (raw inputs).
        task: the Gymnasium id.
        episodes: number of episodes (>= 1).
        seed: reset seed of the first episode.
        max_steps: episode length limit (1000 in Gymnasium).
        threads: physics threads; None for all cores.
        obs_clip: clip bound of the normalized inputs.
        **task_options: Gymnasium's keyword arguments of the task.

    Returns:
        A :class:`EvalResult` with one row per episode (``.returns`` are the returns).

    Example:
        >>> res = replay_native(champion, stat, "Hopper-v5", episodes=10, seed=0)  # doctest: +SKIP
    """
    episodes = int(episodes)
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    if isinstance(normalizer, dict):
        normalizer = normalizer["mean"], normalizer["std"]
    elif normalizer is not None:
        normalizer = normalizer.mean, normalizer.std
    evaluator = NativeEvaluator(task, threads=threads, obs_clip=obs_clip, **task_options)
    seeds = int(seed) + np.arange(episodes)
    batch = EvalBatch.of(transform([genome] * episodes), seeds, normalizer)
    return evaluator.evaluate(batch, max_steps)
