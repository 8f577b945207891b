"""The squared error of rebuilding frames by linear interpolation between two keys, for
many pairs of keys at once, from prefix sums. Pure numpy.

Frames are poses ``x_s`` (D,) at times ``tau_s``. For a key at frame b and one at
frame t > b, with ``y_s = x_s - x_b``, ``d = x_t - x_b``, ``u_s = tau_s - tau_b`` and
``L = tau_t - tau_b``, over the frames s in [b, t]::

    C(b, t) = sum |y|^2 - (2 / L) sum u (y . d) + |d|^2 sum u^2 / L^2

Every sum comes from prefix sums of 1, tau, tau^2, |x|^2, x and tau x, so a pair costs
O(D). Each frame's factors as a segment start and as a segment end are computed once
(:func:`factors`); the products between starts and ends are two matrix products
(:func:`pair_costs`). Used by the exact offline optimum
(:func:`stream.selection.selectors.optimal_path`, times 0, 1, 2, ...) and by the live keyer
(:class:`stream.live.keyer.Keyer`, times from ``seq``, so lost frames are placed right).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

__all__ = ["Factors", "Prefix", "combine", "factors", "held", "pair_costs", "prefix_sums", "products", "summands"]


class Prefix(NamedTuple):
    """Prefix sums over frames, ``P[p]`` the sum over frames before p: (n + 1,) for
    ``p1`` (counts), ``pt`` (tau), ``ptt`` (tau^2), ``pxx`` (|x|^2); (n + 1, D) for ``px``
    (x) and ``ptx`` (tau x)."""

    p1: NDArray
    pt: NDArray
    ptt: NDArray
    pxx: NDArray
    px: NDArray
    ptx: NDArray


class Factors(NamedTuple):
    """Frames' factors: as a segment start, ``left`` (n, 3 D) ``[x_b, tau_b x_b, ptx[b] -
    tau_b px[b]]`` and ``scal`` (n, 8) ``tau_b, p1, pt, ptt, pxx at b, |x_b|^2, x_b . px[b],
    ptx[b] . x_b - tau_b x_b . px[b]``; as a segment end, ``right`` (n, 3 D) ``[-ptx[t+1],
    px[t+1], -x_t]``, ``right2`` (n, 2, D) ``[px[t+1], x_t]`` and ``cscal`` (n, 8) ``tau_t,
    p1, pt, ptt, pxx at t+1, ptx[t+1] . x_t, px[t+1] . x_t, |x_t|^2``."""

    left: NDArray
    scal: NDArray
    right: NDArray
    right2: NDArray
    cscal: NDArray


def summands(x: NDArray, tau: NDArray) -> tuple[NDArray, ...]:
    """What each frame adds to the :class:`Prefix` sums, in its order: 1, tau, tau^2, |x|^2 (n,),
    x and tau x (n, D); the prefix sums are their cumulative sums after a zero."""
    return np.ones(len(x)), tau, tau * tau, np.einsum("nd,nd->n", x, x), x, tau[:, None] * x


def prefix_sums(x: NDArray, tau: NDArray) -> Prefix:
    """Prefix sums of poses ``x`` (n, D) at times ``tau`` (n,), both float64 (each sum is made in
    its float64 array)."""
    sums = []
    for a in summands(x, tau):
        out = np.empty((len(a) + 1,) + a.shape[1:])
        out[0] = 0.0
        np.cumsum(a, axis=0, out=out[1:])  # into its place: no copy after the sum
        sums.append(out)
    return Prefix(*sums)


def factors(x: NDArray, tau: NDArray, prefix: Prefix, rows: NDArray) -> Factors:
    """The factors of frames ``rows`` (indices into ``x`` (n, D), ``tau`` and ``prefix``)."""
    D = x.shape[1]
    xb, tb = x[rows], tau[rows][:, None]
    pxb, ptxb = prefix.px[rows], prefix.ptx[rows]
    n = len(rows)
    left = np.empty((n, 3 * D))
    left[:, :D], left[:, D : 2 * D], left[:, 2 * D :] = xb, tb * xb, ptxb - tb * pxb
    sq = np.einsum("nd,nd->n", xb, xb)
    xb_pxb = np.einsum("nd,nd->n", xb, pxb)
    # the columns written into arrays made once (np.stack's copies, without its checks: a keyer's
    # sample makes one row of each)
    scal = np.empty((n, 8))
    scal[:, 0], scal[:, 1], scal[:, 2], scal[:, 3] = tb[:, 0], prefix.p1[rows], prefix.pt[rows], prefix.ptt[rows]
    scal[:, 4], scal[:, 5], scal[:, 6] = prefix.pxx[rows], sq, xb_pxb
    scal[:, 7] = np.einsum("nd,nd->n", ptxb, xb) - tb[:, 0] * xb_pxb
    nx = rows + 1
    px_t, ptx_t = prefix.px[nx], prefix.ptx[nx]
    right = np.empty((n, 3 * D))
    right[:, :D], right[:, D : 2 * D], right[:, 2 * D :] = -ptx_t, px_t, -xb
    right2 = np.empty((n, 2, D))
    right2[:, 0], right2[:, 1] = px_t, xb
    cscal = np.empty((n, 8))
    cscal[:, 0], cscal[:, 1], cscal[:, 2], cscal[:, 3] = tb[:, 0], prefix.p1[nx], prefix.pt[nx], prefix.ptt[nx]
    cscal[:, 4], cscal[:, 5] = prefix.pxx[nx], np.einsum("nd,nd->n", ptx_t, xb)
    cscal[:, 6], cscal[:, 7] = np.einsum("nd,nd->n", px_t, xb), sq
    return Factors(left, scal, right, right2, cscal)


def pair_costs(left: NDArray, scal: NDArray, right: NDArray, right2: NDArray, cscal: NDArray) -> NDArray:
    """``C[b, t]`` (len(left), len(right)) for starts b (their ``left``, ``scal``) and ends t
    (their ``right``, ``right2``, ``cscal``); +inf where t is not after b."""
    cross, xb_pxt, xb_xt = products(left, right, right2)
    return combine(cross, xb_pxt, xb_xt, scal[:, None, :], cscal[None, :, :])


def products(left: NDArray, right: NDArray, right2: NDArray) -> tuple[NDArray, NDArray, NDArray]:
    """The three matrix products of starts and ends the costs need, each (len(left), len(right))."""
    D = right2.shape[2]
    m = len(right2)
    cross = left @ right.T  # sum u (x_s - x_b) . x_t, in part
    two = left[:, :D] @ right2.transpose(1, 0, 2).reshape(2 * m, D).T
    return cross, two[:, :m], two[:, m:]


def _factors_first(a: NDArray) -> NDArray:
    """``a`` (..., 8) as (8, ...), a view: ``np.moveaxis(a, -1, 0)`` without its checks (1 us against
    3.5, twice a keyer sample)."""
    return a.transpose(a.ndim - 1, *range(a.ndim - 1))


def combine(cross: NDArray, xb_pxt: NDArray, xb_xt: NDArray, scal: NDArray, cscal: NDArray) -> NDArray:
    """The costs from the :func:`products` of some pairs (any shape) and their starts' ``scal`` and
    ends' ``cscal`` (that shape, or one that broadcasts to it, with the 8 factors last); +inf where
    the end is not after the start."""
    tb, p1b, ptb, pttb, pxxb, sqb, xb_pxb, row = _factors_first(scal)
    tt, p1t, ptt, pttt, pxxt, col_t, col_x, sqt = _factors_first(cscal)
    n = p1t - p1b
    St = ptt - ptb
    yy = (pxxt - pxxb) - 2.0 * (xb_pxt - xb_pxb) + n * sqb  # sum |y|^2
    xb_d = xb_xt - sqb
    u_yd = col_t - tb * col_x + cross + row - xb_d * (St - n * tb)  # sum u (y . d)
    d2 = sqt - 2.0 * xb_xt + sqb
    L = tt - tb
    with np.errstate(divide="ignore", invalid="ignore"):
        C = yy - (2.0 / L) * u_yd + d2 * ((pttt - pttb) - 2.0 * tb * St + n * tb * tb) / (L * L)
    C = np.maximum(C, 0.0)
    C[L <= 0] = np.inf
    return C


def held(prefix: Prefix, lo: NDArray, hi: NDArray, x: NDArray) -> NDArray:
    """Squared error of the frames in [lo, hi) all holding the pose ``x`` (n, D) instead:
    (n,), from the prefix sums (as before a first key and after a last one)."""
    sx = prefix.px[hi] - prefix.px[lo]
    out = (
        (prefix.pxx[hi] - prefix.pxx[lo])
        - 2.0 * np.einsum("nd,nd->n", sx, x)
        + (prefix.p1[hi] - prefix.p1[lo]) * np.einsum("nd,nd->n", x, x)
    )
    return np.maximum(out, 0.0)
