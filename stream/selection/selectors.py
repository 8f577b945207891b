"""Reference keyframe selectors, to measure the others against. Pure functions.

Each takes joint positions ``positions`` (T, J, 3) (file units; pass the
joints you evaluate on) and a keyframe count ``k`` and returns the sorted
keyframe indices, (k,) int (fewer only when the motion has fewer frames).

- :func:`optimal`: the exact k frames that minimise the total squared error
  of the linear reconstruction of :func:`stream.selection.interpolation.interpolate` (linear
  between consecutive keys, first and last key held outside them), by dynamic
  programming over frames, for clips of any length (:mod:`stream.selection.optimum`).
  :func:`optimal_path` gives several counts at once.
- :func:`uniform`: evenly spaced frames, first and last included.
- :func:`greedy`: Lim and Thalmann's curve simplification (2001): start from
  the first and last frame and insert, k - 2 times, the frame farthest from
  the chord of the pose-space curve between its neighbouring keys.
- :func:`minimax`: a dynamic programme in the style of Salient Poses (Roberts
  et al. 2018): first and last frame are keys, and the k keys minimise the
  largest distance from any frame to the chord between its keys.

Distances are Euclidean in pose space: a pose is the (3 J,) vector of its
joint positions.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from stream.selection.interpolation import total_squared_error
from stream.selection.optimum import MAX_OPTIMAL_FRAMES, OptimalPath, optimal, optimal_path

__all__ = [
    "MAX_OPTIMAL_FRAMES",
    "OptimalPath",
    "chord_distance",
    "greedy",
    "minimax",
    "optimal",
    "optimal_path",
    "total_squared_error",
    "uniform",
]


def _flat(positions: NDArray) -> NDArray:
    X = np.asarray(positions, dtype=np.float64)
    X = X.reshape(len(X), -1)
    return X - X.mean(axis=0)  # centred: smaller numbers in the prefix sums


# -- baselines ---------------------------------------------------------------------------------


def uniform(positions: NDArray, k: int) -> NDArray:
    """k evenly spaced frames of the motion ``positions`` (T, J, 3) (or of its frame
    count T, given as a number), first and last included."""
    n_frames = int(positions) if np.ndim(positions) == 0 else len(positions)
    if n_frames < 1 or k < 1:
        raise ValueError("need at least one frame and one key")
    if k == 1:
        return np.array([(n_frames - 1) // 2], dtype=np.intp)
    return np.unique(np.round(np.linspace(0, n_frames - 1, min(k, n_frames))).astype(np.intp))


def chord_distance(X: NDArray, i: int, j: int) -> NDArray:
    """Distance from each pose x_t, i < t < j, to the segment from x_i to x_j in pose
    space, (j - i - 1,). ``X`` (T, D)."""
    a, b = X[i], X[j]
    d = b - a
    y = X[i + 1 : j] - a
    dd = float(d @ d)
    s = np.clip(y @ d / dd, 0.0, 1.0) if dd > 0 else np.zeros(len(y))
    return np.linalg.norm(y - s[:, None] * d, axis=1)


def greedy(positions: NDArray, k: int) -> NDArray:
    """Lim and Thalmann's curve simplification: insert the farthest frame until k keys."""
    X = _flat(positions)
    T = len(X)
    if T <= 2 or k >= T:
        return np.arange(T, dtype=np.intp)
    keys = [0, T - 1]
    # worst frame and its distance for every segment, keyed by its start
    worst: dict[int, tuple[float, int, int]] = {}

    def measure(i, j):
        if j - i > 1:
            dist = chord_distance(X, i, j)
            w = int(np.argmax(dist))
            worst[i] = (float(dist[w]), i + 1 + w, j)
        else:
            worst.pop(i, None)

    measure(0, T - 1)
    while len(keys) < k and worst:
        i = max(worst, key=lambda s: worst[s][0])
        _, t, j = worst.pop(i)
        keys.append(t)
        measure(i, t)
        measure(t, j)
    return np.array(sorted(keys), dtype=np.intp)


def minimax(positions: NDArray, k: int, max_work: float = 4e8) -> NDArray:
    """Keys (first and last frame among them) minimising the largest distance from a
    frame to the chord between its keys, by dynamic programming over a table of
    every chord's worst distance.

    The table costs O(T L^2 J) for segments up to L frames. Segments are limited to
    four times the mean key spacing, and when that is still over ``max_work``, the
    candidate keys (and the frames measured) are every s-th frame, s as small as fits.
    The full table is O(T^3 J) work (about 10^12 operations for 4593 frames); this is the compromise.
    """
    X = _flat(positions)
    T = len(X)
    if k >= T or T <= 2:
        return np.arange(T, dtype=np.intp)
    k = max(k, 2)
    span = min(T - 1, int(np.ceil(4 * (T - 1) / (k - 1))))
    s = 1
    while (T / s) * (span / s) ** 2 * X.shape[1] > max_work:
        s += 1
    idx = np.unique(np.r_[np.arange(0, T, s), T - 1])
    Y = X[idx]
    M = len(Y)
    Lmax = max(1, min(M - 1, int(np.ceil(span / s))))
    # err[i, l - 1]: worst distance on the chord from candidate i to i + l
    err = np.full((M, Lmax), np.inf)
    err[:, 0] = 0.0
    for length in range(2, Lmax + 1):
        step = max(1, 4_000_000 // ((length - 1) * X.shape[1]))  # bounded temporaries
        for lo in range(0, M - length, step):
            start = np.arange(lo, min(lo + step, M - length))
            a, b = Y[start], Y[start + length]
            d = b - a
            dd = np.einsum("nd,nd->n", d, d)
            y = Y[start[:, None] + np.arange(1, length)[None, :]] - a[:, None, :]  # (n, l - 1, D)
            u = np.divide(1.0, dd, out=np.zeros_like(dd), where=dd > 0)
            proj = np.clip(np.einsum("nld,nd->nl", y, d) * u[:, None], 0.0, 1.0)
            r = y - proj[..., None] * d[:, None, :]
            err[start, length - 1] = np.sqrt(np.einsum("nld,nld->nl", r, r).max(axis=1))
    kk = min(k, M)
    E = np.full(M, np.inf)
    E[0] = 0.0
    arg = np.zeros((kk + 1, M), dtype=np.intp)
    lengths = np.arange(1, Lmax + 1)
    for m in range(2, kk + 1):
        # new[j] = min over l of max(E[j - l], err[j - l, l - 1])
        j = np.arange(M)[:, None]
        i = j - lengths[None, :]
        ok = i >= 0
        ic = np.where(ok, i, 0)
        prev = np.where(ok, np.maximum(E[ic], err[ic, lengths[None, :] - 1]), np.inf)
        best = np.argmin(prev, axis=1)
        arg[m] = j[:, 0] - lengths[best]
        E = prev[np.arange(M), best]
    if not np.isfinite(E[M - 1]):  # too few keys for the span limit cannot happen (span >= mean spacing)
        raise RuntimeError("minimax: no path within the span limit")
    out = [M - 1]
    for m in range(kk, 1, -1):
        out.append(int(arg[m, out[-1]]))
    return idx[np.array(out[::-1])].astype(np.intp)
