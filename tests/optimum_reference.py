"""The exact optimum as it was first written (a T x T float32 table of every segment's cost, then
the dynamic programme over all of it): the reference the banded one (stream.selection.optimum) is
tested against, key for key. O(k T^2) time and T^2 memory: for tests on clips of up to 16,000 frames."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from stream.selection.segment_cost import factors, held, pair_costs, prefix_sums


def _flat(positions: NDArray) -> NDArray:
    X = np.asarray(positions, dtype=np.float64)
    X = X.reshape(len(X), -1)
    return X - X.mean(axis=0)


def reference_path(positions: NDArray, k_max: int, block: int = 512):
    """(cost (k_max + 1,), cost_to_end, keys(k) -> NDArray) by the full table."""
    T = len(positions)
    assert T <= 16_000, "the table is T^2 float32"
    k_max = max(1, min(int(k_max), T))
    X = _flat(positions)
    tau = np.arange(T, dtype=np.float64)
    prefix = prefix_sums(X, tau)
    f = factors(X, tau, prefix, np.arange(T))
    CT = np.empty((T, T), dtype=np.float32)
    for r in range(0, T, block):
        rows = slice(r, r + block)
        C = pair_costs(f.left[rows], f.scal[rows], f.right, f.right2, f.cscal)
        i = np.arange(T)[rows]
        ok = i + 1 < T
        C[np.flatnonzero(ok), i[ok] + 1] = 0.0
        CT[:, r : r + block] = C.T
    j = np.arange(T)
    head = held(prefix, np.zeros(T, dtype=np.intp), j, X)
    tail = held(prefix, j + 1, np.full(T, T), X)
    cost = np.full(k_max + 1, np.inf)
    to_end = np.full(k_max + 1, np.inf)
    last = np.zeros(k_max + 1, dtype=np.intp)
    arg = np.zeros((k_max + 1, T), dtype=np.int32)
    E = head.astype(np.float32)
    for m in range(1, k_max + 1):
        if m > 1:
            new = np.full(T, np.inf, dtype=np.float32)
            for r in range(m - 1, T, block):
                hi = min(r + block, T)
                vals = CT[r:hi, :hi] + E[None, :hi]
                a = np.argmin(vals, axis=1)
                arg[m, r:hi] = a
                new[r:hi] = vals[np.arange(hi - r), a]
            E = new
        total = E.astype(np.float64) + tail
        last[m] = int(np.argmin(total))
        cost[m] = float(total[last[m]])
        to_end[m] = float(E[T - 1])

    def keys(k: int, end: bool = False) -> NDArray:
        out = [T - 1 if end else int(last[k])]
        for m in range(k, 1, -1):
            out.append(int(arg[m, out[-1]]))
        return np.array(out[::-1], dtype=np.intp)

    return cost, to_end, keys
