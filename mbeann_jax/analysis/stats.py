"""Two-sided Mann-Whitney U tests between algorithms, with Bonferroni correction.

The paper compares the algorithms' final best fitness with two-sided Mann-Whitney U tests
between every pair, Bonferroni-corrected at alpha = 0.05. :func:`mann_whitney_u` is
``scipy.stats.mannwhitneyu`` with its ``method="auto"`` resolved here, so that each row names
its method, and a p-value of 1 when every value is tied; :func:`pairwise_mann_whitney` builds
the table and :func:`to_markdown` renders it (``docs/architecture.md``, "Experiments and
reports", gives the test's details).

Example:
    >>> r = mann_whitney_u([19, 22, 16, 29, 24], [20, 11, 17, 12])
    >>> float(r.statistic), round(float(r.pvalue), 4)
    (17.0, 0.1111)
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Mapping, Sequence

import numpy as np

EXACT_MAX_SIZE = 8
"""``method="auto"`` is exact when one sample has at most this many values and no ties."""


@dataclasses.dataclass(frozen=True)
class MannWhitneyResult:
    """Result of one two-sided Mann-Whitney U test.

    Attributes:
        statistic: ``U1``, the U statistic of the first sample.
        pvalue: the two-sided p-value.
        method: ``"exact"`` or ``"asymptotic"``, the method actually used.
    """

    statistic: float
    pvalue: float
    method: str


@dataclasses.dataclass(frozen=True)
class PairTest:
    """One row of the pairwise comparison table.

    Attributes:
        a: the first algorithm's name.
        b: the second algorithm's name.
        n_a: number of values of ``a``.
        n_b: number of values of ``b``.
        median_a: median of ``a``.
        median_b: median of ``b``.
        statistic: U statistic of ``a``.
        pvalue: raw two-sided p-value.
        pvalue_corrected: Bonferroni-corrected p-value, ``min(1, n_pairs * pvalue)``.
        significant: ``pvalue_corrected < alpha``.
        method: ``"exact"`` or ``"asymptotic"``.
    """

    a: str
    b: str
    n_a: int
    n_b: int
    median_a: float
    median_b: float
    statistic: float
    pvalue: float
    pvalue_corrected: float
    significant: bool
    method: str


@dataclasses.dataclass(frozen=True)
class ComparisonTable:
    """Every pairwise test between the algorithms of one task.

    Attributes:
        rows: one :class:`PairTest` per pair, in the order of ``itertools.combinations``.
        alpha: the significance level.
        n_pairs: the Bonferroni factor (the number of pairs).
    """

    rows: tuple[PairTest, ...]
    alpha: float
    n_pairs: int

    def to_markdown(self, title: str | None = None) -> str:
        """Render the table as markdown (see :func:`to_markdown`).

        Args:
            title: optional heading line put above the table.

        Returns:
            The markdown text.
        """
        return to_markdown(self, title=title)

    def as_dicts(self) -> list[dict[str, object]]:
        """The rows as plain dicts (JSON-friendly).

        Returns:
            A list with one dict per pair.
        """
        return [dataclasses.asdict(r) for r in self.rows]


def _as_sample(values: Sequence[float] | np.ndarray, name: str) -> np.ndarray:
    a = np.asarray(values, dtype=np.float64).reshape(-1)
    if a.size == 0:
        raise ValueError(f"sample {name} is empty; the Mann-Whitney U test needs >= 1 value")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"sample {name} contains NaN or infinite values")
    return a


def mann_whitney_u(
    x: Sequence[float] | np.ndarray,
    y: Sequence[float] | np.ndarray,
    method: str = "auto",
    use_continuity: bool = True,
) -> MannWhitneyResult:
    """Two-sided Mann-Whitney U test of two independent samples (``scipy.stats.mannwhitneyu``).

    ``method="auto"`` is resolved here, by scipy's own rule, so that the result can say which
    method gave the p-value; scipy then computes the statistic and the p-value.

    Args:
        x: the first sample (>= 1 finite value).
        y: the second sample (>= 1 finite value).
        method: ``"auto"``, ``"exact"`` or ``"asymptotic"`` (scipy's meanings).
        use_continuity: apply the 1/2 continuity correction (asymptotic method only).

    Returns:
        A :class:`MannWhitneyResult` with ``U1`` and the two-sided p-value.

    Raises:
        ValueError: on an empty sample, a non-finite value or an unknown method.

    Example:
        >>> mann_whitney_u([1, 2, 3], [4, 5, 6]).pvalue  # doctest: +ELLIPSIS
        0.1
    """
    if method not in ("auto", "exact", "asymptotic"):
        raise ValueError(f"method must be 'auto', 'exact' or 'asymptotic', got {method!r}")
    a, b = _as_sample(x, "x"), _as_sample(y, "y")
    pooled = np.concatenate([a, b])
    if method == "auto":
        small = a.size <= EXACT_MAX_SIZE or b.size <= EXACT_MAX_SIZE
        ties = np.unique(pooled).size < pooled.size
        method = "exact" if small and not ties else "asymptotic"
    if np.all(pooled == pooled[0]):
        # Every value is tied: no evidence of a difference. (scipy gives 1 with the continuity
        # correction and NaN, 0 / 0, without; U1 is n1 n2 / 2 either way.)
        return MannWhitneyResult(statistic=a.size * b.size / 2.0, pvalue=1.0, method=method)
    from scipy.stats import mannwhitneyu  # imported on first use: scipy.stats is slow to load

    r = mannwhitneyu(a, b, use_continuity=use_continuity, alternative="two-sided", method=method)
    return MannWhitneyResult(statistic=float(r.statistic), pvalue=float(r.pvalue), method=method)


def bonferroni(pvalues: Sequence[float] | np.ndarray, factor: int | None = None) -> np.ndarray:
    """Bonferroni-corrected p-values ``min(1, factor * p)``.

    Args:
        pvalues: the raw p-values.
        factor: the number of tests; defaults to ``len(pvalues)``.

    Returns:
        The corrected p-values (float64 array).
    """
    p = np.asarray(pvalues, dtype=np.float64)
    m = p.size if factor is None else int(factor)
    if m < 1:
        raise ValueError(f"the Bonferroni factor must be >= 1, got {m}")
    return np.minimum(1.0, p * m)


def pairwise_mann_whitney(
    samples: Mapping[str, Sequence[float] | np.ndarray],
    alpha: float = 0.05,
    method: str = "auto",
) -> ComparisonTable:
    """Two-sided Mann-Whitney U tests between every pair of algorithms, Bonferroni-corrected.

    Args:
        samples: algorithm name -> its values (e.g. the final best fitness of each trial).
            Needs at least two algorithms.
        alpha: significance level (0.05 in the paper).
        method: the test method (see :func:`mann_whitney_u`).

    Returns:
        A :class:`ComparisonTable`; its Bonferroni factor is the number of pairs,
        ``k (k - 1) / 2`` for ``k`` algorithms.

    Raises:
        ValueError: with fewer than two algorithms, a bad ``alpha`` or a bad sample.

    Example:
        >>> t = pairwise_mann_whitney({"a": [1, 2, 3], "b": [4, 5, 6], "c": [7, 8, 9]})
        >>> t.n_pairs, [round(r.pvalue_corrected, 2) for r in t.rows]
        (3, [0.3, 0.3, 0.3])
    """
    if len(samples) < 2:
        raise ValueError(f"need at least two algorithms to compare, got {list(samples)}")
    if not 0.0 < alpha < 1.0:
        raise ValueError(f"alpha must be in (0, 1), got {alpha}")
    names = list(samples)
    arrays = {k: _as_sample(samples[k], repr(k)) for k in names}
    pairs = list(itertools.combinations(names, 2))
    n_pairs = len(pairs)
    rows = []
    for a, b in pairs:
        r = mann_whitney_u(arrays[a], arrays[b], method=method)
        p_corr = float(min(1.0, r.pvalue * n_pairs))
        rows.append(
            PairTest(
                a=a,
                b=b,
                n_a=int(arrays[a].size),
                n_b=int(arrays[b].size),
                median_a=float(np.median(arrays[a])),
                median_b=float(np.median(arrays[b])),
                statistic=r.statistic,
                pvalue=r.pvalue,
                pvalue_corrected=p_corr,
                significant=p_corr < alpha,
                method=r.method,
            )
        )
    return ComparisonTable(rows=tuple(rows), alpha=float(alpha), n_pairs=n_pairs)


def _fmt_p(p: float) -> str:
    return f"{p:.2e}" if p < 1e-3 else f"{p:.4f}"


def to_markdown(table: ComparisonTable, title: str | None = None) -> str:
    """Markdown rendering of a pairwise comparison table.

    Columns: the pair, sample sizes, medians, U, raw p, Bonferroni p and the verdict
    (``yes`` when significant at ``alpha`` after correction; the higher median is named).

    Args:
        table: the table from :func:`pairwise_mann_whitney`.
        title: optional heading line put above the table.

    Returns:
        The markdown text (ends with a newline).
    """
    lines = []
    if title:
        lines += [title, ""]
    lines.append(
        f"Two-sided Mann-Whitney U, Bonferroni factor {table.n_pairs} (pairs), "
        f"alpha = {table.alpha:g}."
    )
    lines.append("")
    lines.append(
        "| A | B | n A | n B | median A | median B | U (A) | p | p Bonferroni | significant |"
    )
    lines.append("| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- |")
    for r in table.rows:
        if r.significant:
            better = r.a if r.median_a > r.median_b else r.b
            verdict = f"yes ({better} higher)" if r.median_a != r.median_b else "yes"
        else:
            verdict = "no"
        lines.append(
            f"| {r.a} | {r.b} | {r.n_a} | {r.n_b} | {r.median_a:.2f} | {r.median_b:.2f} | "
            f"{r.statistic:g} | {_fmt_p(r.pvalue)} | {_fmt_p(r.pvalue_corrected)} | {verdict} |"
        )
    return "\n".join(lines) + "\n"
