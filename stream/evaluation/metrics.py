"""Keyframe quality: how well the key poses reconstruct the motion. Pure functions.

Reconstruction: joint positions are interpolated linearly between consecutive
keyframes (before the first and after the last keyframe, its pose is held)
and compared with the original, frame by frame.

Rotation-space reconstruction, as an animation package would play the keys
back: local joint rotations slerped and local translations (the root's)
interpolated linearly between keys, then forward kinematics; compared the
same way.

Coverage, for summaries of a few key poses (the thesis' use): how far each
frame's pose is from the nearest key pose, root-relative (where the body
stands does not count, how it is posed does).

Shapes: ``positions`` (T, J, 3) world positions in file units, ``keys`` (k,)
frame indices.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from stream.selection.interpolation import interpolate, interpolate_transforms, slerp

__all__ = [
    "Reconstruction",
    "coverage",
    "interpolate",
    "interpolate_transforms",
    "reconstruction_error",
    "rotation_reconstruction_error",
    "slerp",
]


@dataclass(frozen=True)
class Reconstruction:
    """``mpjpe`` mean per-joint position error (file units) and ``mpjpe_pct`` in % of body
    height; ``rmse`` root mean square of the per-joint errors; ``max_frame_error`` the worst
    frame's mean per-joint error, at ``worst_frame``."""

    mpjpe: float
    mpjpe_pct: float
    rmse: float
    max_frame_error: float
    worst_frame: int


def reconstruction_error(
    positions: NDArray, keys: NDArray, height: float, joints: NDArray | None = None
) -> Reconstruction:
    """Errors of the linear reconstruction from ``keys``; ``joints`` selects joints (default all)."""
    positions = np.asarray(positions, dtype=np.float64)
    if joints is not None:
        positions = positions[:, joints]
    return _errors(interpolate(positions, keys), positions, height)


def rotation_reconstruction_error(
    parents: NDArray,
    rotations: NDArray,
    translations: NDArray,
    positions: NDArray,
    keys: NDArray,
    height: float,
    joints: NDArray | None = None,
) -> Reconstruction:
    """Errors of the rotation-space reconstruction (:func:`interpolate_transforms`, then
    forward kinematics on ``parents``) against ``positions`` (T, J, 3)."""
    from replay.kinematics import forward_kinematics

    rot, tr = interpolate_transforms(rotations, translations, keys)
    rebuilt, _ = forward_kinematics(parents, tr, rot)
    positions = np.asarray(positions, dtype=np.float64)
    if joints is not None:
        rebuilt, positions = rebuilt[:, joints], positions[:, joints]
    return _errors(rebuilt, positions, height)


def _errors(rebuilt: NDArray, positions: NDArray, height: float) -> Reconstruction:
    d = np.linalg.norm(rebuilt - positions, axis=-1)  # (T, J)
    per_frame = d.mean(axis=1)
    mpjpe = float(d.mean())
    worst = int(np.argmax(per_frame))
    return Reconstruction(mpjpe, 100.0 * mpjpe / height, float(np.sqrt((d**2).mean())), float(per_frame[worst]), worst)


def coverage(positions: NDArray, keys: NDArray, root: int, joints: NDArray | None = None) -> tuple[NDArray, NDArray]:
    """For every frame, the mean per-joint distance (file units) from its root-relative
    pose to the nearest root-relative key pose, and which key that is: ((T,), (T,) index
    into ``keys``). ``root`` is the joint subtracted (the pelvis); ``joints`` as above."""
    positions = np.asarray(positions, dtype=np.float64)
    rel = positions - positions[:, root : root + 1]
    if joints is not None:
        rel = rel[:, joints]
    keys = np.asarray(keys, dtype=np.intp)
    if len(keys) == 0:
        raise ValueError("no keyframes")
    K = rel[keys]  # (k, J, 3)
    block = max(1, 4_000_000 // K.size)
    dist = np.empty(len(rel))
    nearest = np.empty(len(rel), dtype=np.intp)
    for r in range(0, len(rel), block):  # bounded (block, k, J) temporaries
        d = np.linalg.norm(rel[r : r + block, None] - K[None], axis=-1).mean(axis=-1)
        nearest[r : r + block] = np.argmin(d, axis=1)
        dist[r : r + block] = d[np.arange(len(d)), nearest[r : r + block]]
    return dist, nearest
