"""The squared error of rebuilding frames by linear interpolation between two keys, for every end
of a run of consecutive frames and the w starts just before it, laid out as rows of ends: the
band the exact optimum (:mod:`stream.selection.optimum`) takes its minima over. Pure numpy.

It is the cost of :mod:`stream.selection.segment_cost` with the times 0, 1, 2, ... of the frames
of a slab, so that the span ``L = t - b`` fixes ``sum u^2 = L (L + 1) (2 L + 1) / 6`` and ``sum u
= L (L + 1) / 2``; collecting terms, for a start b and an end t::

    C(b, t) = P2 - (2 / L) P1 + (L + 1 - 2 g) x_b . x_t + g (|x_t|^2 + |x_b|^2),
    g = (L + 1) (2 L + 1) / (6 L),

where ``P1 = sum over the frames b..t of (tau_s - tau_b) (x_s - x_b) . x_t`` and ``P2 = sum of
|x_s|^2 - 2 x_b . x_s + |x_b|^2`` minus its ``(L + 1) |x_b|^2``, each one matrix product of a
start's row of factors and an end's. In rows of ends (row j, column c the start j - w + c) L is
the column's, so the rest is a handful of passes over the band, the products read through strided
views of the matrices of ends by starts, no gather.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.lib.stride_tricks import as_strided
from numpy.typing import NDArray

from stream import jit
from stream.selection.segment_cost import prefix_sums

__all__ = ["SlabFactors", "slab_factors", "window_costs", "window_costs_into"]


class SlabFactors(NamedTuple):
    """The factors of a slab's frames (n of them, at times 0..n-1): as a start, ``left1`` (n, 3 D
    + 3) and ``left2`` (n, D + 2); as an end, ``right1`` (n, 3 D + 3) and ``right2`` (2 n, D + 2)
    (the ends' P2 factors, then their poses padded); ``sq`` (n,) each pose's squared norm."""

    left1: NDArray
    left2: NDArray
    right1: NDArray
    right2: NDArray
    sq: NDArray


def slab_factors(x: NDArray) -> SlabFactors:
    """The factors of poses ``x`` (n, D), the frames of a slab at times 0, 1, ..., n - 1, each
    written into its place in an array made once: a long clip's temporaries were fresh pages (on
    36,000 frames 0.15 to 0.84 s where this takes 0.06)."""
    n, D = x.shape
    tau = np.arange(n, dtype=np.float64)
    p = prefix_sums(x, tau)
    t = tau[:, None]
    sq = np.einsum("nd,nd->n", x, x)
    xb_px = np.einsum("nd,nd->n", x, p.px[:-1])
    row = np.einsum("nd,nd->n", p.ptx[:-1], x) - tau * xb_px
    left1 = np.empty((n, 3 * D + 3))  # [x, t x, ptx - t px, t, 1, row]
    left1[:, :D] = x
    np.multiply(t, x, out=left1[:, D : 2 * D])
    np.multiply(t, p.px[:-1], out=left1[:, 2 * D : 3 * D])
    np.subtract(p.ptx[:-1], left1[:, 2 * D : 3 * D], out=left1[:, 2 * D : 3 * D])
    left1[:, 3 * D], left1[:, 3 * D + 1], left1[:, 3 * D + 2] = tau, 1.0, row
    left2 = np.empty((n, D + 2))  # [x, 1, 2 x . px - pxx]
    left2[:, :D], left2[:, D], left2[:, D + 1] = x, 1.0, 2.0 * xb_px - p.pxx[:-1]
    px1, ptx1 = p.px[1:], p.ptx[1:]  # the sums through each frame
    right1 = np.empty((n, 3 * D + 3))  # [-ptx1, px1, -x, -px1 . x, ptx1 . x, 1]
    np.negative(ptx1, out=right1[:, :D])
    right1[:, D : 2 * D] = px1
    np.negative(x, out=right1[:, 2 * D : 3 * D])
    right1[:, 3 * D] = -np.einsum("nd,nd->n", px1, x)
    right1[:, 3 * D + 1], right1[:, 3 * D + 2] = np.einsum("nd,nd->n", ptx1, x), 1.0
    right2 = np.zeros((2 * n, D + 2))  # [-2 px1, pxx1, 1], then [x, 0, 0]
    np.multiply(-2.0, px1, out=right2[:n, :D])
    right2[:n, D], right2[:n, D + 1], right2[n:, :D] = p.pxx[1:], 1.0, x
    return SlabFactors(left1, left2, right1, right2, sq)


def _skew(a: NDArray, w: int) -> NDArray:
    """Rows r of ``a`` (n, n + w - 1), columns r .. r + w - 1: (n, w), a view."""
    return as_strided(a, shape=(len(a), w), strides=(a.strides[0] + a.strides[1], a.strides[1]), writeable=False)


def _products(f: SlabFactors, e0: int, e1: int, w: int, c0: int, c1: int) -> tuple[NDArray, ...]:
    """The two matrix products of :func:`window_costs` and each column's span L and g."""
    starts = slice(e0 - w + c0, e1 - w + c1 - 1)  # every start of every row
    P1 = f.right1[e0:e1] @ f.left1[starts].T  # (n, n + v - 1): row r, column r + c is start e0 + r - w + c0 + c
    m = len(f.sq)
    both = np.vstack([f.right2[e0:e1], f.right2[m + e0 : m + e1]]) @ f.left2[starts].T
    L = np.arange(w - c0, w - c1, -1, dtype=np.float64)  # the span of column c
    g = (L + 1.0) * (2.0 * L + 1.0) / (6.0 * L)
    return P1, both, L, g


def window_costs(f: SlabFactors, e0: int, e1: int, w: int, c0: int = 0, c1: int | None = None) -> NDArray:
    """``C[j, c]`` = the cost of start ``j - w + c`` and end j, for the slab's ends ``e0`` <= j <
    ``e1`` (indices into the slab, ``e0 >= w``) and their w starts before them, the columns ``c0``
    <= c < ``c1`` (default all): (e1 - e0, c1 - c0) float64, the last column (neighbours) exactly 0."""
    c1 = w if c1 is None else c1
    n, v = e1 - e0, c1 - c0
    starts = slice(e0 - w + c0, e1 - w + c1 - 1)
    P1, both, L, g = _products(f, e0, e1, w, c0, c1)
    sqb = as_strided(f.sq[starts], shape=(n, v), strides=(f.sq.strides[0],) * 2, writeable=False)
    C = _skew(P1, v) * (-2.0 / L)
    C += _skew(both[:n], v)
    C += _skew(both[n:], v) * (L + 1.0 - 2.0 * g)
    C += (sqb + f.sq[e0:e1, None]) * g
    np.maximum(C, 0.0, out=C)
    if c1 == w:
        C[:, v - 1] = 0.0
    return C


def _combine(
    P1: NDArray, both: NDArray, k1: NDArray, k2: NDArray, g: NDArray, sqs: NDArray, sqe: NDArray, out: NDArray
) -> None:
    """:func:`window_costs`' sums after its products, one pass, each cost rounded to ``out``'s
    float32 (n, v): the same operations in the same order, so the same bits."""
    n, v = out.shape
    for r in range(n):
        for c in range(v):
            x = P1[r, r + c] * k1[c]
            x = x + both[r, r + c]
            x = x + both[n + r, r + c] * k2[c]
            x = x + (sqs[r + c] + sqe[r]) * g[c]
            if x < 0.0:
                x = 0.0
            out[r, c] = x


def window_costs_into(f: SlabFactors, e0: int, e1: int, w: int, c0: int, c1: int, out: NDArray) -> None:
    """:func:`window_costs` written into ``out`` (e1 - e0, c1 - c0) float32, its sums one compiled
    pass (:data:`stream.jit.AVAILABLE`) where numpy makes a temporary of each: the same bits."""
    jit.compile_in(globals(), ("_combine",))
    P1, both, L, g = _products(f, e0, e1, w, c0, c1)
    sqs = f.sq[e0 - w + c0 : e1 - w + c1 - 1]
    _combine(P1, both, -2.0 / L, L + 1.0 - 2.0 * g, g, sqs, f.sq[e0:e1], out)
    if c1 == w:
        out[:, c1 - c0 - 1] = 0.0
