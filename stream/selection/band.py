"""The band of segment costs the exact optimum (:mod:`stream.selection.optimum`) takes its minima
over: for each end, the costs of the starts in its window, computed a block of ends at a time
(:mod:`stream.selection.window_cost`). Pure numpy."""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
from numpy.typing import NDArray

from stream import jit
from stream.selection.window_cost import SlabFactors, slab_factors, window_costs, window_costs_into

__all__ = ["Band", "needed_columns", "runs"]

_EPOCH_FRAMES = 1 << 13  # ends whose costs share their frames' factors (times from their first)
_PAIRS_PER_BLOCK = 1 << 19  # pairs whose costs are computed at once (a few MB of temporaries each)
_ROWS = 64  # but at least as many ends (fewer make the matrix products slower per pair)
#: Bands of at least this many pairs make their costs' sums in one compiled pass, with numba (about
#: 5 ns a pair less on a 2-core EPYC, paying back numba's import of about 0.5 s).
COMPILED_PAIRS = 100_000_000


class Band:
    """``C[i, j]`` for each end j and the starts of its window (``first[j]`` <= i < j, and a few
    more), as float32 blocks of rows of ends. A block of ends j0 <= j < j1 has one width w (its
    widest window), and row j holds the starts j - w, ..., j - 1 (inf before the first frame;
    the last, neighbours, exactly 0). Kept when the blocks take at most ``keep_bytes``; beyond,
    the levels are run a block of ends at a time, or each level computes its rows again, block by
    block (:mod:`stream.selection.optimum`): the same blocks, so the same numbers.

    The costs come from the factors of an epoch's frames, with times counted from the epoch's
    first start (so the prefix sums stay small whatever the clip's length), a few tiles of ends at
    a time (:func:`stream.selection.window_cost.window_costs`; on a band of at least
    :data:`COMPILED_PAIRS`, with numba, their sums in one compiled pass, the same bits).

    ``first`` (T,) must not decrease (the windows of a bound on R do not: R grows with the end)."""

    def __init__(self, X: NDArray, first: NDArray, keep_bytes: int) -> None:
        self.X, self.T = X, len(X)
        self.first = first
        span = np.arange(self.T) - first  # each end's window
        epoch = max(_EPOCH_FRAMES, 2 * int(span.max(initial=1)))
        self.blocks: list[tuple[int, int, int]] = []  # (j0, j1, w)
        j0 = 1
        while j0 < self.T:
            n = min(4096, epoch - j0 % epoch)  # a block stays in its epoch
            while n > _ROWS and n * int(span[j0 : j0 + n].max()) > _PAIRS_PER_BLOCK:
                n //= 2
            j1 = min(self.T, j0 + n)
            self.blocks.append((j0, j1, int(span[j0:j1].max())))
            j0 = j1
        self.epoch = epoch
        self.origin: dict[int, int] = {}  # each epoch's first start (negative: frames before the clip, zeros)
        for j0, _, w in self.blocks:
            e = j0 // epoch
            self.origin[e] = min(self.origin.get(e, j0 - w), j0 - w)
        self._factors: tuple[int, SlabFactors] | None = None
        self.width = max((w for _, _, w in self.blocks), default=1)
        self.pairs = sum((j1 - j0) * w for j0, j1, w in self.blocks)
        self.block_pairs = max(((j1 - j0) * w for j0, j1, w in self.blocks), default=1)
        self.compiled = jit.AVAILABLE and self.pairs >= COMPILED_PAIRS
        self.kept: list[NDArray] | None = None
        if self.pairs * 4 <= keep_bytes:
            self.kept = [self.costs(*b) for b in self.blocks]
        self._factors = None

    def _slab(self, e: int) -> SlabFactors:
        """The factors of epoch e's frames (the last epoch's kept)."""
        if self._factors is None or self._factors[0] != e:
            o, end = self.origin[e], min(self.T, (e + 1) * self.epoch)
            x = self.X[max(o, 0) : end]
            if o < 0:
                x = np.concatenate([np.zeros((-o, x.shape[1])), x])
            self._factors = (e, slab_factors(x))
        return self._factors[1]

    def costs(
        self, j0: int, j1: int, w: int, c0: int = 0, c1: int | None = None, out: NDArray | None = None
    ) -> NDArray:
        """The block's rows, (j1 - j0, w) float32; with ``c0``, ``c1`` only those columns, written
        into ``out`` (j1 - j0, w) when given (its other columns left as they are)."""
        c1 = w if c1 is None else c1
        f = self._slab(j0 // self.epoch)
        o = self.origin[j0 // self.epoch]
        out = np.empty((j1 - j0, w), dtype=np.float32) if out is None else out
        rows = max(16, w)  # a tile's matrix of ends by starts is (rows, rows + w - 1)
        for t0 in range(j0, j1, rows):
            t1 = min(j1, t0 + rows)
            if self.compiled:
                window_costs_into(f, t0 - o, t1 - o, w, c0, c1, out[t0 - j0 : t1 - j0, c0:c1])
            else:
                out[t0 - j0 : t1 - j0, c0:c1] = window_costs(f, t0 - o, t1 - o, w, c0, c1)
        if j0 < w:  # starts before the first frame
            cols = np.arange(c0, c1)[None, :]
            out[:, c0:c1][cols < (w - np.arange(j0, j1))[:, None]] = np.inf
        return out

    def suffix(self, tail: NDArray, price: float) -> NDArray:
        """``G`` (T,) float64: for each frame j as a key, the least error of the frames after it,
        over the band's segments, when each further key costs ``price`` and the last one's tail is
        ``tail`` (T,): ``G(j) = min(tail(j), min_t C[j, t] + price + G(t))``, the ends taken from
        the last back, each row's starts updated at once (the band must be kept)."""
        assert self.kept is not None
        G = np.array(tail, dtype=np.float64)
        for (j0, j1, w), C in zip(self.blocks[::-1], self.kept[::-1]):
            for t in range(j1 - 1, j0 - 1, -1):
                s = max(0, t - w)
                np.minimum(G[s:t], C[t - j0, s - t + w :] + (G[t] + price), out=G[s:t])
        return G

    def reach(self, last: int) -> int:
        """The ends whose windows can start at or before frame ``last``: those before this."""
        return int(np.searchsorted(self.first, last, side="right"))

    def rows(self, lo: int, hi: int) -> Iterable[tuple[int, int, NDArray]]:
        """(r, w, rows of ends r, r + 1, ..., each of the w starts before it) covering the ends
        ``lo`` <= j < ``hi``."""
        for b, (j0, j1, w) in enumerate(self.blocks):
            if j1 <= lo or j0 >= hi:
                continue
            C = self.kept[b] if self.kept is not None else self.costs(j0, j1, w)
            r = max(lo, j0)
            yield r, w, C[r - j0 : min(hi, j1) - j0]


def needed_columns(
    row: NDArray, lo: int, n: int, columns: tuple[int, int], floor: NDArray, bound: float, chunk: int
) -> list[tuple[int, int]]:
    """The runs of columns (ca, cb) within ``columns`` (c0, c1) a level of the optimum needs for rows
    of n ends of a block: those of the chunks of ``chunk`` columns whose least error at the level
    below (over the starts ``row[lo + c]`` .. ``row[lo + c + n - 1]`` of its columns c, ``row`` that
    level's padded errors) plus their ``floor`` (chunks,) is within ``bound``. Every other chunk's
    sums pass the bound, so no state it could give is kept."""
    c0, c1 = columns
    q0, q1 = c0 // chunk, -(-c1 // chunk)
    span = row[lo + q0 * chunk : lo + q1 * chunk + n - 1]
    bins = np.minimum.reduceat(span, np.arange(0, len(span), chunk))  # starts in bins of a chunk's width
    reach = 1 + (n - 2 + chunk) // chunk  # the bins a chunk's rows take starts from
    bins = np.concatenate([bins, np.full(q1 - q0 + reach - len(bins), np.inf, dtype=bins.dtype)])
    least = bins[: q1 - q0].copy()
    for o in range(1, reach):
        np.minimum(least, bins[o : o + q1 - q0], out=least)
    need = np.flatnonzero(least.astype(np.float64) + floor[q0:q1] <= bound * (1 + 1e-6)) + q0  # float32 rounds
    return [(max(c0, int(q[0]) * chunk), min(c1, (int(q[-1]) + 1) * chunk)) for q in runs(need)]


def runs(indices: NDArray) -> list[NDArray]:
    """Sorted ``indices`` split into runs of consecutive ones (none for none)."""
    return np.split(indices, np.flatnonzero(np.diff(indices) > 1) + 1) if len(indices) else []
