"""Component-major 3-vectors, the arrays LRI computes on: (3, n, T), component, vertex, frame, so
that gathering vertices is contiguous and dot and cross products are a few whole-array operations.
Pure numpy.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["EPS", "apply", "cross", "dot", "fan_steps", "perpendicular", "products", "unit"]

#: Lengths below this count as zero (a zero-length bone, a straight chain's bend normal).
EPS = 1e-12


_NEXT = np.array([1, 2, 0])
_PREV = np.array([2, 0, 1])


_SUM = np.add.reduce  # the ufunc itself: ndarray.sum adds a Python layer that costs a microsecond a call


def dot(a: NDArray, b: NDArray) -> NDArray:
    """(3, ...) . (3, ...) -> (...)."""
    return _SUM(a * b, axis=0)


def cross(a: NDArray, b: NDArray) -> NDArray:
    """(3, ...) x (3, ...) -> (3, ...); the permuted form is a few whole-array operations."""
    return a[_NEXT] * b[_PREV] - a[_PREV] * b[_NEXT]


# The contractions over the three components are written out as elementwise sums, in a fixed
# order: einsum's kernels add them in an order that depends on the array's shape, so a frame's
# features would differ in the last bit with the number of frames computed with it (and a fit on
# a few frames, where an SVD's sign rests on a near tie, with them): features are bitwise the same
# however frames are batched.


def apply(m: NDArray, v: NDArray) -> NDArray:
    """``sum_k m[i, k] v[k]``: (3, 3, ...) matrices applied to (3, ...) vectors, (3, ...)."""
    return m[:, 0] * v[0] + m[:, 1] * v[1] + m[:, 2] * v[2]


def products(a: NDArray, b: NDArray) -> NDArray:
    """``sum_k a[r, k] b[c, k]``: the dot products of the columns of (3, 3, ...) frames, (3, 3, ...)."""
    return a[:, None, 0] * b[None, :, 0] + a[:, None, 1] * b[None, :, 1] + a[:, None, 2] * b[None, :, 2]


def fan_steps(owner: NDArray) -> list[tuple[NDArray, NDArray]]:
    """The fan pairs (their ``owner`` joint rows, grouped and in order) as steps: step m adds every
    joint's m-th pair, ``(rows, pair columns)``."""
    steps = []
    rank = np.arange(len(owner)) - np.searchsorted(owner, owner)  # each pair's place in its joint's fan
    for m in range(int(rank.max()) + 1 if len(owner) else 0):
        cols = np.flatnonzero(rank == m)
        steps.append((owner[cols], cols))
    return steps


def perpendicular(a: NDArray) -> NDArray:
    """Some unit vector perpendicular to each ``a`` (3, ...): a deterministic last resort."""
    use_x = np.abs(a[0]) < 0.9
    axis = np.stack([use_x * 1.0, ~use_x * 1.0, np.zeros_like(a[0])])
    c = cross(a, axis)
    n = np.sqrt(dot(c, c))
    return np.where(
        n > EPS, c / np.where(n > EPS, n, 1.0), np.array([0.0, 0.0, 1.0]).reshape((3,) + (1,) * (a.ndim - 1))
    )


def unit(v: NDArray, fallback) -> NDArray:
    """``v / |v|`` over the first axis; where ``|v|`` is ~0, ``fallback``: an array
    broadcastable to ``v``, or a function of nothing that returns one (called
    only when needed)."""
    n = np.sqrt(_SUM(v * v, axis=0))
    out = v / np.maximum(n, EPS)
    if n.size and np.minimum.reduce(n, axis=None) < EPS:
        fb = fallback() if callable(fallback) else fallback
        out = np.where(n < EPS, np.broadcast_to(fb, v.shape), out)
    return out
