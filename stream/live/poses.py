"""Key frames' poses as their events carry them: positions rounded to 4 decimals (in file units) and
local rotations rounded to 6, as tuples of rows.

Both arrays of the frames at once: gathered, rounded and listed in one operation each, then cut
into rows (a flat list per frame, grouped by ``zip``: no list per joint). The rounding is
``np.round``'s own: multiply by the power of ten, ``rint``, divide by it; the same bits.
"""

from __future__ import annotations

import functools

import numpy as np
from numpy.typing import NDArray

__all__ = ["Pose", "event_poses"]

#: A pose as an event carries it: one tuple per joint (x, y, z), or (x, y, z, w) for a rotation.
Pose = tuple[tuple[float, ...], ...]

POSITION_DECIMALS = 4
ROTATION_DECIMALS = 6


def event_poses(positions: NDArray, rotations: NDArray | None, slots: list[int]) -> list[tuple[Pose, Pose | None]]:
    """The poses of frames ``slots`` of ``positions`` (n, J, 3) and ``rotations`` (n, J, 4) or None,
    in float64: for each, its positions rounded to 4 decimals, and its rotations rounded to 6 (None
    without rotations)."""
    k = len(slots)
    if not k:
        return []
    joints = positions.shape[1]
    width = 3 * joints
    p = positions[slots].reshape(k, width)
    if rotations is None:
        rows = p.astype(np.float64)
        scale: float | NDArray = 10.0**POSITION_DECIMALS
    else:
        rows = np.concatenate((p, rotations[slots].reshape(k, 4 * joints)), axis=1, dtype=np.float64)
        scale = _scales(joints)
    rows *= scale
    np.rint(rows, out=rows)
    rows /= scale
    if rotations is None:
        return [(_grouped(f, 3), None) for f in rows.tolist()]
    return [(_grouped(f[:width], 3), _grouped(f[width:], 4)) for f in rows.tolist()]


@functools.cache
def _scales(joints: int) -> NDArray:
    """Each value's power of ten in a row of ``joints`` positions then as many rotations (made once
    per skeleton size)."""
    return np.r_[np.full(3 * joints, 10.0**POSITION_DECIMALS), np.full(4 * joints, 10.0**ROTATION_DECIMALS)]


def _grouped(values: list[float], size: int) -> Pose:
    """``values`` in tuples of ``size``."""
    it = iter(values)
    return tuple(zip(*[it] * size))
