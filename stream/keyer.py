"""Online keyframe selection by least reconstruction error: a Lagrangian dynamic programme
with bounded delay. Pure numpy, no clock or I/O.

Offline, the exact k keys minimising the squared error of the linear
reconstruction come from :func:`stream.selectors.optimal_path`. Live, k is not
known; instead each key costs ``key_cost`` (the Lagrangian of the k-key
problem), and the selector minimises ``squared error + key_cost x keys``. For
the count it ends up with, a solution of that relaxation is the exact
k-key optimum; the live version departs from it only through its bounded
delay:

- ``F[t]`` is the least cost of the motion so far with a key at frame t:
  ``F[t] = key_cost + min_b F[b] + C(b, t)``, over the frames b at most
  ``max_span`` frames back (``C`` as in :func:`stream.selectors.segment_costs`,
  from prefix sums). Before the first key is committed, frames before t may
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

The recursion is sequential in t: :meth:`Keyer.push` computes every segment cost
a chunk needs as matrix products, then takes one vectorised minimum per frame.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["Keyer"]

_CHUNK = 64


class Keyer:
    """Online least-error keys of a (T, D) pose stream (D = 3 x joints, file units).

    ``key_cost`` in squared file units; ``commit_after`` and ``max_span`` in frames.
    :meth:`push` and :meth:`flush` return ``(key_seq, decided_seq)`` pairs, keys in
    increasing order; ``decided_seq`` is the newest frame seen when the key was committed.
    """

    def __init__(self, n_dims: int, key_cost: float, commit_after: int, max_span: int) -> None:
        if not key_cost > 0 or commit_after < 1 or max_span <= commit_after:
            raise ValueError("key_cost must be positive, commit_after >= 1 and max_span > commit_after")
        self.key_cost = float(key_cost)
        self.commit_after = int(commit_after)
        self.max_span = int(max_span)
        self.D = int(n_dims)
        cap = 2 * (self.max_span + self.commit_after + _CHUNK) + 8
        self._seq = np.zeros(cap, dtype=np.int64)
        self._x = np.zeros((cap, self.D))          # poses, relative to the origin pose
        self._tau = np.zeros(cap)                   # seq - origin seq
        # prefix sums over rows: P[p] = sum of rows < p
        self._p1 = np.zeros(cap + 1)
        self._pt = np.zeros(cap + 1)
        self._ptt = np.zeros(cap + 1)
        self._pxx = np.zeros(cap + 1)
        self._px = np.zeros((cap + 1, self.D))
        self._ptx = np.zeros((cap + 1, self.D))
        self._F = np.full(cap, np.inf)              # best cost with a key at the row
        self._bp = np.full(cap, -1, dtype=np.int64)  # its previous key's row; -1: held from the start
        self._anc = np.zeros(cap, dtype=np.int64)   # its first key after the root (the committed key)
        self._n = 0
        self._root = -1                             # row of the last committed key; -1: none yet
        self._origin = None                         # (seq, pose) the rows are relative to
        self.committed = 0

    # -- storage ------------------------------------------------------------------------------

    def _append(self, x: NDArray, seq: NDArray) -> tuple[int, int]:
        m = len(x)
        if self._n + m > len(self._seq):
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
        self._p1[lo + 1 : hi + 1] = self._p1[lo] + np.arange(1, m + 1)
        self._pt[lo + 1 : hi + 1] = self._pt[lo] + np.cumsum(tau)
        self._ptt[lo + 1 : hi + 1] = self._ptt[lo] + np.cumsum(tau * tau)
        self._pxx[lo + 1 : hi + 1] = self._pxx[lo] + np.cumsum(np.einsum("nd,nd->n", xr, xr))
        self._px[lo + 1 : hi + 1] = self._px[lo] + np.cumsum(xr, axis=0)
        self._ptx[lo + 1 : hi + 1] = self._ptx[lo] + np.cumsum(tau[:, None] * xr, axis=0)
        self._F[lo:hi] = np.inf
        self._n = hi
        return lo, hi

    def _compact(self) -> None:
        """Drop rows no path can reach any more; re-origin at the first kept row."""
        keep = max(self._root, 0)  # rows before the committed key are never used again
        n = self._n - keep
        if n + _CHUNK > len(self._seq):
            raise RuntimeError("keyer buffer overflow")  # cannot happen: rows since the root are bounded
        seq, x = self._seq[keep : self._n].copy(), self._x[keep : self._n] + self._origin[1]
        F, bp, anc = self._F[keep : self._n].copy(), self._bp[keep : self._n] - keep, self._anc[keep : self._n] - keep
        self._n, self._origin = 0, None
        if n:
            self._append(x, seq)
        self._F[:n], self._bp[:n], self._anc[:n] = F, np.where(bp < 0, -1, bp), anc
        if self._root >= 0:
            self._root -= keep

    # -- costs ----------------------------------------------------------------------------------

    def _costs(self, b: NDArray, t: NDArray) -> NDArray:
        """C[b, t] (len(b), len(t)): squared error of rows b..t interpolated from b to t.

        With y_s = x_s - x_b, d = x_t - x_b, u_s = tau_s - tau_b, L = tau_t - tau_b, over s in [b, t]:
        C = sum |y|^2 - (2 / L) sum u (y . d) + |d|^2 sum u^2 / L^2, every sum from prefix sums;
        the products between a row b and a column t are two matrix products.
        """
        X, tau = self._x, self._tau
        xb, xt = X[b], X[t]
        tb, tt = tau[b][:, None], tau[t][None, :]
        pxb, ptxb = self._px[b], self._ptx[b]
        px_t, ptx_t = self._px[t + 1], self._ptx[t + 1]
        n = self._p1[t + 1][None, :] - self._p1[b][:, None]
        St = self._pt[t + 1][None, :] - self._pt[b][:, None]
        Stt = self._ptt[t + 1][None, :] - self._ptt[b][:, None]
        Sxx = self._pxx[t + 1][None, :] - self._pxx[b][:, None]
        m = len(t)
        two = xb @ np.vstack([px_t, xt]).T                       # x_b . px[t + 1], x_b . x_t
        xb_pxt, xb_xt = two[:, :m], two[:, m:]
        # sum u (x_s - x_b) . x_t minus its row and column parts, in one product
        cross = np.hstack([xb, tb * xb, ptxb - tb * pxb]) @ np.hstack([-ptx_t, px_t, -xt]).T
        sqb = np.einsum("nd,nd->n", xb, xb)[:, None]
        xb_pxb = np.einsum("nd,nd->n", xb, pxb)[:, None]
        row = np.einsum("nd,nd->n", ptxb, xb)[:, None] - tb * xb_pxb
        col_t = np.einsum("nd,nd->n", ptx_t, xt)[None, :]
        col_x = np.einsum("nd,nd->n", px_t, xt)[None, :]
        sqt = np.einsum("nd,nd->n", xt, xt)[None, :]
        yy = Sxx - 2.0 * (xb_pxt - xb_pxb) + n * sqb              # sum |y|^2
        xb_d = xb_xt - sqb
        u_yd = col_t - tb * col_x + cross + row - xb_d * (St - n * tb)  # sum u (y . d)
        d2 = sqt - 2.0 * xb_xt + sqb
        L = tt - tb
        with np.errstate(divide="ignore", invalid="ignore"):
            C = yy - (2.0 / L) * u_yd + d2 * (Stt - 2.0 * tb * St + n * tb * tb) / (L * L)
        C = np.maximum(C, 0.0)
        C[L <= 0] = np.inf
        return C

    def _head(self, t: NDArray) -> NDArray:
        """Squared error of rows 0..t-1 holding row t's pose: (len(t),)."""
        xt = self._x[t]
        sq = np.einsum("nd,nd->n", xt, xt)
        return np.maximum(self._pxx[t] - 2.0 * np.einsum("nd,nd->n", self._px[t], xt) + self._p1[t] * sq, 0.0)

    # -- the recursion ------------------------------------------------------------------------

    def push(self, x: NDArray, seq: NDArray) -> list[tuple[int, int]]:
        """Frames (m, D) with increasing ``seq`` (m,). Returns the keys committed."""
        x = np.asarray(x, dtype=np.float64).reshape(len(x), self.D)
        seq = np.asarray(seq, dtype=np.int64)
        out: list[tuple[int, int]] = []
        for c in range(0, len(x), _CHUNK):
            out += self._push(x[c : c + _CHUNK], seq[c : c + _CHUNK])
        return out

    def _push(self, x: NDArray, seq: NDArray) -> list[tuple[int, int]]:
        lo, hi = self._append(x, seq)
        first = max(0, lo - self.max_span, self._root)  # no path starts before the committed key
        b = np.arange(first, hi)
        t = np.arange(lo, hi)
        C = self._costs(b, t)                      # (hi - first, m)
        head = self._head(t) if self._root < 0 else None
        F, bp, anc = self._F, self._bp, self._anc
        out = []
        for c, r in enumerate(range(lo, hi)):
            start = max(first, r - self.max_span, self._root if self._root >= 0 else first)
            cand = F[start:r] + C[start - first : r - first, c]
            # a path whose first key was due at the previous frame and not committed is dead:
            # extending it could only emit that key late
            late = self._seq[r - 1] - self._seq[anc[start:r]] >= self.commit_after
            if self._root >= start:
                late[self._root - start] = False  # from the committed key, the first key is r
            cand[late] = np.inf
            best = int(np.argmin(cand)) if len(cand) else -1
            value = cand[best] if best >= 0 else np.inf
            if head is not None and r <= self.max_span and head[c] <= value:
                F[r], bp[r], anc[r] = self.key_cost + head[c], -1, r
            elif best >= 0 and np.isfinite(value):
                p = start + best
                F[r], bp[r] = self.key_cost + value, p
                anc[r] = r if p == self._root else anc[p]
            else:
                F[r] = np.inf
                continue
            a = int(anc[r])
            if self._seq[r] - self._seq[a] >= self.commit_after:
                out.append((int(self._seq[a]), int(self._seq[r])))
                self._commit(a, r)
                head = None
        return out

    def _commit(self, a: int, newest: int) -> None:
        """Key row ``a`` is final: keep the paths through it, re-anchor them on it."""
        F, bp, anc = self._F, self._bp, self._anc
        rows = np.arange(a + 1, newest + 1)
        keep = anc[rows] == a  # F[a] stays: the survivors' costs count from the same start
        F[rows[~keep]] = np.inf
        F[: a] = np.inf
        # new first key after a of each kept row: walk up until the parent is a (pointer jumping)
        kept = rows[keep]
        f = np.where(bp[kept] == a, kept, bp[kept])
        table = np.arange(len(F))
        table[kept] = f
        for _ in range(int(np.ceil(np.log2(max(len(kept), 1)))) + 1):
            table[kept] = table[table[kept]]
        anc[kept] = table[kept]
        self._root = a
        self.committed += 1

    def flush(self) -> list[tuple[int, int]]:
        """End of stream: every key not yet committed on the best path to the last frame
        (a key too: so no key waits longer than ``commit_after``)."""
        if self._n == 0:
            return []
        j = self._n - 1
        newest = int(self._seq[j])
        path = []
        while j >= 0 and j != self._root:
            path.append(j)
            j = int(self._bp[j])
        out = [(int(self._seq[r]), newest) for r in reversed(path)]
        self.committed += len(out)
        self._n, self._root, self._origin = 0, -1, None
        return out
