"""The LRI features of frames as a compiled scalar loop, one frame at a time: the same bits as
:class:`stream.features.lri.LRI`'s array path, which spends most of a lone frame's 160 us on the
overhead of some 150 numpy calls on arrays of a few joints, and twice this loop's time on a block.

A live stream paced at 120 Hz hands the processor one frame at a time, and its features were the
largest part of the frame's cost; in a batch they were a sixth of the processor's. Every step here
is the array path's, per joint and in its order: the same products, sums (left to right, as
:mod:`stream.features.vec3` writes them out; its ``dot`` is numpy's reduction, which starts from
+0, so a sum of negative zeros is +0 there and here), square roots and quotients, the same
fallbacks for vanishing lengths, the same signed zeros. numba compiles it without fast-math, so
nothing is reassociated or fused: the tests compare both paths bit for bit on every shared
skeleton, on its frames and on degenerate poses.

Shapes: ``positions`` (T, J, 3) float64, of which the feature joints are taken; the result (T, D).
No I/O here.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from stream import jit
from stream.features.vec3 import EPS

__all__ = ["AVAILABLE", "features_many"]

#: Whether the compiled loop is there (:data:`stream.jit.AVAILABLE`).
AVAILABLE = jit.AVAILABLE


def _unit(v0, v1, v2):
    """(v / |v|, whether |v| was ~0: the caller then uses its fallback), as vec3.unit."""
    n = math.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
    d = n if n > EPS else EPS
    return v0 / d, v1 / d, v2 / d, n < EPS


def _perpendicular(a0, a1, a2):
    """vec3.perpendicular of one vector."""
    use_x = abs(a0) < 0.9
    x0 = 1.0 if use_x else 0.0
    x1 = 0.0 if use_x else 1.0
    x2 = 0.0
    c0 = a1 * x2 - a2 * x1
    c1 = a2 * x0 - a0 * x2
    c2 = a0 * x1 - a1 * x0
    n = math.sqrt(c0 * c0 + c1 * c1 + c2 * c2)
    if n > EPS:
        return c0 / n, c1 / n, c2 / n
    return 0.0, 0.0, 1.0


def _put_unit(out, i, v0, v1, v2, p0, p1, p2):
    """out[i] = unit(v) with the fallback p."""
    u0, u1, u2, small = _unit(v0, v1, v2)
    if small:
        out[i, 0], out[i, 1], out[i, 2] = p0, p1, p2
    else:
        out[i, 0], out[i, 1], out[i, 2] = u0, u1, u2


def _put_unit_perp(out, i, v0, v1, v2, a0, a1, a2):
    """out[i] = unit(v) with the fallback perpendicular(a), made only when needed."""
    u0, u1, u2, small = _unit(v0, v1, v2)
    if small:
        u0, u1, u2 = _perpendicular(a0, a1, a2)
    out[i, 0], out[i, 1], out[i, 2] = u0, u1, u2


def _cross_into(out, i, a, ia, b, ib):
    """out[i] = a[ia] x b[ib]."""
    out[i, 0] = a[ia, 1] * b[ib, 2] - a[ia, 2] * b[ib, 1]
    out[i, 1] = a[ia, 2] * b[ib, 0] - a[ia, 0] * b[ib, 2]
    out[i, 2] = a[ia, 0] * b[ib, 1] - a[ia, 1] * b[ib, 0]


def _frames(x, t, blend, N, U, fan, small, bend):
    """LRI._frames for one frame: fills the edge directions U (E, 3) and normals N (V, 3); ``fan``
    (branches, 3), ``small`` (3, 3) and ``bend`` (chain joints, 3) are scratch."""
    e_from, e_to, e_fallback, bone_e, branch, fan_owner, fan_ea, fan_eb = t[0]
    roots, root_ea, root_eb, chain_v, chain_p, chain_in, chain_out, chain_parent_in, transport, bounds = t[1]
    for e in range(len(e_from)):
        f, g = e_from[e], e_to[e]
        fb = e_fallback[e]
        _put_unit(U, e, x[g, 0] - x[f, 0], x[g, 1] - x[f, 1], x[g, 2] - x[f, 2], fb[0], fb[1], fb[2])
    fan[:] = 0.0
    pair = small[0:1]
    for p in range(len(fan_owner)):  # each joint's pairs in order
        _cross_into(pair, 0, U, fan_ea[p], U, fan_eb[p])
        o = fan_owner[p]
        fan[o, 0] += pair[0, 0]
        fan[o, 1] += pair[0, 1]
        fan[o, 2] += pair[0, 2]
    for r in range(len(branch)):
        b = bone_e[branch[r]]
        _put_unit_perp(N, branch[r], fan[r, 0], fan[r, 1], fan[r, 2], U[b, 0], U[b, 1], U[b, 2])
    n = small[1:2]
    for r in range(len(roots)):
        _cross_into(n, 0, U, root_ea[r], U, root_eb[r])
        a = root_ea[r]
        _put_unit_perp(N, roots[r], n[0, 0], n[0, 1], n[0, 2], U[a, 0], U[a, 1], U[a, 2])
    m = small[2:3]
    for level in range(len(bounds) - 1):
        for j in range(bounds[level], bounds[level + 1]):
            _chain_joint(U, N, bend, m, j, chain_v, chain_p, chain_in, chain_out, chain_parent_in, transport, blend)


def _chain_joint(U, N, bend, m, j, chain_v, chain_p, chain_in, chain_out, chain_parent_in, transport, blend):
    """One two-neighbour joint's normal: its bend normal blended with its parent's, carried."""
    ia, ip = chain_in[j], chain_parent_in[j]
    _cross_into(bend, j, U, ia, U, chain_out[j])
    n0, n1, n2 = bend[j, 0], bend[j, 1], bend[j, 2]
    size = math.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
    a0, a1, a2 = U[ia, 0], U[ia, 1], U[ia, 2]
    p0, p1, p2 = U[ip, 0], U[ip, 1], U[ip, 2]
    c = 0.0 + p0 * a0 + p1 * a1 + p2 * a2  # vec3.dot: numpy's reduction starts from +0
    w0 = p1 * a2 - p2 * a1
    w1 = p2 * a0 - p0 * a2
    w2 = p0 * a1 - p1 * a0
    q = N[chain_p[j]]
    if transport[j]:
        k = 1.0 / max(1.0 + c, 1e-9)
        r00, r01, r02 = c * 1.0 + w0 * w0 * k, c * 0.0 + w0 * w1 * k, c * 0.0 + w0 * w2 * k
        r10, r11, r12 = c * 0.0 + w1 * w0 * k, c * 1.0 + w1 * w1 * k, c * 0.0 + w1 * w2 * k
        r20, r21, r22 = c * 0.0 + w2 * w0 * k, c * 0.0 + w2 * w1 * k, c * 1.0 + w2 * w2 * k
        r10 += w2
        r01 -= w2
        r02 += w1
        r20 -= w1
        r21 += w0
        r12 -= w0
    else:
        r00, r01, r02 = 1.0 - a0 * a0, 0.0 - a0 * a1, 0.0 - a0 * a2
        r10, r11, r12 = 0.0 - a1 * a0, 1.0 - a1 * a1, 0.0 - a1 * a2
        r20, r21, r22 = 0.0 - a2 * a0, 0.0 - a2 * a1, 1.0 - a2 * a2
    v0 = r00 * q[0] + r01 * q[1] + r02 * q[2]
    v1 = r10 * q[0] + r11 * q[1] + r12 * q[2]
    v2 = r20 * q[0] + r21 * q[1] + r22 * q[2]
    _put_unit_perp(m, 0, v0, v1, v2, a0, a1, a2)
    v = chain_v[j]
    m0, m1, m2 = m[0, 0], m[0, 1], m[0, 2]
    if blend > 0:
        reach = blend + size
        _put_unit(N, v, n0 + reach * m0, n1 + reach * m1, n2 + reach * m2, m0, m1, m2)
    else:
        _put_unit(N, v, n0, n1, n2, m0, m1, m2)


def _scratch(t, nv):
    """The arrays one frame's features are computed in, reused frame after frame: every frame
    writes the same rows of each (the rest stay zero), and ``_frames`` clears its fan sums."""
    U = np.zeros((len(t[0][0]), 3))
    N = np.zeros((nv, 3))
    F = np.zeros((3, nv, 3))  # column (b1, b2, N), joint, component
    return U, N, F, np.zeros((len(t[0][4]), 3)), np.zeros((3, 3)), np.zeros((len(t[1][3]), 3))


def _features_into(x, t, blend, out, U, N, F, fan, small, bend):
    """LRI.__call__ for one frame, without edge coefficients, into ``out`` (D,)."""
    _frames(x, t, blend, N, U, fan, small, bend)
    framed, ref_e, coef, coef_ref, leaves, leaf_nb, leaf_e = t[2]
    for i in range(len(framed)):
        v = framed[i]
        g = ref_e[i]
        e0, e1, e2 = U[g, 0], U[g, 1], U[g, 2]
        q0, q1, q2 = N[v, 0], N[v, 1], N[v, 2]
        d = 0.0 + e0 * q0 + e1 * q1 + e2 * q2  # vec3.dot: numpy's reduction starts from +0
        _put_unit_perp(F[0], v, e0 - d * q0, e1 - d * q1, e2 - d * q2, q0, q1, q2)
        u = F[0, v]
        F[1, v, 0] = q1 * u[2] - q2 * u[1]
        F[1, v, 1] = q2 * u[0] - q0 * u[2]
        F[1, v, 2] = q0 * u[1] - q1 * u[0]
    F[2] = N
    at = 0
    for i in range(len(coef)):
        a, b = coef_ref[i], coef[i]
        for r in range(3):
            for c in range(3):
                out[at] = F[r, a, 0] * F[c, b, 0] + F[r, a, 1] * F[c, b, 1] + F[r, a, 2] * F[c, b, 2]
                at += 1
    for i in range(len(leaves)):
        a, g = leaf_nb[i], leaf_e[i]
        for r in range(3):
            out[at] = F[r, a, 0] * U[g, 0] + F[r, a, 1] * U[g, 1] + F[r, a, 2] * U[g, 2]
            at += 1


def _features_many(positions, joints, t, blend, n_features):
    """LRI.__call__ without edge coefficients: the features (T, D) of the feature joints ``joints``
    (V,) of each frame of ``positions`` (T, J, 3), one frame at a time in one set of scratch arrays."""
    if positions.shape[2] != 3:  # compiled code checks no index: refuse what would read past the array
        raise ValueError("positions must have shape (T, J, 3)")
    for v in range(len(joints)):
        if joints[v] < 0 or joints[v] >= positions.shape[1]:
            raise ValueError("positions hold fewer joints than the skeleton")
    out = np.empty((len(positions), n_features))
    x = np.empty((len(joints), 3))
    U, N, F, fan, small, bend = _scratch(t, len(joints))
    for i in range(len(positions)):
        for v in range(len(joints)):
            x[v, 0], x[v, 1], x[v, 2] = (
                positions[i, joints[v], 0],
                positions[i, joints[v], 1],
                positions[i, joints[v], 2],
            )
        _features_into(x, t, blend, out[i], U, N, F, fan, small, bend)
    return out


#: compiled in this order: each calls only those before it
_KERNELS = (
    "_unit",
    "_perpendicular",
    "_put_unit",
    "_put_unit_perp",
    "_cross_into",
    "_chain_joint",
    "_frames",
    "_scratch",
    "_features_into",
    "_features_many",
)


def features_many(positions: NDArray, joints: NDArray, tables: tuple, blend: float, n_features: int) -> NDArray:
    """The LRI features (T, D) of the feature joints ``joints`` (V,) of every frame of ``positions``
    (T, J, 3), float64, from the tables :class:`~stream.features.lri.LRI` builds
    (:meth:`~stream.features.lri.LRI.frame_tables`), in one compiled loop. The same bits as the
    array path, which takes about twice as long on a block (23 to 25 ms against 12.6 for the 4,593
    frames of ``cmu_13_29.bvh`` in blocks of 480); a lone frame takes 10 us here."""
    jit.compile_in(globals(), _KERNELS)
    x = np.ascontiguousarray(positions, dtype=np.float64)
    return _features_many(x, np.asarray(joints, dtype=np.intp), tables, float(blend), int(n_features))
