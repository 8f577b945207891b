"""The exact optimum's bound for many keys, from keys at a price (the Lagrangian form of the
programme): for a price p per key, the keys of least ``error + p * count`` over a band of segments
are one pass over its pairs, with no levels; the price is searched for until the count is the one
asked. Those keys' error bounds the optimum's (:mod:`stream.selection.optimum`), and the price is a
key's worth there, which its levels drop states by. With numba the pass is a compiled loop
(:data:`AVAILABLE`); without, the optimum runs the programme on that band instead, as before.

A bound decides only how fast the optimum is, never its keys: any keys' error is one.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from stream import jit
from stream.selection.band import Band

__all__ = ["AVAILABLE", "priced_keys"]

#: Whether the compiled pass is there (:data:`stream.jit.AVAILABLE`).
AVAILABLE = jit.AVAILABLE
#: Prices tried for a count before the nearest count above it is taken, keys dropped to it.
SEARCH_STEPS = 60


def _pass(rows: NDArray, head: NDArray, tail: NDArray, price: float, F: NDArray, N: NDArray, B: NDArray) -> int:
    """One pass at ``price``: ``F[j]`` the least error before and at key j plus the price of its
    keys, ``N[j]`` their count, ``B[j]`` the key before (-1 for none), ends taken in order, the
    first start first among equals; returns the best last key (its tail added)."""
    T, W = rows.shape
    best, at = np.inf, 0
    for j in range(T):
        f, n, b = head[j] + price, 1, -1
        for c in range(W):
            i = j - W + c
            if i >= 0:
                v = F[i] + rows[j, c] + price
                if v < f:
                    f, n, b = v, N[i] + 1, i
        F[j], N[j], B[j] = f, n, b
        if f + tail[j] < best:
            best, at = f + tail[j], j
    return at


def dense_rows(band: Band) -> NDArray:
    """The band's kept costs as one (T, W) float32 array, row j the starts j - W .. j - 1 (inf
    where a block is narrower, and before the first frame)."""
    assert band.kept is not None
    W = band.width
    rows = np.full((band.T, W), np.inf, dtype=np.float32)
    for (j0, j1, w), C in zip(band.blocks, band.kept):
        rows[j0:j1, W - w :] = C
    return rows


def priced_keys(band: Band, head: NDArray, tail: NDArray, k: int) -> tuple[NDArray, float] | None:
    """Keys (k,) of least error at a price over the kept ``band``, and that price; when no price
    gives k keys, those of the nearest count above, the keys closest to both their neighbours
    dropped until k are left. None when even that count is out of reach (more than twice k)."""
    jit.compile_in(globals(), ("_pass",))
    rows = dense_rows(band)
    T = band.T
    F, N, B = np.empty(T), np.empty(T, dtype=np.int64), np.empty(T, dtype=np.int64)
    head, tail = np.asarray(head, dtype=np.float64), np.asarray(tail, dtype=np.float64)
    hi = float(np.min(head + tail)) + 1.0  # at this price one key is best: a second costs more than all
    lo = hi * 1e-12
    above: tuple[float, int] | None = None  # (price, count) of the fewest keys seen above k
    for _ in range(SEARCH_STEPS):  # the count does not grow with the price: halve its range, in ratio
        price = float(np.sqrt(lo * hi))
        count = int(N[_pass(rows, head, tail, price, F, N, B)])
        if count == k:
            break
        if count > k:
            lo, above = price, (price, count) if above is None or count <= above[1] else above
        else:
            hi = price
    else:
        if above is None or above[1] > 2 * k:
            return None
        price = above[0]
    keys = _keys(B, _pass(rows, head, tail, price, F, N, B))
    while len(keys) > k:  # the nearest count above: drop the key closest to both its neighbours
        gap = np.r_[np.inf, keys[2:] - keys[:-2], np.inf]
        keys = np.delete(keys, int(np.argmin(gap)))
    return keys, price


def _keys(B: NDArray, end: int) -> NDArray:
    """The keys traced back from ``end`` by ``B`` (the key before each, -1 for none)."""
    out = [end]
    while B[out[-1]] >= 0:
        out.append(int(B[out[-1]]))
    return np.array(out[::-1], dtype=np.intp)
