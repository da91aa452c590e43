"""Tournament selection and elitism on the host (numpy).

A tournament draws ``k`` distinct individuals uniformly and keeps the fittest; tournaments are
independent, so an individual can win several (``docs/algorithm.md``, "Selection"). NaN
fitness counts as ``-inf``; among equally fit contestants the one drawn first wins. Up to
:data:`EXACT_DRAW_POPULATION` individuals the contestants come from ``n x P`` uniform keys;
a larger population draws each winner from the exact distribution of a tournament's winner
(``docs/architecture.md``, "genomes/", gives both draws).
"""

from __future__ import annotations

import math

import numpy as np

EXACT_DRAW_POPULATION = 4096
"""The largest population whose tournaments draw ``n * P`` uniform keys."""

_BLOCK_KEYS = 1 << 20
"""Uniform keys drawn at a time by the exact draw (8 MiB of float64)."""


def clean_fitness(fitness: np.ndarray) -> np.ndarray:
    """Fitness as float64 with NaN replaced by ``-inf``.

    Args:
        fitness: (P,) fitness values.

    Returns:
        (P,) float64 copy.
    """
    f = np.array(fitness, dtype=np.float64, copy=True).reshape(-1)
    f[np.isnan(f)] = -np.inf
    return f


def tournament(fitness: np.ndarray, n: int, k: int, rng: np.random.Generator) -> np.ndarray:
    """Indices of ``n`` tournament winners.

    Args:
        fitness: (P,) fitness (higher is better; NaN counts as -inf).
        n: number of tournaments (parents to select).
        k: tournament size, ``1 <= k <= P``.
        rng: random generator (consumes ``n * P`` uniforms for ``P <=
            EXACT_DRAW_POPULATION``, else ``2 n``).

    Returns:
        (n,) int64 indices into the population.

    Example:
        >>> tournament(np.array([0.0, 1.0, 2.0]), 4, 3, np.random.default_rng(0))
        array([2, 2, 2, 2])
    """
    f = clean_fitness(fitness)
    p = f.shape[0]
    if p == 0:
        raise ValueError("tournament selection needs a non-empty population")
    if not 1 <= k <= p:
        raise ValueError(f"tournament size k={k} must be in [1, population size {p}]")
    if n < 0:
        raise ValueError(f"number of tournaments must be >= 0, got {n}")
    if p <= EXACT_DRAW_POPULATION:
        return _tournament_keys(f, int(n), int(k), rng)
    return _tournament_ranks(f, int(n), int(k), rng)


def _tournament_keys(f: np.ndarray, n: int, k: int, rng: np.random.Generator) -> np.ndarray:
    """The ``n * P`` uniform keys' tournaments, a block of rows at a time."""
    p = f.shape[0]
    out = np.empty(n, np.int64)
    rows = max(1, _BLOCK_KEYS // p)
    for start in range(0, n, rows):
        m = min(rows, n - start)
        keys = rng.random((m, p))  # the same numbers as rows start..start+m of (n, P)
        if k < p:
            part = np.argpartition(keys, k - 1, axis=1)[:, :k]
        else:
            part = np.broadcast_to(np.arange(p), (m, p))
        # Order contestants by their key (draw order), then take the first of the fittest.
        order = np.argsort(np.take_along_axis(keys, part, axis=1), axis=1, kind="stable")
        contestants = np.take_along_axis(part, order, axis=1)
        winner = np.argmax(f[contestants], axis=1)
        out[start : start + m] = contestants[np.arange(m), winner]
    return out


def _tournament_ranks(f: np.ndarray, n: int, k: int, rng: np.random.Generator) -> np.ndarray:
    """Winners drawn from the distribution of a tournament's winner, ``2 n`` uniforms.

    With the population sorted by fitness (best first), the best of ``k`` distinct uniform
    draws sits at position ``m`` with probability ``(C(P - m, k) - C(P - m - 1, k)) / C(P, k)``:
    ``n`` uniforms pick the positions (inverse CDF), ``n`` more one of the individuals equally
    fit as the one at each position, uniformly. O(P log P + n log P) time, O(P + n) memory.
    """
    p = f.shape[0]
    order = np.argsort(-f, kind="stable")  # best first
    # survive[m] = P(every contestant sits at position >= m) = C(P - m, k) / C(P, k).
    m = np.arange(p - k + 1, dtype=np.float64)
    survive = np.zeros(p + 1)
    survive[0] = 1.0
    survive[1 : p - k + 2] = np.cumprod((p - m - k) / (p - m))
    # The best contestant is at the first m with P(best <= m) = 1 - survive[m + 1] > u.
    u = rng.random(n)
    position = np.searchsorted(-survive[1:], u - 1.0, side="right")
    position = np.minimum(position, p - k)
    # Among equally fit individuals (a run of equal values in sorted order) pick one uniformly.
    sorted_f = f[order]
    new_group = np.empty(p, bool)
    new_group[0] = True
    new_group[1:] = sorted_f[1:] != sorted_f[:-1]
    starts = np.flatnonzero(new_group)
    group = np.cumsum(new_group) - 1
    sizes = np.diff(np.append(starts, p))
    g = group[position]
    pick = starts[g] + np.minimum((rng.random(n) * sizes[g]).astype(np.int64), sizes[g] - 1)
    return order[pick].astype(np.int64)


def elites(fitness: np.ndarray, n: int) -> np.ndarray:
    """Indices of the ``n`` fittest individuals, best first (ties: lower index first).

    Args:
        fitness: (P,) fitness (NaN counts as -inf).
        n: number of elites, ``0 <= n <= P``.

    Returns:
        (n,) int64 indices.
    """
    f = clean_fitness(fitness)
    if not 0 <= n <= f.shape[0]:
        raise ValueError(f"number of elites {n} must be in [0, population size {f.shape[0]}]")
    return np.argsort(-f, kind="stable")[:n].astype(np.int64)


def fitness_summary(fitness: np.ndarray) -> dict[str, float]:
    """The history's fitness columns: ``best``, ``mean``, ``std``, ``min`` of the finite values.

    Diverged episodes (``-inf``) and NaN are left out; every value is NaN when none is finite.

    Args:
        fitness: (P,) fitness values.

    Returns:
        ``{"best", "mean", "std", "min"}`` (``std`` with ``ddof=0``).
    """
    f = np.asarray(fitness, np.float64)
    finite = f[np.isfinite(f)]
    if finite.size == 0:
        return dict.fromkeys(("best", "mean", "std", "min"), math.nan)
    return {
        "best": float(finite.max()),
        "mean": float(finite.mean()),
        "std": float(finite.std()),
        "min": float(finite.min()),
    }
