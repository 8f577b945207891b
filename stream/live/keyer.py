"""Online keyframe selection by least reconstruction error: a Lagrangian dynamic programme
with bounded delay. Pure numpy, no clock or I/O.

Offline, the exact k keys minimising the squared error of the linear
reconstruction come from :func:`stream.selection.selectors.optimal_path`. Live, k is not
known; instead each key costs ``key_cost`` (the Lagrangian of the k-key
problem), and the selector minimises ``squared error + key_cost x keys``. For
the count it ends up with, a solution of that relaxation is the exact
k-key optimum; the live version departs from it only through its bounded
delay:

- ``F[t]`` is the least cost of the motion so far with a key at frame t:
  ``F[t] = key_cost + min_b F[b] + C(b, t)``, over the frames b at most
  ``max_span`` frames back, and always the previous one (across a long gap)
  (``C`` from :mod:`stream.selection.segment_cost`, as offline). Before the first key is committed, frames before t may
  instead hold t's pose (as the reconstruction does before its first key).
- The best path to the newest frame says which frames are keys. Its first key
  after the last committed one is committed (emitted) once it is
  ``commit_after`` frames old: the delay bound. Paths that skip it are then
  dropped; the survivors keep their costs (their best path already went
  through it). A path whose first key was due and not committed is not
  extended (its key could no longer be emitted in time), so no key is later
  than the bound (plus the frames lost just before its deadline, if any).
- At the end of the stream, the best path to the last frame is emitted whole.

Frames are placed in time by their ``seq``, so lost frames are handled: a gap is
interpolated across like the frames around it.

Keys are taken from every ``stride``-th frame (the candidates; every frame
still counts in the error): at 120 Hz, neighbouring frames are near
duplicates, and the work per frame falls with the square of the stride.

The recursion is sequential in t: :meth:`Keyer.push` computes every segment cost
a chunk needs as one matrix product (each candidate's factors are computed
once, when it arrives), then takes one vectorised minimum per candidate.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from stream.selection.segment_cost import Prefix, factors, held, pair_costs, prefix_sums

__all__ = ["Keyer"]

_CHUNK = 64
_NEVER = np.iinfo(np.int64).max


class Keyer:
    """Online least-error keys of a (T, D) pose stream (D = 3 x joints, file units).

    ``key_cost`` in squared file units; ``commit_after`` and ``max_span`` in frames;
    candidates are the frames whose ``seq`` is a multiple of ``stride`` (and the
    last frame); the recursion runs once per ``group`` frames. :meth:`push` and
    :meth:`flush` return ``(key_seq, decided_seq)`` pairs, keys in increasing order;
    ``decided_seq`` is the frame whose arrival emitted the key: without lost frames, at
    most ``commit_after + stride - 1 + group`` after it.
    """

    def __init__(
        self, n_dims: int, key_cost: float, commit_after: int, max_span: int, stride: int = 1, group: int = 1
    ) -> None:
        if not key_cost > 0 or commit_after < 1 or max_span <= commit_after or stride < 1 or group < 1:
            raise ValueError(
                "key_cost must be positive, commit_after >= 1, max_span > commit_after, stride and group >= 1"
            )
        self.group = int(group)
        self._pending: list[tuple[NDArray, NDArray]] = []
        self.key_cost = float(key_cost)
        self.commit_after = int(commit_after)
        self.max_span = int(max_span)
        self.stride = int(stride)
        self.D = D = int(n_dims)
        cap = 2 * (self.max_span + self.commit_after + self.stride + _CHUNK) + 8
        # every frame: its seq, pose (relative to the origin pose), time, and prefix sums over rows
        self._seq = np.zeros(cap, dtype=np.int64)
        self._x = np.zeros((cap, D))
        self._tau = np.zeros(cap)  # seq - origin seq
        self._p1 = np.zeros(cap + 1)  # P[p] = sum over rows < p
        self._pt = np.zeros(cap + 1)
        self._ptt = np.zeros(cap + 1)
        self._pxx = np.zeros(cap + 1)
        self._px = np.zeros((cap + 1, D))
        self._ptx = np.zeros((cap + 1, D))
        self._n = 0
        # candidate frames (nodes): their row, the factors of their segment costs (the fields of
        # stream.selection.segment_cost.Factors), the recursion
        ncap = cap // self.stride + 2 * _CHUNK + 2
        self._row = np.zeros(ncap, dtype=np.int64)
        self._left = np.zeros((ncap, 3 * D))
        self._scal = np.zeros((ncap, 8))
        self._right = np.zeros((ncap, 3 * D))
        self._right2 = np.zeros((ncap, 2, D))
        self._cscal = np.zeros((ncap, 8))  # tau_t, p1, pt, ptt, pxx at t+1, ptx.x_t, px.x_t, |x_t|^2
        self._F = np.full(ncap, np.inf)  # least cost with a key at the node
        self._bp = np.full(ncap, -1, dtype=np.int64)  # previous key's node; -1: held from the start
        self._anc = np.zeros(ncap, dtype=np.int64)  # first key after the committed one on its path
        self._aseq = np.zeros(ncap, dtype=np.int64)  # ... and its seq
        self._nn = 0
        self._root = -1  # node of the last committed key; -1: none yet
        self._origin: tuple[int, NDArray] | None = None  # (seq, pose) the rows are relative to
        self._prev: int | None = None  # seq of the previous candidate handled
        self.committed = 0

    # -- storage ------------------------------------------------------------------------------

    def _append(self, x: NDArray, seq: NDArray) -> tuple[int, int]:
        m = len(x)
        if self._n + m > len(self._seq) or self._nn + m > len(self._row):
            self._compact()
        if self._origin is None:
            self._origin = (int(seq[0]), x[0].copy())
        lo, hi = self._n, self._n + m
        s0, x0 = self._origin
        xr = x - x0
        tau = (seq - s0).astype(np.float64)
        self._seq[lo:hi] = seq
        self._x[lo:hi] = xr
        self._tau[lo:hi] = tau
        for total, chunk in zip(self._prefix(), prefix_sums(xr, tau)):  # the running sums go on
            total[lo + 1 : hi + 1] = total[lo] + chunk[1:]
        self._n = hi
        return lo, hi

    def _prefix(self) -> Prefix:
        return Prefix(self._p1, self._pt, self._ptt, self._pxx, self._px, self._ptx)

    def _add_nodes(self, rows: NDArray) -> tuple[int, int]:
        """Make frames ``rows`` candidates: their cost factors, computed once."""
        lo, hi = self._nn, self._nn + len(rows)
        f = factors(self._x, self._tau, self._prefix(), rows)
        self._left[lo:hi], self._scal[lo:hi], self._right[lo:hi] = f.left, f.scal, f.right
        self._right2[lo:hi], self._cscal[lo:hi] = f.right2, f.cscal
        self._row[lo:hi] = rows
        self._F[lo:hi] = np.inf
        self._bp[lo:hi] = -1
        self._nn = hi
        return lo, hi

    def _compact(self) -> None:
        """Drop what no path can reach any more (before the committed key); re-origin."""
        if self._root < 0:
            keep_node = keep_row = 0  # the frames before the first key still count (held)
        else:
            keep_node, keep_row = self._root, int(self._row[self._root])
        assert self._origin is not None  # rows are stored relative to it
        seq, x = self._seq[keep_row : self._n].copy(), self._x[keep_row : self._n] + self._origin[1]
        nodes = slice(keep_node, self._nn)
        rows = self._row[nodes] - keep_row
        F, bp, anc = self._F[nodes].copy(), self._bp[nodes] - keep_node, self._anc[nodes] - keep_node
        aseq = self._aseq[nodes].copy()
        if len(seq) + _CHUNK > len(self._seq) or len(rows) + _CHUNK > len(self._row):
            raise RuntimeError("keyer buffer overflow")  # cannot happen: rows since the root are bounded
        self._n, self._nn, self._origin = 0, 0, None
        if len(seq):
            self._append(x, seq)
            self._add_nodes(rows)
        k = len(rows)
        self._F[:k], self._bp[:k], self._anc[:k], self._aseq[:k] = F, np.where(bp < 0, -1, bp), anc, aseq
        if self._root >= 0:
            self._root -= keep_node

    # -- costs ----------------------------------------------------------------------------------

    def _costs(self, b: slice, t: slice) -> NDArray:
        """C[b, t] (nodes b and t): squared error of the frames from node b's to node t's
        interpolated linearly between them (:func:`stream.selection.segment_cost.pair_costs`)."""
        return pair_costs(self._left[b], self._scal[b], self._right[t], self._right2[t], self._cscal[t])

    def _head(self, t: NDArray) -> NDArray:
        """Squared error of the frames before row t holding its pose: (len(t),)."""
        return held(self._prefix(), np.zeros(len(t), dtype=np.intp), t, self._x[t])

    # -- the recursion ------------------------------------------------------------------------

    def push(self, x: NDArray, seq: NDArray) -> list[tuple[int, int]]:
        """Frames (m, D) with increasing ``seq`` (m,). Returns the keys committed.

        The recursion runs on whole groups of ``group`` frames (by ``seq // group``), when
        the first frame of a later group arrives; that frame is the keys' ``decided_seq``.
        So the keys and their ``decided_seq`` do not depend on how frames are batched.
        """
        x = np.asarray(x, dtype=np.float64).reshape(len(x), self.D)
        seq = np.asarray(seq, dtype=np.int64)
        if not len(seq):
            return []
        if self._pending and seq[-1] // self.group == self._pending[-1][1][0] // self.group:
            self._pending.append((x, seq))  # the group is not complete yet
            return []
        if self._pending:
            x = np.concatenate([p[0] for p in self._pending] + [x])
            seq = np.concatenate([p[1] for p in self._pending] + [seq])
        g = seq // self.group
        ready = int(np.searchsorted(g, g[-1]))  # frames of complete groups
        self._pending = [(x[ready:], seq[ready:])] if ready < len(seq) else []
        if ready == 0:
            return []
        out: list[tuple[int, int]] = []
        for c in range(0, ready, _CHUNK):
            hi = min(c + _CHUNK, ready)
            out += self._push(x[c:hi], seq[c:hi])
        # each key is emitted when the group after its deciding frame's begins
        return [(key, int(seq[np.searchsorted(g, at // self.group, side="right")])) for key, at in out]

    def _push(self, x: NDArray, seq: NDArray, last: bool = False) -> list[tuple[int, int]]:
        lo, hi = self._append(x, seq) if len(x) else (self._n, self._n)
        rows = np.arange(lo, hi)
        rows = rows[self._seq[rows] % self.stride == 0]
        if last and self._n and (not self._nn or self._row[self._nn - 1] != self._n - 1):
            rows = np.r_[rows, self._n - 1]  # the last frame is a candidate
        if not len(rows):
            return []
        n0, n1 = self._add_nodes(rows)
        first = c0 = max(0, self._root)
        C = self._costs(slice(c0, n1), slice(n0, n1))  # (n1 - c0, len(rows))
        head = self._head(rows) if self._root < 0 else None
        origin_seq = self._origin[0] if self._origin is not None else 0  # set by the frames appended
        F, bp, anc, aseq, nseq = self._F, self._bp, self._anc, self._aseq, self._seq[self._row[:n1]]
        starts = np.searchsorted(nseq[c0:n1], nseq[n0:n1] - self.max_span) + c0  # segments <= max_span
        out = []
        for c, r in enumerate(range(n0, n1)):
            s = int(nseq[r])
            start = min(max(int(starts[c]), first), r - 1)  # the previous candidate, even across a long gap
            cand = F[start:r] + C[start - c0 : r - c0, c]
            if self._prev is not None:
                # a path whose first key was due at the previous candidate and not committed is
                # dead: extending it could only emit that key late (the root's aseq is never due)
                cand[aseq[start:r] <= self._prev - self.commit_after] = np.inf
            best = int(np.argmin(cand)) if len(cand) else -1
            value = cand[best] if best >= 0 else np.inf
            self._prev = s
            if head is not None and s - origin_seq <= self.max_span and head[c] <= value:
                F[r], bp[r], anc[r], aseq[r] = self.key_cost + head[c], -1, r, s
            elif value < np.inf:
                p = start + best
                F[r], bp[r] = self.key_cost + value, p
                if p == self._root:
                    anc[r], aseq[r] = r, s
                else:
                    anc[r], aseq[r] = anc[p], aseq[p]
            else:  # cannot happen: the previous candidate is always a live predecessor (below)
                continue
            # commit every key on r's path that is due (one, unless frames were lost), so that r's
            # first key is never due at the next candidate: r stays a live predecessor
            while s - aseq[r] >= self.commit_after and not last:
                out.append((int(aseq[r]), s))
                self._commit(int(anc[r]), r)
                first = max(first, self._root)
                head = None
        return out

    def _commit(self, a: int, newest: int) -> None:
        """Key node ``a`` is final: keep the paths through it (their costs stay: they count
        from the same start), re-anchor them on it."""
        F, bp, anc = self._F, self._bp, self._anc
        nodes = np.arange(a + 1, newest + 1)
        keep = anc[nodes] == a
        F[nodes[~keep]] = np.inf
        F[:a] = np.inf
        kept = nodes[keep]
        # new first key after a of each kept node: walk up until the parent is a (pointer jumping)
        table = np.arange(len(F))
        table[kept] = np.where(bp[kept] == a, kept, bp[kept])
        for _ in range(int(np.ceil(np.log2(max(len(kept), 1)))) + 1):
            table[kept] = table[table[kept]]
        anc[kept] = table[kept]
        self._aseq[kept] = self._seq[self._row[anc[kept]]]
        self._aseq[a] = _NEVER  # paths from the committed key: their first key is the next one
        self._root = a
        self.committed += 1

    def flush(self) -> list[tuple[int, int]]:
        """End of stream: every key not yet committed on the best path to the last frame
        (a key too: so no key waits longer than the bound)."""
        out = []
        if self._pending:
            x = np.concatenate([p[0] for p in self._pending])
            seq = np.concatenate([p[1] for p in self._pending])
            newest = int(seq[-1])
            for c in range(0, len(seq), _CHUNK):
                out += [(key, newest) for key, _ in self._push(x[c : c + _CHUNK], seq[c : c + _CHUNK])]
        self._pending = []
        if self._n == 0:
            return out
        self._push(np.zeros((0, self.D)), np.zeros(0, dtype=np.int64), last=True)
        j = self._nn - 1
        newest = int(self._seq[self._n - 1])
        path = []
        while j >= 0 and j != self._root:
            path.append(j)
            j = int(self._bp[j])
        out += [(int(self._seq[self._row[r]]), newest) for r in reversed(path)]
        self.committed += len(path)
        self._n, self._nn, self._root, self._origin, self._prev = 0, 0, -1, None, None
        return out
