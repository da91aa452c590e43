"""The Mann-Whitney U test (scipy's) against an independent computation; the Bonferroni
factor is the number of pairs; the committed reports' tables are reproduced.

``stats.mann_whitney_u`` calls ``scipy.stats.mannwhitneyu``. The oracle below computes the same
test from its definition (average ranks by hand, the exact null distribution by counting rank
subsets, the tie-corrected normal approximation with ``math.erfc``), so a change of scipy's
method choice, tie handling or p-value convention fails here.
"""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path

import numpy as np
import pytest
import scipy.stats

from mbeann_jax.analysis import stats


def _datasets() -> list[tuple[str, np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(1234)
    out = [
        ("scipy docs example", np.array([19, 22, 16, 29, 24.0]), np.array([20, 11, 17, 12.0])),
        ("1 vs 1", np.array([1.0]), np.array([2.0])),
        ("1 vs 9", np.array([5.0]), rng.normal(size=9)),
        ("identical", np.arange(6.0), np.arange(6.0)),
        ("all tied", np.full(5, 3.0), np.full(7, 3.0)),
        ("separated 3 vs 3", np.array([1.0, 2, 3]), np.array([4.0, 5, 6])),
        ("paper size 30 vs 30", rng.normal(0, 1, 30), rng.normal(0.6, 1, 30)),
        ("8 vs 40 (exact, unequal)", rng.normal(0, 1, 8), rng.normal(0.5, 1, 40)),
        ("9 vs 9 (asymptotic)", rng.normal(0, 1, 9), rng.normal(1, 1, 9)),
        ("ties, small", np.array([1.0, 2, 2, 3, 3]), np.array([2.0, 3, 3, 4])),
        ("ties, large", rng.integers(0, 4, 25).astype(float), rng.integers(1, 5, 30).astype(float)),
        ("heavy ties with overlap", np.array([0.0] * 10 + [1] * 5), np.array([0.0] * 4 + [1] * 9)),
    ]
    for k in range(12):
        n1, n2 = rng.integers(1, 16, 2)
        if k % 2:
            x, y = rng.integers(0, 5, n1).astype(float), rng.integers(0, 6, n2).astype(float)
        else:
            x, y = rng.normal(0, 1, n1), rng.normal(0.4, 1, n2)
        out.append((f"random {k} ({n1} vs {n2})", x, y))
    return out


DATASETS = _datasets()
ROOT = Path(__file__).resolve().parents[1]


def _average_ranks(values: np.ndarray) -> tuple[list[float], list[int]]:
    """Ranks 1..n, tied values sharing their mean rank, and the tie group sizes."""
    order = sorted(range(len(values)), key=lambda i: values[i])
    ranks = [0.0] * len(values)
    groups = []
    start = 0
    while start < len(order):
        end = start
        while end + 1 < len(order) and values[order[end + 1]] == values[order[start]]:
            end += 1
        for i in order[start : end + 1]:
            ranks[i] = (start + end + 2) / 2.0
        groups.append(end - start + 1)
        start = end + 1
    return ranks, groups


def _rank_sum_counts(n: int, m: int) -> list[int]:
    """counts[s]: the number of m-subsets of the ranks 1..n with rank sum s (no ties)."""
    table = [[0] * (n * (n + 1) // 2 + 1) for _ in range(m + 1)]
    table[0][0] = 1
    for r in range(1, n + 1):
        for k in range(min(r, m), 0, -1):
            for s in range(len(table[k]) - 1, r - 1, -1):
                table[k][s] += table[k - 1][s - r]
    return table[m]


def _oracle(x: np.ndarray, y: np.ndarray, method: str, continuity: bool = True) -> tuple:
    """``(U1, two-sided p, method)`` from the definition of the test."""
    n1, n2 = len(x), len(y)
    ranks, groups = _average_ranks(list(x) + list(y))
    u1 = sum(ranks[:n1]) - n1 * (n1 + 1) / 2.0
    u = max(u1, n1 * n2 - u1)
    if method == "auto":
        small = min(n1, n2) <= 8
        method = "exact" if small and max(groups) == 1 else "asymptotic"
    if max(groups) == n1 + n2:
        return u1, 1.0, method
    if method == "exact":  # untied null distribution at floor(U), as scipy documents
        counts = _rank_sum_counts(n1 + n2, n1)
        lowest = math.floor(u) + n1 * (n1 + 1) // 2
        p = 2.0 * sum(counts[lowest:]) / math.comb(n1 + n2, n1)
    else:
        n = n1 + n2
        tie_term = sum(t**3 - t for t in groups)
        sd = math.sqrt(n1 * n2 / 12.0 * ((n + 1) - tie_term / (n * (n - 1))))
        z = (u - n1 * n2 / 2.0 - (0.5 if continuity else 0.0)) / sd
        p = math.erfc(z / math.sqrt(2.0))
    return u1, min(p, 1.0), method


@pytest.mark.parametrize("method", ["auto", "exact", "asymptotic"])
@pytest.mark.parametrize("name,x,y", DATASETS, ids=[d[0] for d in DATASETS])
def test_matches_the_definition_and_scipy(name: str, x: np.ndarray, y: np.ndarray, method: str):
    ours = stats.mann_whitney_u(x, y, method=method)
    u1, p, used = _oracle(x, y, method)
    assert ours.statistic == u1 and ours.method == used
    assert ours.pvalue == pytest.approx(p, rel=1e-9, abs=1e-12)
    ref = scipy.stats.mannwhitneyu(x, y, alternative="two-sided", method=method)
    assert ours.statistic == float(ref.statistic) and ours.pvalue == float(ref.pvalue)
    # Swapping the samples gives the complementary U and the same two-sided p-value.
    swapped = stats.mann_whitney_u(y, x, method=method)
    assert swapped.statistic == pytest.approx(x.size * y.size - ours.statistic)
    assert swapped.pvalue == pytest.approx(ours.pvalue, rel=1e-9, abs=1e-12)


@pytest.mark.parametrize("name,x,y", DATASETS[:8], ids=[d[0] for d in DATASETS[:8]])
def test_no_continuity_matches_scipy(name: str, x: np.ndarray, y: np.ndarray) -> None:
    ours = stats.mann_whitney_u(x, y, method="asymptotic", use_continuity=False)
    assert ours.pvalue == pytest.approx(_oracle(x, y, "asymptotic", False)[1], rel=1e-9)
    ref = scipy.stats.mannwhitneyu(
        x, y, alternative="two-sided", method="asymptotic", use_continuity=False
    )
    if name == "all tied":
        # scipy divides 0 by 0 here (NaN); we report "no evidence of a difference".
        assert np.isnan(ref.pvalue) and ours.pvalue == 1.0
    else:
        assert ours.pvalue == pytest.approx(float(ref.pvalue), rel=1e-9, abs=1e-12)


def test_auto_method_choice() -> None:
    rng = np.random.default_rng(0)
    assert stats.mann_whitney_u(rng.normal(size=8), rng.normal(size=30)).method == "exact"
    assert stats.mann_whitney_u(rng.normal(size=9), rng.normal(size=9)).method == "asymptotic"
    # Ties force the normal approximation even for small samples.
    assert stats.mann_whitney_u([1.0, 1, 2], [2.0, 3]).method == "asymptotic"


def test_ties_get_average_ranks_and_the_corrected_variance() -> None:
    # Ranks 1.5, 4, 1.5, 6, 4, 4: x holds the ranks 1.5 and 4 (R1 = 5.5, U1 = 2.5).
    ranks, groups = _average_ranks([10.0, 20, 10, 30, 20, 20])
    assert ranks == [1.5, 4, 1.5, 6, 4, 4] and sorted(groups) == [1, 2, 3]
    r = stats.mann_whitney_u([10.0, 20], [10.0, 30, 20, 20])
    assert r.statistic == 2.5 and r.method == "asymptotic"
    # sd = sqrt(2 * 4 / 12 * (7 - (6 + 24) / 30)) = 2; z = (5.5 - 4 - 0.5) / 2 = 0.5.
    assert r.pvalue == pytest.approx(math.erfc(0.5 / math.sqrt(2.0)), rel=1e-12)
    # The exact method ignores ties: U = max(2.5, 5.5) floors to 5; of the 15 rank pairs of
    # 1..6, six sum to >= 8 (U >= 5): p = 2 * 6 / 15.
    assert stats.mann_whitney_u([10.0, 20], [10.0, 30, 20, 20], "exact").pvalue == pytest.approx(
        2 * 6 / 15
    )


@pytest.mark.parametrize("k", [2, 3, 4, 5])
def test_bonferroni_factor_is_number_of_pairs(k: int) -> None:
    rng = np.random.default_rng(k)
    samples = {f"alg{i}": rng.normal(0.3 * i, 1.0, 12) for i in range(k)}
    table = stats.pairwise_mann_whitney(samples)
    n_pairs = k * (k - 1) // 2
    assert table.n_pairs == n_pairs
    assert len(table.rows) == n_pairs
    assert [(r.a, r.b) for r in table.rows] == list(itertools.combinations(samples, 2))
    for r in table.rows:
        p = scipy.stats.mannwhitneyu(samples[r.a], samples[r.b], alternative="two-sided").pvalue
        assert r.pvalue == pytest.approx(float(p), rel=1e-9)
        assert r.pvalue_corrected == pytest.approx(min(1.0, n_pairs * float(p)), rel=1e-9)
        assert r.significant == (r.pvalue_corrected < 0.05)


def test_correction_changes_the_verdict() -> None:
    # Raw p = 0.0152 (6 vs 6, U = 3): significant alone, not after a factor of 6 (4 algorithms).
    a = np.array([1.0, 2, 3, 4, 5, 9])
    b = np.array([6.0, 7, 8, 10, 11, 12])
    two = stats.pairwise_mann_whitney({"a": a, "b": b})
    assert two.rows[0].pvalue < 0.05 and two.rows[0].significant
    four = stats.pairwise_mann_whitney({"a": a, "b": b, "c": a + 100, "d": b + 100})
    row = four.rows[0]
    assert (row.a, row.b) == ("a", "b")
    assert row.pvalue == pytest.approx(two.rows[0].pvalue)
    assert row.pvalue_corrected == pytest.approx(6 * row.pvalue)
    assert not row.significant


def test_bonferroni_helper() -> None:
    np.testing.assert_allclose(stats.bonferroni([0.01, 0.2, 0.5]), [0.03, 0.6, 1.0])
    np.testing.assert_allclose(stats.bonferroni([0.01], factor=6), [0.06])
    with pytest.raises(ValueError, match="factor"):
        stats.bonferroni([0.1], factor=0)


def test_markdown_table() -> None:
    samples = {"mbeann": [1.0, 2, 3, 4], "split-mbeann": [5.0, 6, 7, 8], "x": [1.5, 2.5, 9, 10]}
    md = stats.pairwise_mann_whitney(samples).to_markdown(title="## T")
    lines = md.strip().splitlines()
    assert lines[0] == "## T"
    assert "Bonferroni factor 3" in md
    table_rows = [ln for ln in lines if ln.startswith("| ") and "---" not in ln]
    assert len(table_rows) == 1 + 3  # header + one row per pair
    assert "| mbeann | split-mbeann | 4 | 4 |" in md


def test_bad_input() -> None:
    with pytest.raises(ValueError, match="empty"):
        stats.mann_whitney_u([], [1.0])
    with pytest.raises(ValueError, match="NaN"):
        stats.mann_whitney_u([1.0, np.nan], [1.0])
    with pytest.raises(ValueError, match="method"):
        stats.mann_whitney_u([1.0], [2.0], method="permutation")
    with pytest.raises(ValueError, match="two algorithms"):
        stats.pairwise_mann_whitney({"a": [1.0, 2.0]})
    with pytest.raises(ValueError, match="alpha"):
        stats.pairwise_mann_whitney({"a": [1.0], "b": [2.0]}, alpha=1.5)


RECORDS = ["cpu_halfcheetah", "cpu_hopper", "cpu_walker2d", "gpu_halfcheetah", "gpu_halfcheetah_s0"]


@pytest.mark.parametrize("record", RECORDS)
def test_committed_report_tables_are_reproduced(record: str) -> None:
    """Every test table of a committed ``report.json`` (its samples in, its rows out) and its
    markdown rows in ``report.md``: the same numbers as the release that wrote them."""
    from mbeann_jax.analysis.style import label_of

    data = json.loads((ROOT / "docs" / "results" / record / "report.json").read_text())
    report_md = (ROOT / "docs" / "results" / record / "report.md").read_text()
    (task,) = data["tasks"].values()
    replay_means = {
        alg: [r["gym_mean"] for r in rows] for alg, rows in task.get("trial_replays", {}).items()
    }
    tables = [
        (task["final_best"], task["tests"]),
        (task.get("final_links", {}), task.get("link_tests")),
        (replay_means, task.get("trial_replay_tests")),
    ]
    checked = 0
    for samples, saved_rows in tables:
        if not saved_rows:
            continue
        labelled = {label_of(alg): v for alg, v in samples.items()}
        table = stats.pairwise_mann_whitney(labelled, alpha=data["alpha"])
        for mine, saved in zip(table.as_dicts(), saved_rows, strict=True):
            for key in ("a", "b", "n_a", "n_b", "statistic", "significant", "method"):
                assert mine[key] == saved[key], (key, mine, saved)
            for key in ("median_a", "median_b", "pvalue", "pvalue_corrected"):
                assert mine[key] == pytest.approx(saved[key], rel=1e-12), (key, mine, saved)
        for line in table.to_markdown().splitlines()[4:]:
            assert line in report_md, line
            checked += 1
    assert checked >= 6
