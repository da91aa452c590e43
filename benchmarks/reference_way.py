"""The pyMBEANN way of evaluating a population: the CPU baseline our backends must beat.

One genome at a time, as pyMBEANN does it, but written efficiently: a dense ``(n_nodes,
n_nodes)`` float64 matrix built once per episode from the genome's links, the two-phase update
as two numpy mat-vec products per step, and a real ``gymnasium.make(task)`` environment.
:func:`evaluate_serial` runs the episodes in this process, :func:`evaluate_pool` over a
``multiprocessing.Pool`` of all cores (one environment per worker). The episode rules are the
library's evaluators' (node values 0 at the start, input ``clip((obs - mean) / std, -5, 5)``
or the raw observation, action ``2 y - 1``, episode ``k`` reset with ``seed=seeds[k]``), but the
code is kept independent of the library's network code on purpose (it reads only the genome's
flat arrays).

Example:
    >>> returns, lengths = evaluate_serial("Hopper-v5", genomes, seeds, 1000)  # doctest: +SKIP
    >>> with ReferencePool("Hopper-v5") as pool:                               # doctest: +SKIP
    ...     returns, lengths = pool.evaluate(genomes, seeds, 1000)
"""

from __future__ import annotations

import multiprocessing
import os
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

GAIN = 4.629740
"""Sigmoid gain of the MBEANN activation (the paper's alpha)."""

__all__ = ["GAIN", "DenseNetwork", "ReferencePool", "evaluate_pool", "evaluate_serial", "episode"]


class DenseNetwork:
    """One genome's network as a dense float64 matrix over its nodes (pyMBEANN style).

    Rows and columns follow the genome's node order (``node_id`` ascending: inputs, outputs,
    hidden nodes). ``weights[dst, src]`` holds each link's weight.

    Args:
        genome: a ``mbeann_jax.genomes.genome.Genome`` (only its flat arrays are read).
    """

    def __init__(self, genome: Any) -> None:
        node_id = np.asarray(genome.node_id)
        n = node_id.shape[0]
        position = {int(k): i for i, k in enumerate(node_id.tolist())}
        src = np.array([position[int(k)] for k in genome.link_src], dtype=np.int64)
        dst = np.array([position[int(k)] for k in genome.link_dst], dtype=np.int64)
        weights = np.zeros((n, n))
        weights[dst, src] = np.asarray(genome.link_weight, dtype=np.float64)
        self.n_inputs, self.n_outputs = int(genome.n_inputs), int(genome.n_outputs)
        i, o = self.n_inputs, self.n_outputs
        self._hidden = np.arange(i + o, n)
        self._outputs = np.arange(i, i + o)
        bias = np.asarray(genome.node_bias, dtype=np.float64)
        self._w_hidden = weights[self._hidden]
        self._b_hidden = bias[self._hidden]
        self._w_output = weights[self._outputs]
        self._b_output = bias[self._outputs]
        self.values = np.zeros(n)

    def reset(self) -> None:
        """Zero the node values (start of an episode)."""
        self.values[:] = 0.0

    def step(self, x: np.ndarray) -> np.ndarray:
        """One two-phase update.

        Args:
            x: (I,) network inputs.

        Returns:
            (O,) outputs in [0, 1].
        """
        v = self.values
        v[: self.n_inputs] = x
        if self._hidden.shape[0]:
            pre = self._w_hidden @ v - self._b_hidden
            v[self._hidden] = 1.0 / (1.0 + np.exp(-GAIN * pre))
        pre = self._w_output @ v - self._b_output
        y = 1.0 / (1.0 + np.exp(-GAIN * pre))
        v[self._outputs] = y
        return y


def episode(
    env: Any,
    genome: Any,
    seed: int,
    max_steps: int,
    mean: np.ndarray | None = None,
    std: np.ndarray | None = None,
    obs_clip: float = 5.0,
) -> tuple[float, int]:
    """Play one episode of a genome in a Gymnasium environment.

    Args:
        env: a ``gymnasium.make(task)`` environment.
        genome: the genome.
        seed: reset seed (``env.reset(seed=seed)``).
        max_steps: episode length limit.
        mean: (D,) normalizer mean, or None for raw observations.
        std: (D,) normalizer standard deviation (with ``mean``).
        obs_clip: clip bound of the normalized inputs.

    Returns:
        ``(return, steps taken)``.
    """
    net = DenseNetwork(genome)
    obs, _ = env.reset(seed=int(seed))
    total, steps = 0.0, 0
    for _ in range(int(max_steps)):
        x = obs if mean is None else np.clip((obs - mean) / std, -obs_clip, obs_clip)
        action = 2.0 * net.step(x) - 1.0
        obs, reward, terminated, _, _ = env.step(action)
        total += float(reward)
        steps += 1
        if terminated:
            break
    return total, steps


def _check(genomes: Sequence[Any], seeds: Any) -> np.ndarray:
    seeds = np.asarray(seeds)
    if seeds.shape != (len(genomes),):
        raise ValueError(f"seeds must have shape ({len(genomes)},), got {seeds.shape}")
    return seeds


def evaluate_serial(
    task: str,
    genomes: Sequence[Any],
    seeds: Any,
    max_steps: int,
    mean: np.ndarray | None = None,
    std: np.ndarray | None = None,
    env: Any = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Evaluate genomes one after another in this process (one Gymnasium environment).

    Args:
        task: the Gymnasium id.
        genomes: the genomes.
        seeds: (len(genomes),) reset seeds.
        max_steps: episode length limit.
        mean: (D,) normalizer mean shared by all genomes, or None.
        std: (D,) normalizer standard deviation.
        env: a ``gymnasium.make(task)`` environment to reuse; None makes (and closes) one.

    Returns:
        ``(returns (P,) float64, lengths (P,) int64)``.
    """
    import gymnasium

    seeds = _check(genomes, seeds)
    own = env is None
    if own:
        env = gymnasium.make(task)
    out = [episode(env, g, s, max_steps, mean, std) for g, s in zip(genomes, seeds, strict=True)]
    if own:
        env.close()
    return np.array([r for r, _ in out]), np.array([n for _, n in out], dtype=np.int64)


_WORKER_ENV: Any = None


def _init_worker(task: str, options: dict[str, Any] | None = None) -> None:
    global _WORKER_ENV
    import gymnasium

    _WORKER_ENV = gymnasium.make(task, **(options or {}))


def _work(args: tuple[Any, int, int, Any, Any]) -> tuple[float, int, float]:
    genome, seed, max_steps, mean, std = args
    start = time.process_time()
    ret, steps = episode(_WORKER_ENV, genome, seed, max_steps, mean, std)
    return ret, steps, time.process_time() - start


class ReferencePool:
    """A ``multiprocessing.Pool`` with one Gymnasium environment per worker (pyMBEANN style).

    Workers are started with the "spawn" method (safe after JAX or MuJoCo threads exist) and
    build their environment once; :meth:`warm_up` waits until every worker is ready, so a
    benchmark can time :meth:`evaluate` alone.

    Args:
        task: the Gymnasium id.
        processes: number of workers; None for every core of this process.
        options: keyword arguments of ``gymnasium.make(task, **options)`` in every worker.
    """

    def __init__(
        self, task: str, processes: int | None = None, options: dict[str, Any] | None = None
    ) -> None:
        if processes is None:
            processes = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else 1
        if int(processes) < 1:
            raise ValueError(f"processes must be >= 1, got {processes}")
        self.task = task
        self.processes = int(processes)
        context = multiprocessing.get_context("spawn")
        self.options = dict(options or {})
        self._pool = context.Pool(
            self.processes, initializer=_init_worker, initargs=(task, self.options)
        )
        self.last_cpu_seconds = 0.0

    def warm_up(self) -> None:
        """Block until every worker has built its environment (imports done)."""
        self._pool.map(_noop, range(self.processes), chunksize=1)

    def evaluate(
        self,
        genomes: Sequence[Any],
        seeds: Any,
        max_steps: int,
        mean: np.ndarray | None = None,
        std: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Evaluate genomes over the workers, one episode per genome.

        Args:
            genomes: the genomes.
            seeds: (len(genomes),) reset seeds.
            max_steps: episode length limit.
            mean: (D,) normalizer mean shared by all genomes, or None.
            std: (D,) normalizer standard deviation.

        Returns:
            ``(returns (P,) float64, lengths (P,) int64)``, in the order of ``genomes``.
            ``last_cpu_seconds`` then holds the CPU time the workers spent in the episodes.
        """
        seeds = _check(genomes, seeds)
        jobs = [(g, int(s), int(max_steps), mean, std) for g, s in zip(genomes, seeds, strict=True)]
        out = self._pool.map(_work, jobs, chunksize=1)
        self.last_cpu_seconds = float(sum(c for _, _, c in out))
        return np.array([r for r, _, _ in out]), np.array([n for _, n, _ in out], dtype=np.int64)

    def close(self) -> None:
        """Stop the workers."""
        self._pool.close()
        self._pool.join()

    def __enter__(self) -> ReferencePool:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _noop(i: int) -> int:
    return i


def evaluate_pool(
    task: str,
    genomes: Sequence[Any],
    seeds: Any,
    max_steps: int,
    processes: int | None = None,
    mean: np.ndarray | None = None,
    std: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Evaluate genomes over a fresh ``ReferencePool`` (start-up included).

    Args:
        task: the Gymnasium id.
        genomes: the genomes.
        seeds: (len(genomes),) reset seeds.
        max_steps: episode length limit.
        processes: workers; None for every core.
        mean: (D,) normalizer mean, or None.
        std: (D,) normalizer standard deviation.

    Returns:
        ``(returns (P,), lengths (P,))``.
    """
    with ReferencePool(task, processes) as pool:
        return pool.evaluate(genomes, seeds, max_steps, mean, std)
