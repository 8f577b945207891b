"""The motion rebuilt from its key poses: what every selector's error is measured on. Pure functions.

Positions are interpolated linearly between consecutive keyframes (before the
first and after the last keyframe, its pose is held). In rotation space, as an
animation package would play the keys back, local joint rotations are slerped
and local translations interpolated linearly.

Shapes: ``positions`` (T, J, 3) in file units, ``rotations`` (T, J, 4) unit
quaternions (scalar last), ``keys`` (k,) frame indices.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["interpolate", "interpolate_transforms", "slerp", "total_squared_error"]


def _brackets(n_frames: int, keys: NDArray) -> tuple[NDArray, NDArray, NDArray]:
    """For every frame, the keys before and after it and how far between them it is:
    (k0, k1, a), each (T,); a is 0 before the first key and 1 after the last."""
    keys = np.unique(np.asarray(keys, dtype=np.intp))
    if len(keys) == 0:
        raise ValueError("no keyframes")
    t = np.arange(n_frames)
    if len(keys) == 1:
        return np.full(n_frames, keys[0]), np.full(n_frames, keys[0]), np.zeros(n_frames)
    right = np.clip(np.searchsorted(keys, t, side="right"), 1, len(keys) - 1)
    k0, k1 = keys[right - 1], keys[right]
    return k0, k1, np.clip((t - k0) / (k1 - k0), 0.0, 1.0)


def interpolate(positions: NDArray, keys: NDArray) -> NDArray:
    """The motion rebuilt from its key poses: (T, J, 3) (or any (T, ...): poses as rows (T, D) too)."""
    positions = np.asarray(positions, dtype=np.float64)
    k0, k1, a = _brackets(len(positions), keys)
    a = a.reshape((-1,) + (1,) * (positions.ndim - 1))
    return (1.0 - a) * positions[k0] + a * positions[k1]


def total_squared_error(positions: NDArray, keys: NDArray) -> float:
    """Sum over frames and joints of the squared distance between the linear
    reconstruction from ``keys`` and the motion (file units squared)."""
    p = np.asarray(positions, dtype=np.float64)
    return float(((interpolate(p, keys) - p) ** 2).sum())


def slerp(q0: NDArray, q1: NDArray, a: NDArray) -> NDArray:
    """Spherical linear interpolation of unit quaternions (..., 4) (scalar last) by ``a``
    (...,) in [0, 1], along the shorter arc; nearly equal ones are interpolated linearly
    and renormalised."""
    dot = np.einsum("...i,...i->...", q0, q1)
    q1 = np.where((dot < 0)[..., None], -q1, q1)
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    small = theta < 1e-6
    sin = np.where(small, 1.0, np.sin(theta))
    w0 = np.where(small, 1.0 - a, np.sin((1.0 - a) * theta) / sin)
    w1 = np.where(small, a, np.sin(a * theta) / sin)
    q = w0[..., None] * q0 + w1[..., None] * q1
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def interpolate_transforms(rotations: NDArray, translations: NDArray, keys: NDArray) -> tuple[NDArray, NDArray]:
    """Local rotations (T, J, 4) slerped and local translations (T, J, 3) interpolated
    linearly between consecutive keys (held outside them)."""
    rotations = np.asarray(rotations, dtype=np.float64)
    translations = np.asarray(translations, dtype=np.float64)
    k0, k1, a = _brackets(len(rotations), keys)
    aj = np.broadcast_to(a[:, None], rotations.shape[:2])
    rot = slerp(rotations[k0], rotations[k1], aj)
    tr = (1.0 - a[:, None, None]) * translations[k0] + a[:, None, None] * translations[k1]
    return rot, tr
