"""Tournament selection and elitism."""

from __future__ import annotations

import time
import tracemalloc

import numpy as np
import pytest
from scipy import special, stats

from mbeann_jax.genomes.selection import EXACT_DRAW_POPULATION, elites, tournament


def test_larger_tournaments_select_fitter_parents():
    rng = np.random.default_rng(0)
    fitness = rng.normal(size=200)
    ranks = stats.rankdata(fitness)
    means = {}
    for k in (1, 2, 5, 20):
        sel = tournament(fitness, 2000, k, np.random.default_rng(k))
        means[k] = ranks[sel]
    # k = 1 is uniform: mean rank ~ (P + 1) / 2.
    assert abs(means[1].mean() - 100.5) < 5
    for small, large in [(1, 2), (2, 5), (5, 20)]:
        u = stats.mannwhitneyu(means[large], means[small], alternative="greater")
        assert u.pvalue < 1e-6, (small, large)
    # Expected rank of the max of k uniform draws without replacement: k/(k+1) (P+1).
    assert means[5].mean() == pytest.approx(5 / 6 * 201, rel=0.03)


def test_tournament_contestants_are_distinct_and_fittest_wins():
    fitness = np.arange(10.0)
    # k = P: every tournament sees everyone, so the best always wins.
    assert np.all(tournament(fitness, 50, 10, np.random.default_rng(0)) == 9)
    # k = P - 1 without replacement: the worst can never win.
    sel = tournament(fitness, 500, 9, np.random.default_rng(1))
    assert set(np.unique(sel)) <= {8, 9}
    assert np.sum(sel == 8) > 20  # with replacement across tournaments, 8 wins when 9 is out


def test_nan_and_inf_never_win_against_finite():
    fitness = np.array([np.nan, -np.inf, 1.0, np.nan])
    sel = tournament(fitness, 200, 4, np.random.default_rng(0))
    assert np.all(sel == 2)
    sel = tournament(np.full(5, np.nan), 10, 2, np.random.default_rng(0))
    assert sel.shape == (10,) and np.all((sel >= 0) & (sel < 5))


def test_deterministic_given_the_generator():
    f = np.random.default_rng(3).normal(size=50)
    a = tournament(f, 40, 5, np.random.default_rng(7))
    b = tournament(f, 40, 5, np.random.default_rng(7))
    np.testing.assert_array_equal(a, b)


def test_elites_and_bad_input():
    f = np.array([1.0, 5.0, np.nan, 5.0, 3.0])
    np.testing.assert_array_equal(elites(f, 3), [1, 3, 4])
    with pytest.raises(ValueError, match="tournament size"):
        tournament(f, 3, 6, np.random.default_rng(0))
    with pytest.raises(ValueError, match="tournament size"):
        tournament(f, 3, 0, np.random.default_rng(0))
    with pytest.raises(ValueError, match="elites"):
        elites(f, 6)


def _n_by_p_keys(fitness, n, k, rng):
    """Tournaments as they were first written: one (n, P) block of uniform keys at once."""
    f = np.where(np.isnan(fitness), -np.inf, np.asarray(fitness, np.float64))
    p = f.shape[0]
    keys = rng.random((n, p))
    part = np.argpartition(keys, k - 1, axis=1)[:, :k] if k < p else np.tile(np.arange(p), (n, 1))
    order = np.argsort(np.take_along_axis(keys, part, axis=1), axis=1, kind="stable")
    contestants = np.take_along_axis(part, order, axis=1)
    return contestants[np.arange(n), np.argmax(f[contestants], axis=1)]


def test_up_to_the_exact_draw_limit_the_selections_are_those_of_the_n_by_p_keys():
    # Committed records, checkpoints and "resume == uninterrupted" depend on these draws: the
    # same winners and the same generator state afterwards (mutation draws from it next).
    cases = [(1, 1, 1), (7, 9, 9), (40, 50, 5), (199, 200, 20), (600, 500, 50)]
    cases += [(300, 4096, 409), (3, EXACT_DRAW_POPULATION, 2)]
    for i, (n, p, k) in enumerate(cases):
        draw = np.random.default_rng(i)
        f = draw.normal(size=p)
        f[draw.random(p) < 0.2] = np.nan
        f[draw.random(p) < 0.2] = 1.0  # ties
        ours, theirs = np.random.default_rng(100 + i), np.random.default_rng(100 + i)
        np.testing.assert_array_equal(tournament(f, n, k, ours), _n_by_p_keys(f, n, k, theirs))
        assert ours.random() == theirs.random(), (n, p, k)


def test_a_large_population_is_selected_in_memory_linear_in_it():
    # The (n, P) keys of 200,000 tournaments over 200,000 individuals were 298 GiB.
    p = 200_000
    fitness = np.random.default_rng(0).normal(size=p)
    for k in (2, p // 10):  # the presets' tournament size is population / 10
        tracemalloc.start()
        t0 = time.perf_counter()
        sel = tournament(fitness, p, k, np.random.default_rng(1))
        seconds = time.perf_counter() - t0
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        assert sel.shape == (p,) and sel.dtype == np.int64 and 0 <= sel.min() <= sel.max() < p
        assert peak < 64 * 2**20, f"k={k}: {peak / 2**20:.0f} MiB"
        assert seconds < 5.0, f"k={k}: {seconds:.1f} s"


def test_beyond_the_limit_winners_follow_the_tournament_distribution():
    p = EXACT_DRAW_POPULATION + 904  # 5000
    fitness = np.random.default_rng(2).permutation(p).astype(float)  # distinct values
    rank = p - 1 - fitness.astype(int)  # 0 = the fittest
    for k in (1, 2, 7, 50):
        n = 200_000
        sel = tournament(fitness, n, k, np.random.default_rng(k))
        # P(the best contestant has rank m) = (C(P - m, k) - C(P - m - 1, k)) / C(P, k)
        m = np.arange(p)
        log_c = special.gammaln(p - m + 1) - special.gammaln(k + 1) - special.gammaln(p - m - k + 1)
        survive = np.exp(np.where(p - m >= k, log_c - log_c[0], -np.inf))
        pmf = survive - np.append(survive[1:], 0.0)
        edges = np.unique(np.searchsorted(np.cumsum(pmf), np.linspace(0, 1, 21)[1:-1]))
        bins = np.split(np.arange(p), edges)
        expected = np.array([pmf[b].sum() for b in bins]) * n
        observed = np.array([np.isin(rank[sel], b).sum() for b in bins])
        chi2 = stats.chisquare(observed, expected * observed.sum() / expected.sum())
        assert chi2.pvalue > 1e-4, (k, chi2)
    # Equally fit individuals win equally often; a non-finite fitness never beats a finite one.
    tied = np.full(p, -np.inf)
    tied[:3] = 1.0
    sel = tournament(tied, 30_000, 2, np.random.default_rng(3))
    counts = np.bincount(sel, minlength=p)
    assert stats.chisquare(counts[:3]).pvalue > 1e-4 and counts[:3].sum() > 0
    assert np.all(
        tournament(np.where(tied > 0, np.nan, 0.0), 100, p, np.random.default_rng(4)) >= 3
    )
    assert np.all(tournament(fitness, 50, p, np.random.default_rng(5)) == np.argmax(fitness))
    a = tournament(fitness, 64, 5, np.random.default_rng(6))
    np.testing.assert_array_equal(a, tournament(fitness, 64, 5, np.random.default_rng(6)))
