"""Online keyframe selection by least reconstruction error: a Lagrangian dynamic programme
with bounded delay, run on every sample as it arrives. Pure numpy, no clock or I/O.

Offline, the exact k keys minimising the squared error of the linear
reconstruction come from :func:`stream.selection.selectors.optimal_path`. Live, k is not
known; instead each key costs ``key_cost`` (the Lagrangian of the k-key
problem), and the selector minimises ``squared error + key_cost x keys``. For
the count it ends up with, a solution of that relaxation is the exact
k-key optimum; the live version departs from it only through its bounded
delay:

- ``F[t]`` is the least cost of the motion so far with a key at sample t:
  ``F[t] = key_cost + min_b F[b] + C(b, t)``, over the samples b at most
  ``max_span`` frames back, and always the previous one (across a long gap)
  (``C`` from :mod:`stream.selection.segment_cost`, as offline). Before the first key is
  committed, frames before t may instead hold t's pose (as the reconstruction does before
  its first key).
- After each sample t, one path is *chosen*: with ``rule="open"`` (the default) the
  path of least ``F[n] + C(n, t) + open_charge x (t - n)`` over the live samples n (the
  last committed key too: no key since it) and t itself. ``C(n, t)`` covers the frames
  after the path's last key as if a key came at t for free; the charge, per frame since
  that last key, prices the key such an open segment will still need, so a path that has
  gone long without a key is not preferred just because its end is not yet paid for.
  With ``rule="newest"`` (the earlier rule) the chosen path is the best one with a key at
  t (no charge).
- The chosen path's first key after the last committed one is committed (emitted) once
  it is ``commit_after`` frames old: the delay bound. Paths that skip it are then
  dropped; the survivors keep their costs (their best path already went through it). A
  path whose first key was due and not committed is not extended (its key could no
  longer be emitted in time), so no key is later than the bound (plus the frames lost
  just before its deadline, if any).
- At the end of the stream, the best path to the last sample is emitted whole.

The chosen path also names the keys it expects after the committed one: the
*provisional* keys, which :class:`~stream.live.candidates.CandidateTracker` turns into
candidate, confirm and retract verdicts, long before a key may be committed.

Samples are placed in time by their ``seq``, so lost frames are handled: a gap is
interpolated across like the frames around it. Every sample is a candidate key (the
caller samples: the error selector feeds every ``stride``-th frame).

The recursion is sequential in t: :meth:`Keyer.push` computes every segment cost a
chunk of samples needs as one matrix product (each sample's factors are computed
once, when it arrives), then takes one vectorised minimum per sample; with numba
installed, that loop over the chunk's samples runs compiled (:mod:`stream.live.recursion`:
the same bits). Keys, their decision samples and the verdicts do not depend on how
samples are batched, nor on which loop ran.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from stream.live import recursion
from stream.live.candidates import CandidateTracker, Verdict
from stream.selection.segment_cost import Prefix, factors, held, pair_costs, summands

__all__ = ["COMMIT_RULES", "Keyer", "KeyerOutput", "compile_now"]

_CHUNK = 64
_NEVER = np.iinfo(np.int64).max
#: How the path whose first key is committed is chosen (see the module docstring).
COMMIT_RULES = ("open", "newest")


@dataclass
class KeyerOutput:
    """What a push decided: ``keys`` as ``(key_seq, decided_seq)`` pairs in increasing order
    (``decided_seq``: the sample whose arrival committed it) and, with a tracker, the
    candidate verdicts in the order they were reached."""

    keys: list[tuple[int, int]]
    verdicts: list[Verdict]

    def __iadd__(self, other: KeyerOutput) -> KeyerOutput:
        self.keys += other.keys
        self.verdicts += other.verdicts
        return self


class Keyer:
    """Online least-error keys of a (T, D) sample stream (D = 3 x joints, file units).

    ``key_cost`` in squared file units; ``commit_after`` and ``max_span`` in frames (of
    ``seq``); ``open_charge`` in squared file units per frame (``rule="open"``). With a
    ``tracker``, :meth:`push` and :meth:`flush` also return its verdicts. Without lost
    frames, a key is committed at the first sample ``commit_after`` or more frames after
    it: with samples every ``stride`` frames and ``commit_after`` a multiple of it, exactly
    ``commit_after`` after it. ``compiled``: run the per-sample loop compiled
    (:mod:`stream.live.recursion`; default: when numba is there) or with numpy (False).
    """

    def __init__(
        self,
        n_dims: int,
        key_cost: float,
        commit_after: int,
        max_span: int,
        open_charge: float = 0.0,
        rule: str = "open",
        tracker: CandidateTracker | None = None,
        compiled: bool | None = None,
    ) -> None:
        if compiled and not recursion.AVAILABLE:
            raise ValueError("compiled=True needs numba (pip install numba), and KFM_NUMBA not 0")
        if not key_cost > 0 or commit_after < 1 or max_span <= commit_after or open_charge < 0:
            raise ValueError("key_cost must be positive, commit_after >= 1, max_span > commit_after, open_charge >= 0")
        if rule not in COMMIT_RULES:
            raise ValueError(f"unknown commit rule {rule!r}; expected one of {', '.join(COMMIT_RULES)}")
        self.key_cost = float(key_cost)
        self.commit_after = int(commit_after)
        self.max_span = int(max_span)
        self.open_charge = float(open_charge) if rule == "open" else 0.0
        self.rule = rule
        self.tracker = tracker
        self.compiled = recursion.AVAILABLE if compiled is None else bool(compiled)
        self.D = D = int(n_dims)
        cap = 2 * (self.max_span + self.commit_after + _CHUNK) + 8
        # every sample: its seq, pose (relative to the origin pose), time, and prefix sums over rows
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
        # candidate samples (nodes): the factors of their segment costs (the fields of
        # stream.selection.segment_cost.Factors), the recursion
        ncap = cap + 2 * _CHUNK + 2
        self._left = np.zeros((ncap, 3 * D))
        self._scal = np.zeros((ncap, 8))
        self._right = np.zeros((ncap, 3 * D))
        self._right2 = np.zeros((ncap, 2, D))
        self._cscal = np.zeros((ncap, 8))  # tau_t, p1, pt, ptt, pxx at t+1, ptx.x_t, px.x_t, |x_t|^2
        self._F = np.full(ncap, np.inf)  # least cost with a key at the node
        self._bp = np.full(ncap, -1, dtype=np.int64)  # previous key's node; -1: held from the start
        self._anc = np.zeros(ncap, dtype=np.int64)  # first key after the committed one on its path
        self._aseq = np.zeros(ncap, dtype=np.int64)  # ... and its seq
        self._root = -1  # node of the last committed key; -1: none yet
        self._origin: tuple[int, NDArray] | None = None  # (seq, pose) the rows are relative to
        self._prev: int | None = None  # seq of the previous sample handled
        self.committed = 0

    # -- storage ------------------------------------------------------------------------------
    # every stored sample is a node: node i is row i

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
        # the running sums go on: the chunk's own cumulative sums (prefix_sums' after its zero) added on
        for total, part in zip(self._prefix(), summands(xr, tau)):
            # one sample (a paced stream's): its own sum is itself, the cumsum's copy without the call
            total[lo + 1 : hi + 1] = total[lo] + (part if m == 1 else np.cumsum(part, axis=0))
        self._n = hi
        self._add_nodes(np.arange(lo, hi))
        return lo, hi

    def _prefix(self) -> Prefix:
        return Prefix(self._p1, self._pt, self._ptt, self._pxx, self._px, self._ptx)

    def _add_nodes(self, rows: NDArray) -> None:
        """Make samples ``rows`` candidates: their cost factors, computed once."""
        lo, hi = int(rows[0]), int(rows[-1]) + 1
        f = factors(self._x, self._tau, self._prefix(), rows)
        self._left[lo:hi], self._scal[lo:hi], self._right[lo:hi] = f.left, f.scal, f.right
        self._right2[lo:hi], self._cscal[lo:hi] = f.right2, f.cscal
        self._F[lo:hi] = np.inf
        self._bp[lo:hi] = -1

    def _compact(self) -> None:
        """Drop what no path can reach any more (before the committed key); re-origin."""
        keep = 0 if self._root < 0 else self._root  # before the first key, the frames still count (held)
        assert self._origin is not None  # rows are stored relative to it
        seq, x = self._seq[keep : self._n].copy(), self._x[keep : self._n] + self._origin[1]
        nodes = slice(keep, self._n)
        F, bp, anc = self._F[nodes].copy(), self._bp[nodes] - keep, self._anc[nodes] - keep
        aseq = self._aseq[nodes].copy()
        if len(seq) + _CHUNK > len(self._seq):
            raise RuntimeError("keyer buffer overflow")  # cannot happen: samples since the root are bounded
        self._n, self._origin = 0, None
        if len(seq):
            self._append(x, seq)
        k = len(seq)
        self._F[:k], self._bp[:k], self._anc[:k], self._aseq[:k] = F, np.where(bp < 0, -1, bp), anc, aseq
        if self._root >= 0:
            self._root -= keep

    # -- costs ----------------------------------------------------------------------------------

    def _costs(self, b: slice, t: slice) -> NDArray:
        """C[b, t] (nodes b and t): squared error of the frames from node b's to node t's
        interpolated linearly between them (:func:`stream.selection.segment_cost.pair_costs`)."""
        return pair_costs(self._left[b], self._scal[b], self._right[t], self._right2[t], self._cscal[t])

    def _head(self, t: NDArray) -> NDArray:
        """Squared error of the frames before row t holding its pose: (len(t),)."""
        return held(self._prefix(), np.zeros(len(t), dtype=np.intp), t, self._x[t])

    # -- the recursion ------------------------------------------------------------------------

    def push(self, x: NDArray, seq: NDArray) -> KeyerOutput:
        """Samples (m, D) with increasing ``seq`` (m,). Returns the keys committed (and verdicts)."""
        x = np.asarray(x, dtype=np.float64).reshape(len(x), self.D)
        seq = np.asarray(seq, dtype=np.int64)
        out = KeyerOutput([], [])
        for c in range(0, len(seq), _CHUNK):
            out += self._push(x[c : c + _CHUNK], seq[c : c + _CHUNK])
        return out

    def _push(self, x: NDArray, seq: NDArray) -> KeyerOutput:
        n0, n1 = self._append(x, seq)
        first = c0 = max(0, self._root)
        C = self._costs(slice(c0, n1), slice(n0, n1))  # (n1 - c0, len(x))
        head = self._head(np.arange(n0, n1)) if self._root < 0 else None
        origin_seq = self._origin[0] if self._origin is not None else 0  # set by the samples appended
        F, bp, anc, aseq, nseq = self._F, self._bp, self._anc, self._aseq, self._seq
        starts = np.searchsorted(nseq[c0:n1], nseq[n0:n1] - self.max_span) + c0  # segments <= max_span
        if self.compiled:
            return self._run_compiled((n0, n1, c0), C, head, origin_seq, starts)
        out = KeyerOutput([], [])
        for c, r in enumerate(range(n0, n1)):
            s = int(nseq[r])
            start = min(max(int(starts[c]), first), r - 1)  # the previous sample, even across a long gap
            if start < 0:
                start = r  # the stream's first sample: nothing before it
            # a path whose first key was due at the previous sample and not committed is dead:
            # extending it could only emit that key late (the root's aseq is never due)
            due_by = -1 if self._prev is None else self._prev - self.commit_after
            cand = self._open(start, r, C[start - c0 : r - c0, c], due_by)
            if start > first and not np.any(cand < np.inf):
                # frames lost across more than max_span: the previous sample, the only one in the
                # span, is dead; the path chosen after it is live and reaches back further
                start = first
                cand = self._open(start, r, C[start - c0 : r - c0, c], due_by)
            best = int(np.argmin(cand)) if len(cand) else -1
            value = cand[best] if best >= 0 else np.inf
            self._prev = s
            if head is not None and s - origin_seq <= self.max_span and head[c] <= value:
                F[r], bp[r], anc[r], aseq[r] = self.key_cost + head[c], -1, r, s
            elif value < np.inf:
                self._key(r, start + best, value)
            else:  # cannot happen: the path chosen after the previous sample is live (below)
                continue
            # commit every key on the chosen path that is due (one, unless frames were lost), so
            # that r's first key is never due at the next sample: r stays a live predecessor
            committed: list[int] = []
            chosen = self._choose(start, r, cand)
            while chosen != self._root and s - aseq[chosen] >= self.commit_after:
                key = int(aseq[chosen])
                committed.append(key)
                out.keys.append((key, s))
                self._commit(int(anc[chosen]), r)
                first = max(first, self._root)
                head = None
                start = max(start, self._root)
                cand = self._open(start, r, C[start - c0 : r - c0, c], due_by)
                if F[r] == np.inf:
                    # r's own best path skipped the committed key, so the commit ended it: r is
                    # keyed anew on the paths through that key (the committed key's node is one),
                    # so that it stays a live predecessor and the stream's last sample can end a path
                    best = int(np.argmin(cand))
                    self._key(r, start + best, float(cand[best]))
                chosen = self._choose(start, r, cand)
            if self.tracker is not None:
                out.verdicts += self.tracker.step(s, self._provisional(chosen), committed, self.commit_after)
        return out

    def _run_compiled(self, span: tuple[int, int, int], C: NDArray, head, origin_seq: int, starts) -> KeyerOutput:
        """The loop of :meth:`_push` compiled (:func:`stream.live.recursion.run`), then the
        tracker stepped through its samples in order, as the numpy loop steps it."""
        n0, n1, c0 = span
        flags = (int(self._prev is not None), int(head is not None))
        bounds = (self.commit_after, self.max_span, origin_seq, int(self.rule == "newest"), _NEVER)
        ints = (n0, n1, c0, self._root, self._prev or 0, *flags, *bounds)
        arrays = (self._seq, self._tau, np.ascontiguousarray(C), np.zeros(0) if head is None else head, starts)
        state = (self._F, self._bp, self._anc, self._aseq)
        root, prev, commits, samples, keys, ends = recursion.run(state, ints, (self.key_cost, self.open_charge), arrays)
        self.committed += len(commits)
        self._root, self._prev = root, prev  # the last sample's seq, as the numpy loop leaves it
        pairs = commits.tolist()
        out = KeyerOutput([(a, b) for a, b in pairs], [])
        if self.tracker is not None:
            done = begin = 0
            for (s, upto, _, _), end in zip(samples.tolist(), ends.tolist()):
                committed = [a for a, _ in pairs[done:upto]]
                out.verdicts += self.tracker.step(s, keys[begin:end].tolist(), committed, self.commit_after)
                done, begin = upto, end
        return out

    def _key(self, r: int, p: int, value: float) -> None:
        """A key at node ``r`` after the key at node ``p``, at a cost of ``value`` before its own."""
        self._F[r], self._bp[r] = self.key_cost + value, p
        if p == self._root:
            self._anc[r], self._aseq[r] = r, self._seq[r]
        else:
            self._anc[r], self._aseq[r] = self._anc[p], self._aseq[p]

    def _open(self, start: int, r: int, costs: NDArray, due_by: int) -> NDArray:
        """``F[n] + C(n, r)`` for the nodes n in [start, r) (``costs``: C(n, r)); +inf for the
        dead ones, whose first key was due at ``due_by`` or before."""
        cand = self._F[start:r] + costs
        cand[self._aseq[start:r] <= due_by] = np.inf
        return cand

    def _choose(self, start: int, r: int, cand: NDArray) -> int:
        """The node whose path is chosen after sample ``r``, given ``cand`` from :meth:`_open`:
        see the module docstring. The committed key's node stands for "no key since it"."""
        if self.rule == "newest" or not len(cand):
            return r
        e = cand + self.open_charge * (self._tau[r] - self._tau[start:r])
        i = int(np.argmin(e))
        return start + i if e[i] < self._F[r] else r

    def _provisional(self, node: int) -> list[int]:
        """The keys on ``node``'s path after the committed one, in increasing seq."""
        keys = []
        while node >= 0 and node != self._root:
            keys.append(int(self._seq[node]))
            node = int(self._bp[node])
        return keys[::-1]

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
        self._aseq[kept] = self._seq[anc[kept]]
        self._aseq[a] = _NEVER  # paths from the committed key: their first key is the next one
        self._root = a
        self.committed += 1

    def flush(self) -> KeyerOutput:
        """End of stream: every key not yet committed on the best path to the last sample
        (a key too: so no key waits longer than the bound)."""
        out = KeyerOutput([], [])
        if self._n == 0:
            return out
        j = self._n - 1
        newest = int(self._seq[j])
        keys = self._provisional(j)
        out.keys = [(key, newest) for key in keys]
        if self.tracker is not None:
            out.verdicts = self.tracker.finish(newest, keys)
        self.committed += len(keys)
        self._n, self._root, self._origin, self._prev = 0, -1, None, None
        return out


def compile_now() -> None:
    """Compile (or load from numba's cache) the keyer's compiled loop now, on a tiny stream, so
    that a live stream's first samples do not wait for it; nothing without numba."""
    if recursion.AVAILABLE:
        keyer = Keyer(3, key_cost=1.0, commit_after=2, max_span=4, compiled=True)
        keyer.push(np.arange(18.0).reshape(6, 3) ** 2, np.arange(6))
