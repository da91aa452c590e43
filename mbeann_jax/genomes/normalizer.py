"""OpenAI-ES running observation statistics (host side, float64).

:class:`RunningStat` is the OpenAI evolution-strategies starter's ``RunningStat``: sums start at
``sum = 0``, ``sumsq = count = 1e-2`` (so the first generation sees mean 0 and std 1), and
``std = sqrt(max(sumsq / count - mean ** 2, 1e-2))``. A run adds a generation's recorded
statistics after it; episodes that diverged or whose sums are not finite are left out
(:func:`usable_episodes`). ``docs/algorithm.md`` ("Input normalization") gives the method.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

EPS = 1e-2
VAR_FLOOR = 1e-2


@dataclasses.dataclass
class RunningStat:
    """Running sum, sum of squares and count of observations (float64).

    Attributes:
        sum: (D,) sum of the observations.
        sumsq: (D,) sum of their squares.
        count: number of observations (plus the initial eps).
    """

    sum: np.ndarray
    sumsq: np.ndarray
    count: float

    @classmethod
    def zeros(cls, size: int, eps: float = EPS) -> RunningStat:
        """Fresh statistics: ``sum = 0``, ``sumsq = eps``, ``count = eps``.

        Args:
            size: observation size D.
            eps: initial sumsq and count.

        Returns:
            The statistics.
        """
        return cls(np.zeros(size), np.full(size, float(eps)), float(eps))

    @property
    def mean(self) -> np.ndarray:
        """(D,) ``sum / count``."""
        return self.sum / self.count

    @property
    def std(self) -> np.ndarray:
        """(D,) ``sqrt(max(sumsq / count - mean^2, 1e-2))``."""
        return np.sqrt(np.maximum(self.sumsq / self.count - np.square(self.mean), VAR_FLOOR))

    def increment(self, s: np.ndarray, ssq: np.ndarray, c: float) -> None:
        """Add recorded statistics (``sum``, ``sumsq``, ``count``) in place.

        Args:
            s: (D,) sum of new observations.
            ssq: (D,) sum of their squares.
            c: their number.
        """
        s = np.asarray(s, np.float64)
        ssq = np.asarray(ssq, np.float64)
        if s.shape != self.sum.shape or ssq.shape != self.sum.shape:
            raise ValueError(
                f"statistics of shape {s.shape}/{ssq.shape}, expected {self.sum.shape}"
            )
        if not (np.all(np.isfinite(s)) and np.all(np.isfinite(ssq)) and np.isfinite(c)):
            raise ValueError("non-finite observation statistics must not enter the normalizer")
        self.sum = self.sum + s
        self.sumsq = self.sumsq + ssq
        self.count = float(self.count + c)

    def copy(self) -> RunningStat:
        """An independent copy."""
        return RunningStat(self.sum.copy(), self.sumsq.copy(), float(self.count))

    def to_json(self) -> dict[str, Any]:
        """The champion-file form: ``{"mean", "std", "count", "sum", "sumsq"}`` as lists.

        Returns:
            A JSON-serialisable dict.
        """
        return {
            "mean": self.mean.tolist(),
            "std": self.std.tolist(),
            "count": float(self.count),
            "sum": self.sum.tolist(),
            "sumsq": self.sumsq.tolist(),
        }

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> RunningStat:
        """Rebuild from :meth:`to_json` output (needs ``sum``, ``sumsq`` and ``count``).

        Args:
            data: the dict.

        Returns:
            The statistics.
        """
        try:
            return cls(
                np.asarray(data["sum"], np.float64),
                np.asarray(data["sumsq"], np.float64),
                float(data["count"]),
            )
        except KeyError as e:
            raise ValueError(f"normalizer JSON lacks {e.args[0]!r}") from None


def usable_episodes(
    record_mask: np.ndarray, diverged: np.ndarray, obs_sum: np.ndarray, obs_sumsq: np.ndarray
) -> np.ndarray:
    """Which recorded episodes may enter the statistics.

    Args:
        record_mask: (B,) episodes chosen for recording.
        diverged: (B,) diverged episodes.
        obs_sum: (B, D) per-episode sums.
        obs_sumsq: (B, D) per-episode sums of squares.

    Returns:
        (B,) bool: recorded, not diverged, finite sums.
    """
    finite = np.all(np.isfinite(obs_sum), axis=-1) & np.all(np.isfinite(obs_sumsq), axis=-1)
    return np.asarray(record_mask, bool) & ~np.asarray(diverged, bool) & finite


def network_inputs(obs: np.ndarray, stat: RunningStat | None, clip: float = 5.0) -> np.ndarray:
    """Host-side network input of raw observations: normalized and clipped, or raw.

    Args:
        obs: (..., D) raw observations.
        stat: the statistics, or None (no normalization: inputs are the raw observations).
        clip: the clip bound.

    Returns:
        (..., D) float64 network inputs.
    """
    obs = np.asarray(obs, np.float64)
    if stat is None:
        return obs
    return np.clip((obs - stat.mean) / stat.std, -clip, clip)
