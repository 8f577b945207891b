"""The keyer's per-sample recursion compiled with numba: the same keys, decisions and verdicts as
:meth:`stream.live.keyer.Keyer._push`'s numpy loop. The keyer's push, candidates on, takes 7.5 us a
sample instead of 15.6 (cmu_13_29 at 30 Hz samples), the live processor 12% less time.

:class:`~stream.live.keyer.Keyer` computes a chunk's segment costs ``C`` with numpy either way
(one matrix product); what is compiled is the loop over the chunk's samples that follows: the
least cost with a key at each sample, the chosen path, the commits and their re-anchoring. Each
step does the same floating-point operations in the same order as the numpy loop (no fast-math,
so no reassociation or fused multiply-adds), so the costs, and the keys, are the same bits: the
tests feed both loops the shared clips, whole and a few frames at a time, and random streams
with lost frames, and compare every event.

numba is optional (``pip install 'keyframe-mocap[fast]'``): without it, or with ``KFM_NUMBA=0``
in the environment, :data:`AVAILABLE` is false and the keyer runs its numpy loop. The first use
in a process loads the compiled loop from numba's cache (0.1 to 0.4 s; compiling it, once per
installation, 1.4 s; :func:`stream.live.keyer.compile_now` does it ahead, as the live warm-up does).

No clock, I/O or viewer here.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from stream import jit

__all__ = ["AVAILABLE", "run"]

#: Whether the compiled loop is there (:data:`stream.jit.AVAILABLE`).
AVAILABLE = jit.AVAILABLE

_INF = np.inf


def _argmin(a, k):
    """The first index of the least of ``a[:k]`` (k >= 1), as ``np.argmin``."""
    best = 0
    for i in range(1, k):
        if a[i] < a[best]:
            best = i
    return best


def _any_finite(a, k):
    """Whether any of ``a[:k]`` is below +inf."""
    for i in range(k):
        if a[i] < _INF:
            return True
    return False


def _open(F, aseq, C, c0, c, start, r, due_by, cand):
    """``cand[:r - start]``: Keyer._open's values; returns how many."""
    k = r - start
    for i in range(k):
        n = start + i
        cand[i] = _INF if aseq[n] <= due_by else F[n] + C[n - c0, c]
    return k


def _choose(F, tau, cand, k, start, r, newest, open_charge, e):
    """Keyer._choose."""
    if newest or k == 0:
        return r
    for i in range(k):
        e[i] = cand[i] + open_charge * (tau[r] - tau[start + i])
    i = _argmin(e, k)
    return start + i if e[i] < F[r] else r


def _key(F, bp, anc, aseq, nseq, root, key_cost, r, p, value):
    """Keyer._key."""
    F[r] = key_cost + value
    bp[r] = p
    if p == root:
        anc[r] = r
        aseq[r] = nseq[r]
    else:
        anc[r] = anc[p]
        aseq[r] = aseq[p]


def _commit(F, bp, anc, aseq, nseq, a, newest, never):
    """Keyer._commit: the first key after ``a`` of each kept node, by walking up its path."""
    for n in range(a):
        F[n] = _INF
    for n in range(a + 1, newest + 1):
        if anc[n] != a:
            F[n] = _INF
            continue
        m = n
        while bp[m] != a:
            m = bp[m]
        anc[n] = m
        aseq[n] = nseq[m]
    aseq[a] = never


def _loop(state, ints, reals, nseq, tau, C, head, starts):
    """Keyer._push's loop over samples ``n0 .. n1 - 1``. ``state``: F, bp, anc, aseq (updated in
    place); ``ints``: n0, n1, c0, root, prev, has_prev, has_head, commit_after, max_span,
    origin_seq, newest (the rule), never; ``reals``: key_cost, open_charge.

    Returns ``root``, ``prev``, the commits ``(key, sample)`` (m, 2) and, per sample handled,
    its seq, the commits' end in the commits (the cumulative count), and its chosen node and the
    root then (for its provisional keys)."""
    F, bp, anc, aseq = state
    n0, n1, c0, root, prev, has_prev, has_head, commit_after, max_span, origin_seq, newest, never = ints
    key_cost, open_charge = reals
    cand = np.empty(n1 - c0 + 1)
    e = np.empty(n1 - c0 + 1)
    commits = np.empty((n1 - c0 + 1, 2), dtype=np.int64)  # each commit moves the root forward
    samples = np.empty((n1 - n0, 4), dtype=np.int64)  # seq, commits so far, chosen, root
    nc = ns = 0
    first = c0
    for c in range(n1 - n0):
        r = n0 + c
        s = nseq[r]
        start = min(max(starts[c], first), r - 1)
        if start < 0:
            start = r
        due_by = prev - commit_after if has_prev else -1
        k = _open(F, aseq, C, c0, c, start, r, due_by, cand)
        if start > first and not _any_finite(cand, k):
            start = first
            k = _open(F, aseq, C, c0, c, start, r, due_by, cand)
        best = _argmin(cand, k) if k > 0 else -1
        value = cand[best] if best >= 0 else _INF
        prev, has_prev = s, 1
        if has_head and s - origin_seq <= max_span and head[c] <= value:
            F[r] = key_cost + head[c]
            bp[r] = -1
            anc[r] = r
            aseq[r] = s
        elif value < _INF:
            _key(F, bp, anc, aseq, nseq, root, key_cost, r, start + best, value)
        else:
            continue
        chosen = _choose(F, tau, cand, k, start, r, newest, open_charge, e)
        while chosen != root and s - aseq[chosen] >= commit_after:
            commits[nc, 0] = aseq[chosen]
            commits[nc, 1] = s
            nc += 1
            a = anc[chosen]
            _commit(F, bp, anc, aseq, nseq, a, r, never)
            root = a
            first = max(first, root)
            has_head = 0
            start = max(start, root)
            k = _open(F, aseq, C, c0, c, start, r, due_by, cand)
            if F[r] == _INF:
                best = _argmin(cand, k)
                _key(F, bp, anc, aseq, nseq, root, key_cost, r, start + best, cand[best])
            chosen = _choose(F, tau, cand, k, start, r, newest, open_charge, e)
        samples[ns, 0] = s
        samples[ns, 1] = nc
        samples[ns, 2] = chosen
        samples[ns, 3] = root
        ns += 1
    return root, prev, commits[:nc], samples[:ns]


def _paths(bp, nseq, samples):
    """The provisional keys of each sample handled: the seqs on its chosen node's path after the
    root then, in increasing seq, as one array and each sample's end in it (Keyer._provisional;
    a node's predecessor is set when it is keyed and not changed after)."""
    ends = np.empty(len(samples), dtype=np.int64)
    total = 0
    for i in range(len(samples)):
        node, root = samples[i, 2], samples[i, 3]
        while node >= 0 and node != root:
            total += 1
            node = bp[node]
        ends[i] = total
    keys = np.empty(total, dtype=np.int64)
    for i in range(len(samples)):
        node, root = samples[i, 2], samples[i, 3]
        j = ends[i]
        while node >= 0 and node != root:
            j -= 1
            keys[j] = nseq[node]
            node = bp[node]
    return keys, ends


#: compiled in this order: each calls only those before it
_KERNELS = ("_argmin", "_any_finite", "_open", "_choose", "_key", "_commit", "_loop", "_paths")


def run(state: tuple[NDArray, ...], ints: tuple[int, ...], reals: tuple[float, float], arrays: tuple[NDArray, ...]):
    """The compiled loop (see :func:`_loop`; ``arrays``: nseq, tau, C, head, starts) and the
    provisional keys of each sample handled (:func:`_paths`)."""
    jit.compile_in(globals(), _KERNELS)
    root, prev, commits, samples = _loop(state, ints, reals, *arrays)
    keys, ends = _paths(state[1], arrays[0], samples)
    return int(root), int(prev), commits, samples, keys, ends
