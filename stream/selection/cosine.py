"""The thesis' keyframe rule: in each cluster, the member where the motion turns most.

Section 4.2: take a cluster's members in frame order ``C^1 .. C^n`` (points in
PCA space). Start with the second member, ``sp = 2`` and ``sigma = S(C^2 -
C^1, C^3 - C^2)``; then for ``i = 3 .. n - 1``, if ``S(C^i - C^(i-1),
C^(i+1) - C^i) <= sigma``, set ``sp = i`` and ``sigma`` to it. ``S`` is the
cosine similarity. Because of ``<=``, the last of tied minima wins.

Choices the thesis leaves open:

- a cluster of one member: that member; of two: the second (the rule's
  starting point ``sp = 2``); their score is NaN (no difference pair);
- a zero difference vector (two consecutive members at the same point)
  makes ``S`` undefined; it counts as 1 (no turn), so such a member is kept
  only if nothing turns more;
- consecutive members of a cluster need not be consecutive frames: the rule
  is applied to the cluster's own sequence, as written.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["cosine_turn", "select_in_clusters"]

_TINY = 1e-12


def cosine_turn(points: NDArray) -> NDArray:
    """``S(p_i - p_(i-1), p_(i+1) - p_i)`` for the interior points of a sequence.

    ``points`` (n, d) -> (n - 2,); undefined similarities (a zero vector) are 1.
    """
    p = np.asarray(points, dtype=np.float64)
    v = p[1:] - p[:-1]  # np.diff's own operation, without its call's cost
    a, b = v[:-1], v[1:]
    norms = np.sqrt((v * v).sum(axis=1))  # each difference vector's once
    na, nb = norms[:-1], norms[1:]
    ok = (na > _TINY) & (nb > _TINY)
    # every pair computed, then kept where defined: each row's bits are its own, as with the pairs
    # picked out first (a live frame's three points: 14 us to 8.5; a clip of 4,593: 410 to 180)
    out = np.ones(len(a))
    np.divide(np.einsum("ij,ij->i", a, b), na * nb, out=out, where=ok)
    return out


def select_in_clusters(Y: NDArray, labels: NDArray, n_clusters: int) -> tuple[NDArray, NDArray]:
    """One keyframe per cluster by the thesis' rule.

    ``Y`` (T, d) points, ``labels`` (T,) cluster ids in ``0 .. n_clusters-1``.
    Returns ``frames`` (n_clusters,), the chosen frame of each cluster id
    (-1 for an empty cluster), and ``scores`` (n_clusters,), its cosine
    similarity (NaN where undefined). All clusters at once: members are
    sorted by (cluster, frame), scores computed along that order, and
    pairs that straddle two clusters masked.
    """
    labels = np.asarray(labels)
    order = np.lexsort((np.arange(len(labels)), labels))  # by cluster, then frame
    lab = labels[order]
    s = np.full(len(order), np.nan)
    if len(order) >= 3:
        s[1:-1] = cosine_turn(Y[order])
        same = (lab[:-2] == lab[1:-1]) & (lab[1:-1] == lab[2:])
        s[1:-1][~same] = np.nan
    frames = np.full(n_clusters, -1, dtype=np.intp)
    scores = np.full(n_clusters, np.nan)
    starts = np.searchsorted(lab, np.arange(n_clusters), side="left")
    ends = np.searchsorted(lab, np.arange(n_clusters), side="right")
    for c in range(n_clusters):  # a loop over clusters (k of them), not frames
        lo, hi = starts[c], ends[c]
        if hi - lo == 0:
            continue
        if hi - lo <= 2:
            frames[c] = order[hi - 1]  # one member: it; two: the second
            continue
        seg = s[lo + 1 : hi - 1]
        best = int(np.flatnonzero(seg == seg.min())[-1])  # last of tied minima
        frames[c] = order[lo + 1 + best]
        scores[c] = seg[best]
    return frames, scores
