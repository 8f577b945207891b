"""A latency histogram in fixed memory: the monitor's processing latency, quantiles within 2%."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["LatencyHistogram"]


class LatencyHistogram:
    """Log-spaced bins from 1 µs to 100 s: quantiles within 2% in fixed memory."""

    def __init__(self) -> None:
        self.edges = np.geomspace(1e-6, 100.0, 931)  # 1.02x per bin
        self.counts = np.zeros(len(self.edges) + 1, dtype=np.int64)

    def add(self, seconds: np.ndarray) -> None:
        self.counts += np.bincount(np.searchsorted(self.edges, seconds), minlength=len(self.counts))

    @property
    def n(self) -> int:
        return int(self.counts.sum())

    def quantile(self, q: float) -> float:
        """Seconds (the upper edge of the bin holding the quantile); nan when empty."""
        n = self.n
        if n == 0:
            return math.nan
        i = int(np.searchsorted(np.cumsum(self.counts), q * n, side="left"))
        return float(self.edges[min(i, len(self.edges) - 1)])
