"""Rotations and forward kinematics, vectorised over frames.

Shapes::

    q          quaternion (..., 4), scalar last (x, y, z, w), as scipy's Rotation
    R          rotation matrix (..., 3, 3), acting on column vectors
    parents    (J,) joint indices, -1 for the root, parents[j] < j
    t          local translation (T, J, 3): offset from the parent, in the parent's frame
    positions  world joint positions (T, J, 3)

Inside, the hot loops work component-major, (4, J, T) and (3, J, T): one
contiguous row per component, so a Hamilton product or a rotated vector is a
handful of whole-array multiply-adds. The loops over a whole clip take its
frames a block at a time (:func:`frame_blocks`), so that their temporaries are
small: a clip-sized temporary is a fresh memory mapping, and faulting its pages
in cost more than the arithmetic on it (measured here: the Euler angles of
4,593 frames of 31 joints took 3,900 page faults and 19 ms in one go, none and
12 ms by blocks of 264 frames). Each value is computed as before, to the bit.

Quaternions follow scipy's ``Rotation`` (scalar last), which converts them to
matrices and Euler angles. Building them from Euler angles and composing them
is plain numpy, because ``Rotation.from_euler`` with three axes and
``Rotation.__mul__`` cost about 1 µs and 0.5 µs a rotation here (measured:
142 ms and 66 ms for 142,000 rotations), as much as parsing the file.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "IDENTITY_QUAT",
    "depth_levels",
    "tree_depth",
    "euler_components",
    "euler_to_quat",
    "forward_kinematics",
    "forward_kinematics_components",
    "forward_positions",
    "frame_blocks",
    "quat_matrices",
    "quat_conj",
    "quat_mul",
    "quat_rotate",
    "quat_to_euler",
    "quat_to_matrix",
    "world_positions",
]

IDENTITY_QUAT = np.array([0.0, 0.0, 0.0, 1.0])

#: Values per row of a block's temporaries (64 KB of float64): under glibc's 128 KB threshold for
#: a fresh memory mapping, and within a core's L2 cache.
BLOCK_VALUES = 8192

#: Values from which :func:`euler_components` takes the sine on a second thread: a hand-over costs
#: about 50 us, the sine of 8,192 values about 100 us here.
THREADED_TRIG_VALUES = 8192
_SINE: ThreadPoolExecutor | None = None  # made on first use


def _forget_sine() -> None:
    """In a forked child: the parent's executor came along without its thread, so make a new one."""
    global _SINE
    _SINE = None


os.register_at_fork(after_in_child=_forget_sine)


def frame_blocks(frames: int, per_frame: int) -> Iterator[slice]:
    """Slices of ``range(frames)`` that hold about :data:`BLOCK_VALUES` values of ``per_frame``
    each (at least one frame a block)."""
    step = max(1, BLOCK_VALUES // max(1, per_frame))
    return (slice(t, min(t + step, frames)) for t in range(0, frames, step))


def _mul(a, b) -> NDArray:
    """Hamilton product of component sequences ``a = (x, y, z, w)`` and ``b``: (4, ...)."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ]
    )


def _rotate(q, v) -> NDArray:
    """Rotate component vectors ``v = (x, y, z)`` by unit quaternions ``q``: (3, ...)."""
    qx, qy, qz, qw = q
    vx, vy, vz = v
    # t = 2 u x v; v' = v + w t + u x t
    tx = 2.0 * (qy * vz - qz * vy)
    ty = 2.0 * (qz * vx - qx * vz)
    tz = 2.0 * (qx * vy - qy * vx)
    return np.stack(
        [
            vx + qw * tx + (qy * tz - qz * ty),
            vy + qw * ty + (qz * tx - qx * tz),
            vz + qw * tz + (qx * ty - qy * tx),
        ]
    )


def quat_mul(a: NDArray, b: NDArray) -> NDArray:
    """Hamilton product ``a * b`` (apply ``b`` first, then ``a``), shapes (..., 4)."""
    return np.moveaxis(_mul(np.moveaxis(a, -1, 0), np.moveaxis(b, -1, 0)), 0, -1)


def quat_conj(q: NDArray) -> NDArray:
    """The conjugate (the inverse of a unit quaternion), shapes (..., 4), scalar last."""
    return q * np.array([-1.0, -1.0, -1.0, 1.0])


def quat_rotate(q: NDArray, v: NDArray) -> NDArray:
    """Rotate vectors ``v`` (..., 3) by unit quaternions ``q`` (..., 4)."""
    return np.moveaxis(_rotate(np.moveaxis(q, -1, 0), np.moveaxis(v, -1, 0)), 0, -1)


def _cos_sin(half: NDArray) -> tuple[NDArray, NDArray]:
    """``np.cos(half)`` and ``np.sin(half)``; for a large array the sine runs on a second thread
    meanwhile (numpy's trigonometry lets go of the GIL, and it is most of an Euler conversion)."""
    global _SINE
    if half.size < THREADED_TRIG_VALUES:
        return np.cos(half), np.sin(half)
    if _SINE is None:
        _SINE = ThreadPoolExecutor(1, thread_name_prefix="replay-sine")
    try:
        sine = _SINE.submit(np.sin, half)
    except RuntimeError:  # the interpreter is shutting down: no new threads
        return np.cos(half), np.sin(half)
    return np.cos(half), sine.result()


def euler_components(angles_deg: NDArray | list[NDArray], axes: str) -> NDArray:
    """Quaternion components (4, ...) of intrinsic rotations, one angle array (...) per axis:
    ``angles_deg`` (len(axes), ...) in degrees."""
    if not axes:
        return IDENTITY_QUAT.copy()
    half = np.deg2rad(np.asarray(angles_deg, dtype=np.float64))
    half *= 0.5
    cos, sin = _cos_sin(half)
    for k, axis in enumerate(axes.upper()):
        c, s = cos[k], sin[k]
        if k == 0:  # the product so far is the identity
            zero = np.zeros(np.shape(c))
            x, y, z, w = (s if axis == "X" else zero, s if axis == "Y" else zero, s if axis == "Z" else zero, c)
        elif axis == "X":
            x, y, z, w = c * x + s * w, c * y + s * z, c * z - s * y, c * w - s * x
        elif axis == "Y":
            x, y, z, w = c * x - s * z, c * y + s * w, c * z + s * x, c * w - s * y
        else:
            x, y, z, w = c * x + s * y, c * y - s * x, c * z + s * w, c * w - s * z
    return np.stack([x, y, z, w])


def euler_to_quat(angles_deg: NDArray, axes: str) -> NDArray:
    """Quaternions for intrinsic rotations about ``axes`` in the order given.

    ``axes`` is a string over ``"XYZ"`` such as ``"ZXY"`` (BVH's
    ``Zrotation Xrotation Yrotation``): the matrix is ``Rz @ Rx @ Ry``, the
    same as ``Rotation.from_euler("ZXY", ...)`` (a test holds them equal).
    Each factor is ``cos(a/2) + sin(a/2) u``, so multiplying by it is a
    scaled signed permutation of the components, done on whole arrays; this
    is several times faster than ``from_euler``. An empty string gives
    identities. ``angles_deg`` has shape (..., len(axes)), in degrees.
    Returns (..., 4).
    """
    angles = np.asarray(angles_deg, dtype=np.float64)
    if not axes:
        return np.broadcast_to(IDENTITY_QUAT, angles.shape[:-1] + (4,)).copy()
    return np.moveaxis(euler_components(np.moveaxis(angles, -1, 0), axes), 0, -1)


def quat_to_euler(q: NDArray, axes: str) -> NDArray:
    """Inverse of :func:`euler_to_quat` for three axes: (N, 4) -> (N, 3) degrees."""
    from scipy.spatial.transform import Rotation  # imported when needed: it takes half a second

    return Rotation.from_quat(np.asarray(q).reshape(-1, 4)).as_euler(axes.upper(), degrees=True)


def quat_to_matrix(q: NDArray) -> NDArray:
    """Rotation matrices (..., 3, 3) for quaternions (..., 4)."""
    from scipy.spatial.transform import Rotation

    q = np.asarray(q)
    return Rotation.from_quat(q.reshape(-1, 4)).as_matrix().reshape(q.shape[:-1] + (3, 3))


def tree_depth(parents: NDArray) -> NDArray:
    """Each joint's depth in the tree (J,): 0 for a root (parent -1); parents come first."""
    parents = np.asarray(parents)
    depth = np.zeros(len(parents), dtype=np.intp)
    for j, p in enumerate(parents):
        depth[j] = 0 if p < 0 else depth[p] + 1
    return depth


def depth_levels(parents: NDArray) -> list[NDArray]:
    """Joint indices grouped by depth in the tree: [roots, their children, ...]."""
    depth = tree_depth(parents)
    return [np.flatnonzero(depth == d) for d in range(int(depth.max()) + 1)] if len(parents) else []


def _levels(parents: NDArray) -> tuple[list[tuple[NDArray, NDArray]], int]:
    """Each tree level's joints with their parents, and the widest level's size."""
    levels = [(level, parents[level]) for level in depth_levels(parents)]
    return levels, max((len(level) for level, _ in levels), default=1)


def _forward_block(levels, t: NDArray, r: NDArray, positions: NDArray, world: NDArray) -> None:
    """Forward kinematics of one block of frames: local ``t`` (3, J, n) and ``r`` (4, J, n) into
    ``positions`` (3, J, n) and ``world`` (4, J, n), a tree level at a time."""
    for level, p in levels:
        if p[0] < 0:
            positions[:, level] = t[:, level]
            world[:, level] = r[:, level]
        else:
            wp = world[:, p]
            positions[:, level] = positions[:, p] + _rotate(wp, t[:, level])
            world[:, level] = _mul(wp, r[:, level])


def forward_kinematics_components(
    parents: NDArray, translations: NDArray, rotations: NDArray
) -> tuple[NDArray, NDArray]:
    """:func:`forward_kinematics` on component-major arrays: (3, J, T) and (4, J, T) in and out,
    a block of frames at a time."""
    levels, widest = _levels(np.asarray(parents))  # a temporary is (widest, frames of a block)
    positions = np.empty(translations.shape, dtype=np.float64)
    world = np.empty(rotations.shape, dtype=np.float64)
    for b in frame_blocks(translations.shape[-1], widest):
        _forward_block(levels, translations[..., b], rotations[..., b], positions[..., b], world[..., b])
    return positions, world


def world_positions(parents: NDArray, translations: NDArray, rotations: NDArray) -> NDArray:
    """World positions (T, J, 3) of component-major local transforms (3, J, T) and (4, J, T): the
    positions of :func:`forward_kinematics_components`, to the bit, without keeping the world
    rotations or a component-major copy (each block's are scratch, reused)."""
    levels, widest = _levels(np.asarray(parents))
    _, joints, frames = translations.shape
    out = np.empty((frames, joints, 3))
    step = next(frame_blocks(frames, widest), slice(0, 0)).stop
    positions, world = np.empty((3, joints, step)), np.empty((4, joints, step))
    for b in frame_blocks(frames, widest):
        n = b.stop - b.start
        _forward_block(levels, translations[..., b], rotations[..., b], positions[..., :n], world[..., :n])
        out[b] = positions[..., :n].transpose(2, 1, 0)
    return out


def forward_kinematics(parents: NDArray, translations: NDArray, rotations: NDArray) -> tuple[NDArray, NDArray]:
    """World positions and world rotations of every joint.

    ``translations`` (T, J, 3) and ``rotations`` (T, J, 4) are local to the
    parent (for the root: to the world). Joint ``j`` is at
    ``p[parent] + R[parent] t[j]`` with world rotation ``R[parent] L[j]``.
    One loop over tree depth (about ten steps for a body), each step over all
    joints of that depth and all frames at once.

    Returns ``positions`` (T, J, 3) and ``world_rotations`` (T, J, 4).
    """
    positions, world = forward_kinematics_components(
        parents,
        np.ascontiguousarray(np.transpose(translations, (2, 1, 0)), dtype=np.float64),
        np.ascontiguousarray(np.transpose(rotations, (2, 1, 0)), dtype=np.float64),
    )
    return np.ascontiguousarray(positions.transpose(2, 1, 0)), np.ascontiguousarray(world.transpose(2, 1, 0))


def quat_matrices(q: NDArray) -> NDArray:
    """Rotation matrices (..., 3, 3) of unit quaternions (..., 4), in numpy (no scipy call)."""
    x, y, z, w = np.moveaxis(np.asarray(q, dtype=np.float64), -1, 0)
    xx, yy, zz, xy, xz, yz, wx, wy, wz = x * x, y * y, z * z, x * y, x * z, y * z, w * x, w * y, w * z
    rows = [
        [1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy)],
        [2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx)],
        [2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy)],
    ]
    return np.stack([np.stack(r, axis=-1) for r in rows], axis=-2)


def forward_positions(parents: NDArray, levels: list[NDArray], translations: NDArray, rotations: NDArray) -> NDArray:
    """World positions (n, J, 3) of local transforms, as :func:`forward_kinematics` gives them, by
    rotation matrices a tree level at a time (``levels``: :func:`depth_levels`, computed once per
    skeleton): for a few frames at once (a live datagram's), where forward_kinematics' cost is its
    per-call overhead (a frame of a 59-bone body: about 0.1 ms here, against 1.5 ms)."""
    parents = np.asarray(parents)
    t = np.asarray(translations, dtype=np.float64)
    local = quat_matrices(rotations)
    world = np.empty_like(local)
    positions = np.empty_like(t)
    root = levels[0]
    world[:, root], positions[:, root] = local[:, root], t[:, root]
    for level in levels[1:]:
        up = world[:, parents[level]]
        positions[:, level] = positions[:, parents[level]] + (up @ t[:, level, :, None])[..., 0]
        world[:, level] = up @ local[:, level]
    return positions
