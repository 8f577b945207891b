"""The exact optimum: the k keyframes of least total squared linear-interpolation error, for clips
of any length, in bounded memory. Pure numpy.

The dynamic programme is the one of Perez and Vidal (1994): with ``C[i, j]`` the squared error of
the frames between keys i and j rebuilt by interpolating linearly between them
(:mod:`stream.selection.segment_cost`), ``E_1[j]`` the error of the frames before j holding its
pose, ``E_m[j] = min_i E_(m-1)[i] + C[i, j]``, and the best k-key error ``min_j E_k[j] +
tail(j)``. Done over every pair that is O(k T^2) time and a T x T table; here it is restricted,
exactly, to the pairs that can be on an optimal path:

- A segment's error is at least the least-squares residual of a straight line through its inner
  frames (``R[i, j]``: the chord is one such line), and that residual only grows as the segment
  takes in more frames. So a segment on an optimal path for k keys has ``R[i, j] <= cost_k``,
  and for each end j the starts that can be are a window ``[w(j), j)``.
- An upper bound of ``cost_k`` is the error of real keys: for few keys on a long clip (counts up
  to :data:`GRID_COUNTS`), the best on a grid, moved near where they are
  (:mod:`stream.selection.grid_bound`); otherwise the programme itself on a first, narrow band of
  windows, and if a window that bound allows is not within it, the programme runs again.
- As the levels go, the states no path asked for can go through are dropped: an error past the
  bound, a key too early to reach a last key (whose held tail is within the bound) with the keys
  left, or, after a first band, an error that with the least error after it at the first band's
  price of a key passes the bound (:func:`_run`, :func:`_suffix`).

The band's costs come a tile of ends at a time from two matrix products, read in rows of ends
through strided views (:mod:`stream.selection.window_cost`), each epoch's frames with times counted
from its first start (so the prefix sums stay small whatever the clip's length), and are kept as
float32 as the earlier table was; the minimum over a window is taken in float32 as it was, first
index first, so the answer is the earlier implementation's, key for key (tested on every shared
clip). The poses are turned onto the directions they span first, which changes no cost. Memory is
the band (each block of ends as wide as its widest window, float32) and one small back-pointer per
level and frame (the offset to the previous key); when those would pass
:data:`BACK_POINTER_BYTES`, only every s-th level's errors are kept and the levels between are
recomputed as the keys are traced back. Time is O(P D + k P') for the band's P pairs and the P'
that the levels keep; few keys on a long clip make P most of the T^2 / 2 pairs. A band past
:data:`BAND_BYTES` is not kept: its blocks are computed one at a time, each once for every level
when every level's errors fit in :data:`BACK_POINTER_BYTES` (:func:`_by_block`, which computes only
the chunks of a block a level can keep a state from), otherwise again at each level.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from numpy.lib.stride_tricks import as_strided
from numpy.typing import NDArray

from stream.selection import priced
from stream.selection.band import Band, needed_columns, runs
from stream.selection.grid_bound import GRID_KEYS, grid_upper
from stream.selection.interpolation import total_squared_error
from stream.selection.residual import Residual, chunk_floor, windows
from stream.selection.segment_cost import held, prefix_sums

__all__ = ["BACK_POINTER_BYTES", "BAND_BYTES", "MAX_OPTIMAL_FRAMES", "OptimalPath", "optimal", "optimal_path"]

#: The longest clip the optimum takes (beyond, one line says so).
MAX_OPTIMAL_FRAMES = 1_000_000
#: Back-pointers kept in memory before levels are recomputed instead (see the module docstring).
BACK_POINTER_BYTES = 256 << 20
#: The band of segment costs kept in memory before each level computes its rows again instead.
BAND_BYTES = 512 << 20
#: Keys on a grid of :data:`GRID_KEYS` frames, moved near where they are, bound the optimum of few keys
#: on a long clip, counts up to this (beyond, the programme on a narrow band bounds it).
GRID_COUNTS = 64
#: Clips longer than this take their first bound for many keys from keys at a price, with numba
#: (:mod:`stream.selection.priced`), not from the programme on a first band, whose 4 T^2 sums
#: grow past numba's import (on 4,593 frames the band took 0.19 s in all, the price 0.55).
PRICED_FRAMES = 10_000
#: Columns of a block of the band whose costs are computed, or left out, together (:func:`_by_block`).
CHUNK = 512


def _flat(positions: NDArray) -> NDArray:
    """(T, D) poses, centred: smaller numbers in the prefix sums."""
    X = np.asarray(positions, dtype=np.float64)
    X = X.reshape(len(X), -1)
    return X - X.mean(axis=0)


def _spanned(X: NDArray) -> NDArray:
    """Poses ``X`` (T, D) turned onto the directions they span: a rotation leaves every distance,
    so every cost, as it was (to rounding), and the directions no frame moves in (joints that
    coincide, as end sites and their bones do in many rigs) are dropped, so every product is over
    fewer numbers. The errors reported are the unturned poses'."""
    if len(X) <= X.shape[1]:
        return X
    scale, turn = np.linalg.eigh(X.T @ X)
    spanned = scale > scale[-1] * 1e-12  # beyond the rounding of a direction no frame moves in
    return X @ turn[:, spanned]


def _level(E: NDArray, band: Band, lo: int, hi: int, out_off: NDArray | None) -> NDArray:
    """``E_m`` from ``E = E_(m-1)`` (T,) float32 over the band: the minimum over each end's starts
    (first start first), for ends ``lo`` <= j < ``hi`` (inf elsewhere); the offsets to the chosen
    starts into ``out_off``."""
    pad = band.width
    inf = np.full(pad, np.inf, dtype=np.float32)
    padded = np.concatenate([inf, E, inf])
    item = padded.strides[0]
    windows = as_strided(padded, shape=(band.T + pad, pad), strides=(item, item), writeable=False)  # E[q - pad + c]
    new = np.full(band.T, np.inf, dtype=np.float32)
    buffer = np.empty(band.block_pairs, dtype=np.float32)  # one block's sums, reused: no page faults a block
    for r, w, C in band.rows(lo, hi):
        n = len(C)
        new[r : r + n], a = _least(windows[r + pad - w : r + pad - w + n, :w], C, buffer)  # E[j - w + c] + C[j, c]
        if out_off is not None:
            out_off[r : r + n] = w - a
    return new


def _least(windows: NDArray, C: NDArray, buffer: NDArray) -> tuple[NDArray, NDArray]:
    """Each row's least ``windows + C`` (n, w), float32, the first column of the least first, and
    those columns (n,); the sums are made in ``buffer`` (at least n * w)."""
    n, w = C.shape
    vals = buffer[: n * w].reshape(n, w)
    np.add(windows, C, out=vals)
    a = np.argmin(vals, axis=1)
    return vals.ravel()[np.arange(0, n * w, w) + a], a


class _Trace:
    """The back-pointers of every level (each frame's offset to the previous key), or, when they
    would not fit in :data:`BACK_POINTER_BYTES`, every s-th level's errors to recompute them from."""

    def __init__(self, band: Band, k_max: int) -> None:
        T = band.T
        self.band, self.T = band, T
        self.dtype = np.uint16 if band.width < 2**16 else np.uint32
        per_level = T * np.dtype(self.dtype).itemsize
        fits = (k_max + 1) * per_level <= BACK_POINTER_BYTES
        self.every = 0 if fits else max(2, math.isqrt(k_max))
        self.off = np.zeros((k_max + 1, T), dtype=self.dtype) if fits else None
        self.saved: dict[int, NDArray] = {}
        self.ends: dict[int, tuple[int, int]] = {}  # each level's ends computed: lo <= j < hi
        self.bounds: NDArray | None = None  # each level's states above it are dropped
        self.low = np.zeros(k_max + 1, dtype=np.intp)  # and those before it
        self.suffix: tuple[NDArray, NDArray] | None = None  # (G, allow): and those past allow[m] - G

    def level(self, m: int, E: NDArray, lo: int, hi: int) -> NDArray:
        """E_m from E_(m-1) for the ends ``lo`` <= j < ``hi``, keeping what the trace needs."""
        self.ends[m] = lo, hi
        return _level(E, self.band, lo, hi, None if self.off is None else self.off[m])

    def prune(self, m: int, E: NDArray) -> None:
        """Drop level m's states that no path asked for can go through (see :func:`_run`)."""
        E[: self.low[m]] = np.inf
        if self.bounds is not None:
            E[E > self.bounds[m]] = np.inf
        if self.suffix is not None:
            G, allow = self.suffix
            E[E > allow[m] - G] = np.inf

    def keep(self, m: int, E: NDArray) -> None:
        """Level m's errors as the next level takes them: the first level's and every s-th one's."""
        if self.every and (m == 1 or m % self.every == 0):
            self.saved[m] = E

    def keys(self, k: int, end: int) -> NDArray:
        """The keys of the best k-key path ending at ``end``, traced back."""
        out = [end]
        if self.off is not None:
            for level in range(k, 1, -1):
                out.append(out[-1] - int(self.off[level, out[-1]]))
            return np.array(out[::-1], dtype=np.intp)
        m = k
        while m > 1:  # the levels above the last one kept below m, recomputed with their offsets
            base = max(b for b in self.saved if b < m)
            rows = np.zeros((m - base + 1, self.T), dtype=self.dtype)
            E = self.saved[base]
            for level in range(base + 1, m + 1):
                if level > base + 1:
                    self.prune(level - 1, E)
                E = _level(E, self.band, *self.ends[level], rows[level - base])
            for level in range(m, base, -1):
                out.append(out[-1] - int(rows[level - base, out[-1]]))
            m = base
        return np.array(out[::-1], dtype=np.intp)


@dataclass(frozen=True)
class OptimalPath:
    """The exact optima: ``cost[k]`` the least total squared error with k keys (index 0 unused;
    NaN for a count that was not asked for), ``keys(k)`` those keys; ``cost_to_end[k]`` and
    ``keys(k, to_end=True)`` the same with the last frame a key."""

    cost: NDArray
    cost_to_end: NDArray
    last: NDArray  # (k_max + 1,) best last key with m keys
    counts: tuple[int, ...]  # the counts that are exact
    ends_exact: bool  # whether the key sets that end at the last frame are exact too
    trace: _Trace

    def keys(self, k: int, to_end: bool = False) -> NDArray:
        k = min(k, len(self.cost) - 1)
        if k not in self.counts:
            raise ValueError(f"the optimum was computed for {len(self.counts)} key counts, not for {k}")
        if to_end and not self.ends_exact:
            raise ValueError("the optimum was computed without the key sets that end at the last frame")
        return self.trace.keys(k, self.trace.T - 1 if to_end else int(self.last[k]))


def _run(
    band: Band,
    head: NDArray,
    tail: NDArray,
    k_max: int,
    bounds: NDArray | None = None,
    residual: Residual | None = None,
    suffix: tuple[NDArray, NDArray] | None = None,
) -> tuple[NDArray, NDArray, NDArray, _Trace]:
    """The programme over a band: (cost, cost_to_end, last), each (k_max + 1,), and its trace.

    With ``bounds`` (k_max + 1,; each count's bound, no smaller for fewer keys), the states no path
    asked for can go through are dropped as the levels go: a level m's states whose error passes
    ``bounds[m]``; and those too early to reach the end with the keys left: a last key j has
    ``tail(j) <= bounds[1]``, so it is at or after ``L_0``, the first such frame, and a key r keys
    before it at or after ``L_r = first(L_(r-1))`` (a window's start does not decrease with its
    end), so level m's states start at ``L_(k_max - m)``. With ``suffix`` (G, allow): also those
    whose error passes ``allow[m] - G`` (:func:`_suffix`). The next level's ends start after the
    first state kept and stop where the windows of the last state kept end."""
    T = band.T
    trace = _Trace(band, k_max)
    trace.suffix = suffix
    if bounds is not None:
        trace.bounds = bounds
        ends = np.flatnonzero(tail <= bounds[1])  # the frames a last key can be
        low = [int(ends[0]) if len(ends) else T - 1]
        while len(low) < k_max:
            low.append(int(band.first[low[-1]]))
        trace.low[1:] = low[::-1]  # level m: L_(k_max - m)
    cost = np.full(k_max + 1, np.inf)
    to_end = np.full(k_max + 1, np.inf)
    last = np.zeros(k_max + 1, dtype=np.intp)
    if bounds is not None and residual is not None and band.kept is None and trace.off is not None:
        if (k_max + 1) * (T + 2 * band.width) * 4 <= BACK_POINTER_BYTES:  # every level's errors fit
            _by_block(band, head, tail, trace, residual, cost, to_end, last)
            return cost, to_end, last, trace
    E = head.astype(np.float32)
    lo, hi = 0, T
    for m in range(1, k_max + 1):
        if m > 1:
            E = trace.level(m, E, max(m - 1, int(trace.low[m]), lo), hi)
        total = E.astype(np.float64) + tail
        last[m] = int(np.argmin(total))
        cost[m] = float(total[last[m]])
        to_end[m] = float(E[T - 1])
        if bounds is not None:
            trace.prune(m, E)
            kept = np.flatnonzero(np.isfinite(E))
            lo, hi = (int(kept[0]) + 1, band.reach(int(kept[-1]))) if len(kept) else (T, m + 1)
        trace.keep(m, E)
    return cost, to_end, last, trace


def _by_block(
    band: Band,
    head: NDArray,
    tail: NDArray,
    trace: _Trace,
    residual: Residual,
    cost: NDArray,
    to_end: NDArray,
    last: NDArray,
) -> None:
    """:func:`_run`'s levels with ``bounds``, a block of ends at a time: each block's costs computed
    once for every level (levels 2, 3, ... in turn: a row's starts are earlier ends, whose errors at
    the level below are all known by then), where a level computing its rows again would compute
    the band k times. The same sums and minima (first start first) give the same errors, and the
    same back-pointers for every state kept. A block's columns whose starts no row finds a state
    kept at the level below (every start before that level's first one kept, or after its last) are
    left out of that level's sums, and so is every chunk of :data:`CHUNK` columns whose least
    possible sum passes the level's bound (:func:`stream.selection.band.needed_columns`): its costs
    are computed only when a level needs them. Fills ``cost``, ``to_end`` and ``last`` (k_max + 1,)."""
    T, k_max, pad = band.T, len(cost) - 1, band.width
    off, bounds = trace.off, trace.bounds
    assert off is not None and bounds is not None
    padded = np.full((k_max + 1, T + 2 * pad), np.inf, dtype=np.float32)
    E = padded[:, pad : pad + T]  # E[m]: level m's errors, states dropped
    item = padded.strides[1]
    first, final = np.full(k_max + 1, T), np.full(k_max + 1, -1)  # each level's first and last state kept
    E[1] = head  # as float32, as _run's first level
    total = E[1].astype(np.float64) + tail
    last[1] = int(np.argmin(total))
    cost[1], to_end[1] = float(total[last[1]]), float(E[1, T - 1])
    trace.prune(1, E[1])
    kept = np.flatnonzero(np.isfinite(E[1]))
    first[1], final[1] = (kept[0], kept[-1]) if len(kept) else (T, -1)
    buffer, costs = np.empty(band.block_pairs, dtype=np.float32), np.empty(band.block_pairs, dtype=np.float32)
    for j0, j1, w in band.blocks:
        C = costs[: (j1 - j0) * w].reshape(j1 - j0, w)
        done = np.zeros(-(-w // CHUNK), dtype=bool)  # the chunks of columns computed
        floor = chunk_floor(residual, j0, j1, w, CHUNK)
        for m in range(2, k_max + 1):
            r = max(j0, m - 1, int(trace.low[m]))
            c0, c1 = max(0, first[m - 1] - (j1 - 1) + w), min(w, final[m - 1] - r + w + 1)
            if r >= j1 or c0 >= c1:
                continue
            n = j1 - r
            bound = bounds[m] - (float(tail[r:j1].min()) if m == k_max else 0.0)  # the last key's tail to come
            new = None
            for ca, cb in needed_columns(padded[m - 1], r - w + pad, n, (c0, c1), floor, bound, CHUNK):
                todo = np.flatnonzero(~done[ca // CHUNK : -(-cb // CHUNK)]) + ca // CHUNK
                for run in runs(todo):
                    # a run of chunks at once: a wider product is faster per pair
                    band.costs(j0, j1, w, int(run[0]) * CHUNK, min(w, (int(run[-1]) + 1) * CHUNK), out=C)
                    done[run] = True
                windows = as_strided(padded[m - 1, r + pad - w + ca :], shape=(n, cb - ca), strides=(item, item))
                least, a = _least(windows, C[r - j0 :, ca:cb], buffer)
                if new is None:
                    new, at = least, a + ca
                else:  # a later start only where strictly less: the first start of the least first
                    better = least < new
                    new[better], at[better] = least[better], a[better] + ca
            if new is None:
                continue
            off[m, r:j1] = w - at
            sums = new.astype(np.float64) + tail[r:j1]
            best = int(np.argmin(sums))
            if sums[best] < cost[m]:
                cost[m], last[m] = float(sums[best]), r + best
            if j1 == T:
                to_end[m] = float(new[-1])
            new[new > bounds[m]] = np.inf
            E[m, r:j1] = new
            kept = np.flatnonzero(np.isfinite(new))
            if len(kept):
                first[m], final[m] = min(first[m], r + kept[0]), r + kept[-1]


def _priced_upper(
    X: NDArray, band: Band, head: NDArray, tail: NDArray, wanted: tuple[int, ...], to_end: bool
) -> tuple[dict[int, float], float] | None:
    """Each count's bound from keys at a price on the (kept) ``band`` (:func:`priced_keys`), with
    ``to_end`` the larger of theirs and theirs with the last key moved to the last frame, and the
    price of the most keys; None without numba, or when a count is out of the prices' reach."""
    if not priced.AVAILABLE or band.kept is None or wanted[0] < 2:
        return None
    upper, price = {}, 0.0
    for c in wanted:
        found = priced.priced_keys(band, head, tail, c)
        if found is None:
            return None
        keys, price = found
        upper[c] = total_squared_error(X, keys)
        if to_end:
            upper[c] = max(upper[c], total_squared_error(X, np.r_[keys[:-1], len(X) - 1]))
    return upper, price


def _suffix(band: Band, tail: NDArray, price: float, upper: dict[int, float], k_max: int) -> tuple[NDArray, NDArray]:
    """(G, allow) that drop the states no path asked for can go through, by the keys' price: with
    ``G(j)`` the least error after a key j when every further key costs ``price``
    (:meth:`Band.suffix`), a path's error after j with r more keys is at least ``G(j) - price r``,
    so a level m state j on a path of c keys within ``upper[c]`` has ``E_m(j) <= upper[c] + price
    (c - m) - G(j)``: ``allow[m]`` (k_max + 1,) is the largest of those over the counts asked."""
    G = band.suffix(tail, price)
    allow = np.full(k_max + 1, -np.inf)
    for c, u in upper.items():
        m = np.arange(1, c + 1)
        allow[1 : c + 1] = np.maximum(allow[1 : c + 1], u + price * (c - m))
    return G, allow


def optimal_path(
    positions: NDArray, k_max: int, counts: Iterable[int] | None = None, first: bool = False, to_end: bool = True
) -> OptimalPath:
    """Exact optima for the key ``counts`` asked (default every count 1..``k_max``), each at most T;
    with ``first``, among the key sets that start at the first frame (``keys(k, to_end=True)``:
    that end at the last too). Without ``to_end``, only the key sets that end anywhere are exact
    (``cost_to_end`` is NaN and ``keys(k, to_end=True)`` refuses): their bound is then their own,
    tighter, so fewer segments are looked at.

    ``positions`` (T, J, 3) (or (T, D)). The fewer and the larger the counts, the narrower the band
    of segments the programme looks at: a count of 1 or 2 on a long clip looks at every pair."""
    T = len(positions)
    if T > MAX_OPTIMAL_FRAMES:
        raise ValueError(f"{T} frames: the exact optimum takes clips of at most {MAX_OPTIMAL_FRAMES:,} frames")
    k_max = max(1, min(int(k_max), T))
    wanted = tuple(sorted({min(max(1, int(c)), T) for c in (counts if counts is not None else range(1, k_max + 1))}))
    k_max = max(k_max, wanted[-1]) if wanted else k_max
    poses = _flat(positions)
    X = _spanned(poses)
    tau = np.arange(T, dtype=np.float64)
    prefix = prefix_sums(X, tau)
    j = np.arange(T)
    head = held(prefix, np.zeros(T, dtype=np.intp), j, X)  # frames before key j hold its pose
    if first:  # the first key is the first frame
        head = np.where(j == 0, 0.0, np.inf)
    tail = held(prefix, j + 1, np.full(T, T), X)  # and after it
    residual = Residual(X)
    # a first bound on each count's error, from the errors of real keys (with float32's rounding:
    # no optimal path for a count asked, ending anywhere or at the last frame, costs more)
    narrow: NDArray | None = None  # the first band's windows, when the programme bounds itself
    price: float | None = None
    if wanted[-1] <= GRID_COUNTS and T > 2 * GRID_KEYS:
        # few keys on a long clip: a first band would be wide; keys on a grid bound them for less
        upper = grid_upper(X, prefix, head, tail, wanted, to_end)
    else:  # the programme itself on a first band, a few mean key intervals of the fewest keys wide
        narrow = np.maximum(j - min(max(T - 1, 1), max(16, 4 * math.ceil(T / wanted[0]))), 0)
        first_band = Band(X, narrow, BAND_BYTES)
        found = _priced_upper(X, first_band, head, tail, wanted, to_end) if T > PRICED_FRAMES else None
        if found is not None:  # keys at a price on that band: no programme run on it
            upper, price = found
            narrow = None  # the second run is the only one
        else:
            cost, ends, last, trace = _run(first_band, head, tail, k_max)
            upper = {c: max(cost[c], ends[c]) if to_end else cost[c] for c in wanted}
            price = max(cost[k_max - 1] - cost[k_max], 0.0) if k_max > 1 else None  # a key's worth there
        del first_band
    upper = {c: u * (1 + 1e-3) + 1e-9 for c, u in upper.items()}
    # the starts each end's segment can have within that bound, the least kept for later ends too
    w = np.minimum.accumulate(windows(residual, T, max(upper.values()))[::-1])[::-1]
    if narrow is None or np.any(w < narrow):  # a segment the first band left out may be on an optimal path
        # level m's states on an optimal path of a count c >= m cost at most that count's bound
        bounds = np.array([max(u for c, u in upper.items() if c >= m) for m in range(k_max + 1)])
        trace = None  # type: ignore[assignment]  # the first band: not held beside the second
        band = Band(X, w, BAND_BYTES)
        suffix = None if price is None or band.kept is None else _suffix(band, tail, price, upper, k_max)
        cost, ends, last, trace = _run(band, head, tail, k_max, bounds, residual, suffix)
    # each count's error in float64 from its keys (the programme's sums are float32's)
    exact, exact_end = np.full(k_max + 1, np.nan), np.full(k_max + 1, np.nan)
    for c in wanted:
        exact[c] = total_squared_error(poses, trace.keys(c, int(last[c])))
        if to_end:
            exact_end[c] = total_squared_error(poses, trace.keys(c, T - 1))
    return OptimalPath(exact, exact_end, last, wanted, to_end, trace)


def optimal(positions: NDArray, k: int, ends: bool = False) -> NDArray:
    """The exact k keys of least total squared reconstruction error; with ``ends``, of the key sets
    that hold the first and the last frame (k >= 2; a one-frame clip has the one key)."""
    if not ends or len(positions) <= 1:
        return optimal_path(positions, k, counts=[k], to_end=False).keys(k)
    k = max(2, int(k))
    return optimal_path(positions, k, counts=[k], first=True).keys(k, to_end=True)
