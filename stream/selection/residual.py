"""The least-squares residual of a straight line (in time) through a segment's inner frames: a
floor under the segment's cost of linear interpolation (the chord is one such line) that only grows
as the segment takes in more frames, so the exact optimum (:mod:`stream.selection.optimum`) leaves
out every segment, or chunk of segments, whose floor passes its bound. Pure numpy."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from stream.selection.segment_cost import prefix_sums

__all__ = ["Residual", "chunk_floor", "windows"]


class Residual:
    """``R(i, j)``: the least-squares residual of a straight line (in time) through the frames
    strictly between i and j, for arrays of pairs, from prefix sums (times centred on the clip's
    middle, float64), and an allowance for their rounding."""

    def __init__(self, X: NDArray) -> None:
        T = len(X)
        tau = np.arange(T, dtype=np.float64) - (T - 1) / 2.0
        self.p1, self.pt, self.ptt, self.pxx, self.px, self.ptx = prefix_sums(X, tau)
        self.tau = tau

    def __call__(self, i: NDArray, j: NDArray) -> tuple[NDArray, NDArray]:
        """(R, its rounding allowance), each (n,), for pairs ``i`` < ``j`` (n,)."""
        a, b = i + 1, j
        n = self.p1[b] - self.p1[a]
        o = np.where(n > 0, self.tau[np.minimum(a, len(self.tau) - 1)], 0.0)  # times from the first inner frame
        st = (self.pt[b] - self.pt[a]) - n * o
        stt = (self.ptt[b] - self.ptt[a]) - 2.0 * o * (self.pt[b] - self.pt[a]) + n * o * o
        sx = self.px[b] - self.px[a]
        stx = (self.ptx[b] - self.ptx[a]) - o[:, None] * sx
        sxx = self.pxx[b] - self.pxx[a]
        det = n * stt - st * st
        fit = stt * np.einsum("nd,nd->n", sx, sx) - 2.0 * st * np.einsum("nd,nd->n", sx, stx)
        fit += n * np.einsum("nd,nd->n", stx, stx)
        with np.errstate(divide="ignore", invalid="ignore"):
            r = np.where(n >= 3, sxx - fit / det, 0.0)
        # the sums are of up to T numbers: their rounding, relative to what they sum, grows with T
        slack = 1e-9 * (1.0 + len(self.tau) * 1e-6) * (sxx + 1.0)
        return np.maximum(r, 0.0), slack


def windows(residual: Residual, T: int, bound: float) -> NDArray:
    """For every end j, the first start i whose segment can be on a path of error <= ``bound``:
    the least i with R(i, j) <= bound (R only grows as i falls), by bisection for all j at once."""
    j = np.arange(T)
    lo, hi = np.zeros(T, dtype=np.intp), np.maximum(j - 1, 0)  # R(j - 1, j) = 0: hi always fits
    while np.any(lo < hi):
        mid = (lo + hi) // 2
        r, slack = residual(mid, np.maximum(j, mid + 1))
        fits = r - slack <= bound
        hi = np.where(fits, mid, hi)
        lo = np.where(fits, lo, mid + 1)
    return lo


def chunk_floor(residual: Residual, j0: int, j1: int, w: int, chunk: int) -> NDArray:
    """For each chunk of ``chunk`` columns of the block of ends ``j0`` <= j < ``j1`` (starts
    ``j - w + c``), a floor under every cost in it: the residual R of the frames between its
    latest start and the block's first end, which every one of its segments holds (R grows as a
    segment takes in frames), less its rounding allowance. (chunks,) float64."""
    latest = (j1 - 1) - w + np.minimum(np.arange(1, -(-w // chunk) + 1) * chunk, w) - 1
    apart = latest + 1 < j0
    floor = np.zeros(len(latest))
    if np.any(apart):
        r, slack = residual(latest[apart], np.full(int(apart.sum()), j0))
        floor[apart] = np.maximum(r - slack, 0.0)
    return floor
